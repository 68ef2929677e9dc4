"""MicroStrain 3DM-GX3-25 single-byte protocol: records, commands, stream parser, driver.

Facts from the vendor's "3DM-GX3-25 Data Communications Protocol" (single byte
API, firmware 1.1.27+), summarised in ``docs/formats.md`` §4:

* a reply starts with the command byte echoed and ends with a 16-bit checksum,
  the sum of all preceding bytes modulo 65536, big-endian;
* multi-byte values are big-endian, floats IEEE-754 single; sampling-settings
  flag bit 4 makes the floats the device sends little-endian (integers, the
  timer and the checksum stay big-endian);
* the timer is a u32 counting at 62,500 Hz that rolls over every 2**32 / 62500
  = 68,719 s; the host unwraps it and finds dropped records from timer steps
  that are not one output period (decimation ms);
* settings commands carry two confirm bytes; a wrong pair gets 0x21 0x00 0x21
  (itself a valid 3-byte "reply": 0x21 then checksum 0x0021).

Decoding is vectorised: :class:`StreamParser` finds every candidate header
byte and validates its checksum in one compiled pass over the bytes, keeps a non-overlapping set (preferring candidates that chain with a
neighbour), then views the bytes as a structured dtype (``np.frombuffer`` on
runs of aligned records). No Python call per record.

The driver (:class:`GX3Driver`) runs over pyserial and is the same code for a
real unit and for :class:`imulab.devices.simulators.SimulatedGX3` on a pty.
"""

from __future__ import annotations

import functools
import struct
import time
from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np
import serial

from ..core.earth import G0
from ..core.errors import InputError
from . import serialio
from .errors import (
    BaudMismatch,
    CommandRejected,
    DeviceDisconnected,
    DeviceError,
    DeviceMismatch,
    DeviceTimeout,
    PortNotFound,
)

__all__ = [
    "TICK_HZ",
    "TIMER_MODULUS",
    "G",
    "RecordSpec",
    "SPECS",
    "DATA_RECORDS",
    "ERROR_REPLY",
    "BAUDS",
    "MAX_RATE_HZ_31B",
    "checksum",
    "with_checksum",
    "encode_records",
    "cmd_poll",
    "cmd_continuous",
    "cmd_stop",
    "cmd_reset",
    "cmd_firmware",
    "cmd_id_string",
    "cmd_sampling",
    "cmd_comm",
    "cmd_timer",
    "cmd_accel_bias",
    "cmd_gyro_bias",
    "cmd_capture_gyro_bias",
    "cmd_store_bias",
    "cmd_mode",
    "cmd_temperatures",
    "temperature_c",
    "temperature_codes",
    "imu_temperature_c",
    "TEMPERATURE_SENSORS",
    "COMMANDS",
    "StreamParser",
    "Parsed",
    "TimerUnwrapper",
    "Gap",
    "find_gaps",
    "SampleDecoder",
    "SampleBlock",
    "to_si",
    "SamplingSettings",
    "DeviceInfo",
    "GX3Driver",
]

#: Timer ticks per second (16 us ticks).
TICK_HZ = 62_500
#: The timer is a u32: it wraps at 2**32 ticks (68,719.48 s, ~19 h).
TIMER_MODULUS = 1 << 32
#: 1 g of the GX3-25 output (m/s^2).
G = G0
#: Baud rates the unit supports (0xD9).
BAUDS = (115200, 230400, 460800, 921600)
#: Maximum continuous output rate for a 31-byte record at each baud (manual).
MAX_RATE_HZ_31B = {115200: 250.0, 230400: 333.0, 460800: 500.0, 921600: 1000.0}
#: Longest pause of :meth:`GX3Driver.read_records` between two reads while a block gathers, s (2.3 KB at
#: 921600 baud, well inside a UART's 4 KiB kernel buffer).
GATHER_S = 0.025
#: Mode numbers of 0xD4.
MODES = {1: "active", 2: "continuous", 3: "idle", 4: "sleep", 5: "deep sleep"}

FLAG_ORIENTATION = 0x0001
FLAG_CONING = 0x0002
FLAG_LITTLE_ENDIAN = 0x0010
FLAG_SUPPRESS_NAN = 0x0020
FLAG_NO_MAG = 0x0100
FLAG_QUATERNION = 0x1000


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class RecordSpec:
    """Layout of one reply: echo byte, fields, optional timer, checksum.

    ``fields`` is a tuple of ``(name, code, shape)``; ``code`` is ``"f4"``
    (float, endianness per flag bit 4), ``"u1"``, ``"u2"``, ``"u4"``
    (big-endian integers), ``"S16"`` (ASCII) or ``"V6"`` (reserved bytes).
    """

    cmd: int
    name: str
    fields: tuple = ()
    timer: bool = True

    def dtype(self, little_endian: bool = False) -> np.dtype:
        """Packed structured dtype of the whole reply (itemsize == length)."""
        return _dtype(self, bool(little_endian))

    def _make_dtype(self, little_endian: bool) -> np.dtype:
        out = [("cmd", "u1")]
        for name, code, shape in self.fields:
            if code == "f4":
                t = ("<" if little_endian else ">") + "f4"
            elif code in ("u2", "u4"):
                t = ">" + code
            else:
                t = code
            out.append((name, t, shape) if shape else (name, t))
        if self.timer:
            out.append(("timer", ">u4"))
        out.append(("checksum", ">u2"))
        return np.dtype(out)

    @property
    def length(self) -> int:
        return self.dtype().itemsize

    @property
    def has_floats(self) -> bool:
        return any(code == "f4" for _, code, _ in self.fields)


@functools.lru_cache(maxsize=None)
def _dtype(spec: RecordSpec, little_endian: bool) -> np.dtype:
    return spec._make_dtype(little_endian)


_A = ("accel", "f4", (3,))
_W = ("rate", "f4", (3,))
_MAG = ("mag", "f4", (3,))
_M = ("matrix", "f4", (3, 3))
_DA = ("delta_angle", "f4", (3,))
_DV = ("delta_velocity", "f4", (3,))
_EUL = ("euler", "f4", (3,))

#: Data records (polled with the single command byte, or streamed with 0xC4).
DATA_RECORDS = {
    0xC1: RecordSpec(0xC1, "raw accel and rate", (("accel_raw", "f4", (3,)), ("rate_raw", "f4", (3,)))),
    0xC2: RecordSpec(0xC2, "accel and rate", (_A, _W)),
    0xC3: RecordSpec(0xC3, "delta angle and delta velocity", (_DA, _DV)),
    0xC5: RecordSpec(0xC5, "orientation matrix", (_M,)),
    0xC7: RecordSpec(0xC7, "magnetometer", (_MAG,)),
    0xC8: RecordSpec(0xC8, "accel, rate and orientation matrix", (_A, _W, _M)),
    0xCB: RecordSpec(0xCB, "accel, rate and magnetometer", (_A, _W, _MAG)),
    0xCC: RecordSpec(0xCC, "accel, rate, magnetometer and orientation matrix", (_A, _W, _MAG, _M)),
    0xCE: RecordSpec(0xCE, "Euler angles", (_EUL,)),
    0xCF: RecordSpec(0xCF, "Euler angles and rate", (_EUL, _W)),
    0xD1: RecordSpec(0xD1, "temperatures", (("temperature", "u2", (4,)),)),
    0xD3: RecordSpec(0xD3, "delta angle, delta velocity and magnetometer", (_DA, _DV, _MAG)),
    0xDF: RecordSpec(0xDF, "quaternion", (("quaternion", "f4", (4,)),)),
}

#: The 3-byte error reply to a wrong confirm sequence.
ERROR_REPLY = RecordSpec(0x21, "error", (), timer=False)

#: Replies of the control commands.
CONTROL_REPLIES = {
    0xC4: RecordSpec(0xC4, "continuous mode", (("record", "u1", None),)),
    0xE9: RecordSpec(0xE9, "firmware version", (("firmware", "u4", None),), timer=False),
    0xEA: RecordSpec(0xEA, "device ID string", (("selector", "u1", None), ("text", "S16", None)), timer=False),
    0xDB: RecordSpec(0xDB, "sampling settings", (
        ("decimation", "u2", None), ("flags", "u2", None), ("window", "u1", None),
        ("mag_window", "u1", None), ("up_comp", "u2", None), ("north_comp", "u2", None),
        ("reserved", "V6", None)), timer=False),
    0xD9: RecordSpec(0xD9, "communication settings", (
        ("port", "u1", None), ("baud", "u4", None), ("config", "u1", None), ("reserved", "u1", None)), timer=False),
    0xD7: RecordSpec(0xD7, "timer", (), timer=True),
    0xC9: RecordSpec(0xC9, "accel bias", (("bias", "f4", (3,)),)),
    0xCA: RecordSpec(0xCA, "gyro bias", (("bias", "f4", (3,)),)),
    0xCD: RecordSpec(0xCD, "captured gyro bias", (("bias", "f4", (3,)),)),
    0xD0: RecordSpec(0xD0, "store bias", (("quantity", "u2", None),)),
    0xD4: RecordSpec(0xD4, "mode", (("mode", "u1", None),), timer=False),
}

#: Every reply the unit sends, by its first byte.
SPECS: dict[int, RecordSpec] = {**DATA_RECORDS, **CONTROL_REPLIES, 0x21: ERROR_REPLY}

#: Host -> device commands: total length in bytes and the confirm pair (None: none).
COMMANDS: dict[int, tuple[int, tuple[int, int] | None]] = {
    **{c: (1, None) for c in DATA_RECORDS},
    0xC4: (4, (0xC1, 0x29)),
    0xFA: (3, (0x75, 0xB4)),
    0xFE: (3, (0x9E, 0x3A)),
    0xE9: (1, None),
    0xEA: (2, None),
    0xDB: (20, (0xA8, 0xB9)),
    0xD9: (11, (0xC3, 0x55)),
    0xD7: (8, (0xC1, 0x29)),
    0xC9: (15, (0xB7, 0x44)),
    0xCA: (15, (0x12, 0xA5)),
    0xCD: (5, (0xC1, 0x29)),
    0xD0: (5, (0xC1, 0x29)),
    0xD4: (4, (0xA3, 0x47)),
}


def checksum(data: bytes) -> int:
    """Sum of the bytes modulo 65536 (the manual's reply checksum)."""
    return sum(data) & 0xFFFF


def with_checksum(body: bytes) -> bytes:
    """``body`` followed by its big-endian checksum."""
    return body + struct.pack(">H", checksum(body))


def encode_records(cmd: int, values: Mapping[str, object], n: int | None = None, *,
                   little_endian: bool = False) -> bytes:
    """Encode ``n`` replies of type ``cmd`` (checksums computed, vectorised).

    ``values`` maps field names (and ``"timer"``) to arrays whose first axis is
    the record index (or scalars, broadcast). Used by the simulator and tests.
    """
    spec = SPECS[cmd]
    dt = spec.dtype(little_endian)
    if n is None:
        n = 1
        for k, v in values.items():
            a = np.asarray(v)
            if a.ndim > len(dt.fields[k][0].shape):
                n = a.shape[0]
                break
    rec = np.zeros(n, dtype=dt)
    rec["cmd"] = cmd
    for k, v in values.items():
        rec[k] = v
    raw = rec.view(np.uint8).reshape(n, dt.itemsize)
    rec["checksum"] = raw[:, :-2].sum(axis=1, dtype=np.uint32) & 0xFFFF
    return rec.tobytes()


# --------------------------------------------------------------------------- commands
def cmd_poll(record: int = 0xC2) -> bytes:
    """Poll one data record."""
    if record not in DATA_RECORDS:
        raise InputError("record", f"0x{record:02X} is not a data record; use one of "
                         + " ".join(f"0x{c:02X}" for c in DATA_RECORDS))
    return bytes([record])


def cmd_continuous(record: int = 0xC2) -> bytes:
    """0xC4: stream ``record`` at the output rate (0 stops)."""
    if record != 0 and record not in DATA_RECORDS:
        raise InputError("record", f"0x{record:02X} cannot be streamed; use a data record such as 0xC2")
    return bytes([0xC4, 0xC1, 0x29, record])


def cmd_stop() -> bytes:
    """0xFA: stop continuous mode (no reply)."""
    return b"\xFA\x75\xB4"


def cmd_reset() -> bytes:
    """0xFE: soft reset (no reply)."""
    return b"\xFE\x9E\x3A"


def cmd_firmware() -> bytes:
    return b"\xE9"


def cmd_id_string(selector: int) -> bytes:
    """0xEA: 0 model number, 1 serial number, 2 model name, 3 options, 4 lot."""
    return bytes([0xEA, selector & 0xFF])


def cmd_sampling(func: int = 0, decimation: int = 10, flags: int = 0x0003, window: int = 15,
                 mag_window: int = 17, up_comp: int = 10, north_comp: int = 10, mag_power: int = 0) -> bytes:
    """0xDB sampling settings; func 0 read, 1 set, 2 set and store, 3 set without reply."""
    return struct.pack(">BBBBHHBBHHB5x", 0xDB, 0xA8, 0xB9, func, decimation, flags, window,
                       mag_window, up_comp, north_comp, mag_power)


def cmd_comm(func: int = 0, baud: int = 115200, port: int = 1, config: int = 0) -> bytes:
    """0xD9 communication settings; the new baud takes effect after the reply."""
    return struct.pack(">BBBBBIBB", 0xD9, 0xC3, 0x55, port, func, baud, config, 0)


def cmd_timer(func: int = 0, value: int = 0) -> bytes:
    """0xD7: read (0) or restart (1) the timer at ``value``."""
    return struct.pack(">BBBBI", 0xD7, 0xC1, 0x29, func, value & 0xFFFFFFFF)


def cmd_accel_bias(bias_g) -> bytes:
    """0xC9: accel bias in g, subtracted by the unit from later accel output."""
    return struct.pack(">BBB3f", 0xC9, 0xB7, 0x44, *np.asarray(bias_g, dtype=float))


def cmd_gyro_bias(bias_rad_s) -> bytes:
    """0xCA: gyro bias in rad/s."""
    return struct.pack(">BBB3f", 0xCA, 0x12, 0xA5, *np.asarray(bias_rad_s, dtype=float))


def cmd_capture_gyro_bias(duration_ms: int) -> bytes:
    """0xCD: capture the gyro bias over ``duration_ms`` while still."""
    return struct.pack(">BBBH", 0xCD, 0xC1, 0x29, int(duration_ms) & 0xFFFF)


def cmd_store_bias(quantity: int) -> bytes:
    """0xD0: store accel (1) or gyro (2) bias in non-volatile memory."""
    return struct.pack(">BBBH", 0xD0, 0xC1, 0x29, quantity)


def cmd_mode(mode: int = 0) -> bytes:
    """0xD4: read (0) or set the mode (1 active, 2 continuous, 3 idle, 4 sleep, 5 deep sleep)."""
    return bytes([0xD4, 0xA3, 0x47, mode])


def cmd_temperatures() -> bytes:
    """0xD1: poll the four temperature sensors (reply 15 bytes: D1, 4 x u16 codes, timer, checksum)."""
    return b"\xD1"


#: What each of the four 0xD1 codes measures (the boards the sensors sit on).
TEMPERATURE_SENSORS = ("mag", "gyro_y/accel_x", "gyro_x/accel_z/accel_y", "gyro_z")
#: 0xD1 conversion: 12-bit ADC codes over 3.3 V of a sensor giving 0.5 V at 0 C and 10 mV/C:
#: ``T = (code * 3.3 / 4096 - 0.5) * 100`` C, one code = 0.0806 C.
ADC_VREF, ADC_COUNTS, SENSOR_OFFSET_V, SENSOR_V_PER_C = 3.3, 4096, 0.5, 0.01


def temperature_c(codes) -> np.ndarray:
    """Degrees C of 0xD1 codes (any shape): ``(code * 3.3 / 4096 - 0.5) / 0.01``.

    The 3DM-GX3-25 reports four temperatures (mag; gyro Y / accel X;
    gyro X / accel Z / accel Y; gyro Z) as unsigned 16-bit ADC codes of its
    12-bit converter over 3.3 V; the conversion is the vendor's (DCP manual,
    "Temperatures (0xD1)"). The inertial sensors' temperature is the mean of
    codes 1..3 (:func:`imu_temperature_c`).
    """
    v = np.asarray(codes, dtype=float) * (ADC_VREF / ADC_COUNTS)
    return (v - SENSOR_OFFSET_V) / SENSOR_V_PER_C


def temperature_reading(r) -> dict:
    """A 0xD1 reply record as ``{"codes": [4], "sensors_c": [4], "imu_c", "timer"}`` (see
    :meth:`GX3Driver.read_temperature`)."""
    codes = np.asarray(r["temperature"], dtype=int)
    return {"codes": codes.tolist(), "sensors_c": temperature_c(codes).tolist(),
            "imu_c": float(imu_temperature_c(codes)), "timer": int(r["timer"])}


def temperature_codes(celsius) -> np.ndarray:
    """Inverse of :func:`temperature_c`, rounded to whole codes (the simulator's encoder)."""
    v = np.asarray(celsius, dtype=float) * SENSOR_V_PER_C + SENSOR_OFFSET_V
    return np.clip(np.round(v * (ADC_COUNTS / ADC_VREF)), 0, 65535)


def imu_temperature_c(codes) -> np.ndarray:
    """Temperature of the inertial sensors: the mean of the three accel/gyro board codes (1..3)."""
    return temperature_c(np.asarray(codes)[..., 1:4]).mean(axis=-1)


# --------------------------------------------------------------------------- parser
@dataclass(frozen=True)
class Parsed:
    """What one :meth:`StreamParser.feed` produced.

    Attributes
    ----------
    records : dict int -> structured ndarray
        Valid replies by first byte, each in stream order.
    positions : dict int -> int64 ndarray
        Byte offset of each record in the whole stream (orders kinds).
    discarded : int
        Bytes thrown away in this call (garbage, bad checksums, cut records).
    """

    records: dict
    positions: dict
    discarded: int

    def get(self, cmd: int) -> np.ndarray | None:
        return self.records.get(cmd)

    @property
    def count(self) -> int:
        return sum(len(r) for r in self.records.values())


class StreamParser:
    """Resynchronising, vectorised parser of the unit's byte stream.

    Parameters
    ----------
    kinds : iterable of int
        First bytes of the replies to look for (e.g. ``(0xC2,)`` while
        streaming, plus a command's reply byte and 0x21 while waiting for it).
    little_endian : bool
        Flag bit 4 of the sampling settings (floats little-endian).

    Notes
    -----
    Algorithm (per fed chunk, tail kept for the next one):

    1. Candidates are the offsets whose byte is a wanted first byte; their L
       bytes are gathered at once through a sliding-window view (one fancy
       index), the first L-2 summed per row (uint32, & 0xFFFF) and compared
       with the last two (big-endian). Only a matching checksum makes a
       record: a bad checksum never yields one. (A cumulative byte sum
       gives the same numbers but was ~5x slower here.)
    2. Overlapping candidates (a header byte inside a record whose data
       happens to checksum, ~1/65536 per inner header byte) are resolved per
       cluster, preferring candidates that chain with a neighbour.
    3. Accepted records are viewed through the structured dtype, with
       ``np.frombuffer`` on each run of back-to-back records.
    """

    def __init__(self, kinds: Iterable[int] = (0xC2,), *, little_endian: bool = False):
        self._tail = b""
        self._base = 0  # stream offset of _tail[0]
        self.little_endian = bool(little_endian)
        self.kinds = kinds
        self.discarded = 0
        self.received = 0
        self.accepted = 0
        self.errors = 0  # 0x21 error replies seen

    @property
    def kinds(self) -> tuple[int, ...]:
        return self._kinds

    @kinds.setter
    def kinds(self, kinds: Iterable[int]):
        ks = tuple(sorted(set(int(k) for k in kinds)))
        for k in ks:
            if k not in SPECS:
                raise ValueError(f"unknown reply 0x{k:02X}")
        self._kinds = ks
        self._maxlen = max((SPECS[k].length for k in ks), default=1)

    def reset(self):
        """Forget buffered bytes (after a reconnect or a baud change)."""
        self._base += len(self._tail)
        self._tail = b""

    @property
    def buffered(self) -> int:
        return len(self._tail)

    def feed(self, chunk: bytes) -> Parsed:
        """Add bytes; return every complete valid reply among them."""
        data = self._tail + bytes(chunk) if self._tail else bytes(chunk)
        self.received += len(chunk)
        buf = np.frombuffer(data, dtype=np.uint8)
        n = buf.size
        pos, kind = _scan(buf, self._kinds)
        records, positions = {}, {}
        covered = 0
        last_end = 0
        if pos.size:
            lengths = _LEN[kind]
            last_end = int(pos[-1] + lengths[-1])
            covered = int(lengths.sum())
            for k in (np.unique(kind) if len(self._kinds) > 1 else self._kinds):
                sel = pos[kind == k] if len(self._kinds) > 1 else pos
                spec = SPECS[int(k)]
                records[int(k)] = _view(data, buf, sel, spec.dtype(self.little_endian and spec.has_floats))
                positions[int(k)] = sel.astype(np.int64) + self._base
            if 0x21 in records:
                self.errors += len(records[0x21])
        # Keep the bytes that may still begin a record not yet complete.
        keep_from = max(last_end, n - (self._maxlen - 1))
        keep_from = min(max(keep_from, 0), n)
        dropped = keep_from - covered
        self.discarded += dropped
        self.accepted += int(pos.size)
        self._tail = data[keep_from:]
        self._base += keep_from
        return Parsed(records, positions, dropped)


_LEN = np.zeros(256, dtype=np.int64)
for _c, _s in SPECS.items():
    _LEN[_c] = _s.length


_JITTED: dict = {}


def _jit(fn):
    """``numba.njit(cache=True)`` applied on first use: numba is imported only by a
    process that decodes (not by the simulator or a command-only client), and
    the machine code comes from the on-disk cache that ``make setup`` fills."""
    k = _JITTED.get(fn.__name__)
    if k is None:
        # lazily: numba only in a process that decodes (see the docstring)
        import numba

        k = _JITTED[fn.__name__] = numba.njit(cache=True, nogil=True)(fn)
    return k


#: Buffers at least this long go through the compiled kernels; shorter ones
#: (command replies, a live stream's small reads) through numpy: the same
#: result, without loading numba inside a command's reply timeout.
_COMPILED_MIN_BYTES = 16384


def _compiled(name: str, nbytes: int) -> bool:
    """Whether ``nbytes`` go through the compiled kernel ``name``: long buffers always, short ones once
    the kernel is loaded in this process (a server's warm-up loads them). numpy's per-call overhead
    (np.unique, a sort, field casts) on a live stream's 10 ms reads was a quarter of the server's
    CPU at 32 units; a loaded kernel costs no reply timeout."""
    return nbytes >= _COMPILED_MIN_BYTES or name in _JITTED


def _valid_offsets_numpy(buf, cand, lens):
    """:func:`_valid_offsets` with numpy: every candidate's L bytes gathered
    through a sliding-window view, one kind (length) at a time."""
    n = buf.size
    keep = []
    kinds = buf[cand]
    for k in np.unique(kinds):
        L = int(lens[k])
        c = cand[(kinds == k) & (cand + L <= n)]
        if c.size == 0:
            continue
        rows = np.lib.stride_tricks.sliding_window_view(buf, L)[c]
        sums = rows[:, : L - 2].sum(axis=1, dtype=np.uint32) & 0xFFFF
        rx = (rows[:, L - 2].astype(np.uint32) << 8) | rows[:, L - 1]
        keep.append(c[sums == rx])
    if not keep:
        return np.empty(0, np.int64)
    return np.sort(np.concatenate(keep)).astype(np.int64)


def _valid_offsets(buf, cand, lens):
    """The candidate offsets i (ascending) where the reply of length
    L = lens[buf[i]] fits and its checksum holds:
    sum(buf[i:i+L-2]) & 0xFFFF == the big-endian u16 at i+L-2.

    A clean 0xC2 stream has ~1.1 candidates per record (the header plus data
    bytes equal to 0xC2). Compiled (cached on disk): the per-candidate gather
    of L bytes with numpy fancy indexing was the decoder's bottleneck.
    Also returns whether any two valid candidates overlap (then
    :func:`_resolve` chooses among them).
    """
    n = buf.shape[0]
    out = np.empty(cand.shape[0], np.int64)
    m = 0
    reach = 0  # end of the furthest-reaching accepted candidate so far
    overlap = False
    for c in range(cand.shape[0]):
        i = cand[c]
        L = lens[buf[i]]
        if i + L > n:
            continue  # cut off (a shorter reply of another kind may still fit later)
        w = buf[i:i + L]
        s = 0
        if L == 31:
            # 0xC2, the streamed record: a constant trip count lets LLVM unroll and
            # vectorise the sum (3x faster than the variable-length loop below)
            for j in range(29):
                s += w[j]
        else:
            for j in range(L - 2):
                s += w[j]
        rx = (np.int64(w[L - 2]) << 8) | np.int64(w[L - 1])
        if (s & 0xFFFF) == rx:
            if i < reach:
                overlap = True
            reach = max(reach, i + L)
            out[m] = i
            m += 1
    return out[:m], overlap


_G_SI = float(G0)  # a plain float for the compiled decoder


def _c2_fields(rows, little_endian, accel, gyro, timer):
    """0xC2 rows (n, 31) uint8 -> accel (g -> m/s^2), rate (rad/s) as float64, timer as int64.

    One pass over the bytes: assembling each float from its four bytes and
    reinterpreting it beats numpy's cast of unaligned big-endian fields of a
    structured array (strided, byte-swapped, ~3x slower here).
    """
    bits = np.empty(1, np.uint32)
    val = bits.view(np.float32)
    for r in range(rows.shape[0]):
        for f in range(6):
            o = 1 + 4 * f
            if little_endian:
                u = (np.uint32(rows[r, o + 3]) << 24) | (np.uint32(rows[r, o + 2]) << 16) \
                    | (np.uint32(rows[r, o + 1]) << 8) | np.uint32(rows[r, o])
            else:
                u = (np.uint32(rows[r, o]) << 24) | (np.uint32(rows[r, o + 1]) << 16) \
                    | (np.uint32(rows[r, o + 2]) << 8) | np.uint32(rows[r, o + 3])
            bits[0] = u
            x = np.float64(val[0])
            if f < 3:
                accel[r, f] = x * _G_SI
            else:
                gyro[r, f - 3] = x
        timer[r] = (np.int64(rows[r, 25]) << 24) | (np.int64(rows[r, 26]) << 16) \
            | (np.int64(rows[r, 27]) << 8) | np.int64(rows[r, 28])


def _c2_decode(rec: np.ndarray):
    """(accel m/s^2, rate rad/s, timer int64) of 0xC2 records; None for another layout."""
    spec = SPECS[0xC2]
    if rec.dtype == spec.dtype(False):
        little = False
    elif rec.dtype == spec.dtype(True):
        little = True
    else:
        return None
    if not _compiled("_c2_fields", rec.size * spec.length):
        return None  # numpy's field casts: no numba load for a command's small blocks
    rows = np.ascontiguousarray(rec).view(np.uint8).reshape(-1, spec.length)
    n = rows.shape[0]
    accel = np.empty((n, 3))
    gyro = np.empty((n, 3))
    timer = np.empty(n, np.int64)
    _jit(_c2_fields)(rows, little, accel, gyro, timer)
    return accel, gyro, timer


def _c2_clock(timer, last_raw, last, restart_step, t0, first, period, ticks, t, gaps, restarts):
    """:meth:`TimerUnwrapper.unwrap` and :func:`find_gaps` fused into one pass (compiled).

    last_raw / last: the unwrapper's state (last_raw < 0: none yet); t0: the
    decoder's first tick (< 0: this block's first); first: no record decoded
    before (the first step is then not a gap). Fills ticks, t (s from t0),
    gaps (rows: index, records missing, step in ticks) and the restart indices; returns (t0, number of gaps, number of restarts).
    The same arithmetic as the numpy path: steps modulo 2**32, a step of half
    the modulus or more is a restart (replaced by restart_step), ``missing =
    rint(step / period) - 1`` where that is >= 1.
    """
    n = timer.shape[0]
    prev = timer[0] if last_raw < 0 else last_raw
    acc = timer[0] if last < 0 else last
    ng = 0
    nr = 0
    for i in range(n):
        st = (timer[i] - prev) % 4294967296
        prev = timer[i]
        if st >= 2147483648:
            st = restart_step
            restarts[nr] = i
            nr += 1
        acc += st
        ticks[i] = acc
        if period > 0.0 and not (first and i == 0):
            k = np.rint(st / period)
            if k >= 2.0:
                gaps[ng, 0] = i
                gaps[ng, 1] = np.int64(k) - 1
                gaps[ng, 2] = st
                ng += 1
    if t0 < 0:
        t0 = ticks[0]
    for i in range(n):
        t[i] = (ticks[i] - t0) / 62500.0
    return t0, ng, nr


def warm_up():
    """Compile (or load from the on-disk cache) the decoder's kernels (``make setup`` runs it)."""
    n = _COMPILED_MIN_BYTES // 31 + 1
    values = {"accel": np.zeros((n, 3)), "rate": np.zeros((n, 3)), "timer": np.arange(n) * 312}
    for little in (False, True):
        parser = StreamParser((0xC2, 0x21), little_endian=little)
        rec = parser.feed(b"\x00" + encode_records(0xC2, values, n, little_endian=little)).get(0xC2)
        SampleDecoder(period_ticks=312.5).decode(rec)
        StreamParser((0xC2,), little_endian=little).feed(encode_records(0xC2, values, n, little_endian=little))


def _scan(buf: np.ndarray, kinds) -> tuple[np.ndarray, np.ndarray]:
    """Offsets and kinds of the accepted (valid, non-overlapping) replies."""
    n = buf.size
    if n == 0 or not kinds:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    lens = np.zeros(256, dtype=np.int64)
    for k in kinds:
        lens[k] = _LEN[k]
    # Header bytes first with numpy's SIMD compare (a byte-by-byte table lookup
    # in the compiled loop was the slower half of the scan), then the checksums.
    if len(kinds) == 1:
        cand = np.flatnonzero(buf == kinds[0])
    else:
        cand = np.flatnonzero((lens > 0)[buf])
    if _compiled("_valid_offsets", n):
        pos, overlap = _jit(_valid_offsets)(buf, cand, lens)
    else:
        pos = _valid_offsets_numpy(buf, cand, lens)
        overlap = pos.size > 1 and bool(np.any(pos[1:] < np.maximum.accumulate(pos + lens[buf[pos]])[:-1]))
    if pos.size == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    kind = buf[pos].astype(np.int64) if len(kinds) > 1 else np.full(pos.size, kinds[0], np.int64)
    if overlap:
        ends = pos + _LEN[kind]
        reach = np.maximum.accumulate(ends)
        conflict = pos[1:] < reach[:-1]
        pos, kind = _resolve(pos, kind, ends, conflict)
    return pos, kind


def _resolve(pos, kind, ends, conflict):
    """Choose non-overlapping candidates inside each overlapping cluster.

    A candidate that starts where another ends (or ends where another
    starts) is part of the record train and wins over an isolated one; ties
    go to the earlier offset.
    """
    chained = np.isin(pos, ends) | np.isin(ends, pos)
    keep = np.ones(pos.size, dtype=bool)
    # Cluster boundaries: a new cluster starts where there is no conflict.
    starts = np.flatnonzero(np.concatenate([[True], ~conflict]))
    stops = np.append(starts[1:], pos.size)
    for a, b in zip(starts, stops):
        if b - a == 1:
            continue
        idx = np.arange(a, b)
        order = sorted(idx, key=lambda i: (not chained[i], pos[i]))
        taken: list[tuple[int, int]] = []
        for i in order:
            p, e = pos[i], ends[i]
            if any(p < te and tp < e for tp, te in taken):
                keep[i] = False
            else:
                taken.append((p, e))
    return pos[keep], kind[keep]


def _view(data: bytes, buf: np.ndarray, sel: np.ndarray, dt: np.dtype) -> np.ndarray:
    """Structured view of the records at offsets ``sel`` (copies only when scattered)."""
    L = dt.itemsize
    if sel.size == 1:
        return np.frombuffer(data, dtype=dt, count=1, offset=int(sel[0]))
    # Accepted records never overlap (steps >= L), so a span of exactly
    # (count - 1) L bytes means one back-to-back run: O(1), no diff.
    if int(sel[-1]) - int(sel[0]) == (sel.size - 1) * L:
        return np.frombuffer(data, dtype=dt, count=sel.size, offset=int(sel[0]))
    step = np.diff(sel)
    breaks = np.flatnonzero(step != L)
    if breaks.size < 64:
        bounds = np.concatenate([[0], breaks + 1, [sel.size]]).tolist()
        starts = sel[bounds[:-1]].tolist()
        # The runs joined as raw bytes, then viewed as records: concatenating the
        # structured views instead costs numpy's field promotion per call (a third
        # of the decoder's time on a stream with garbage bursts).
        parts = [buf[o:o + (b - a) * L] for o, a, b in zip(starts, bounds[:-1], bounds[1:])]
        return np.concatenate(parts).view(dt)
    rows = buf[sel[:, None] + np.arange(L)]
    return rows.view(dt).reshape(-1)


# --------------------------------------------------------------------------- timer
class TimerUnwrapper:
    """Unwrap the u32 62.5 kHz timer into a monotonic int64 tick count.

    Each step is taken modulo 2**32 (one rollover between consecutive records
    is expected every ~19 h). A step of more than half the modulus can only be
    a timer that went backwards (reset, 0xD7 restart, power cycle): it is
    reported as a restart and replaced by ``restart_step`` ticks so time keeps
    increasing.
    """

    HALF = TIMER_MODULUS // 2

    def __init__(self):
        self.last_raw: int | None = None
        self.last: int | None = None

    def reset(self):
        self.last_raw = None
        self.last = None

    def unwrap(self, raw, restart_step: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(ticks, steps, restarts)`` for raw timer values.

        ``steps[i]`` is the tick step into record i (0 for the very first
        record); ``restarts`` the indices where the timer went backwards.
        """
        raw = np.asarray(raw, dtype=np.int64)
        if raw.size == 0:
            e = np.empty(0, np.int64)
            return e, e, e
        prev = np.empty(raw.size, dtype=np.int64)
        prev[1:] = raw[:-1]
        prev[0] = raw[0] if self.last_raw is None else self.last_raw
        steps = (raw - prev) % TIMER_MODULUS
        restarts = np.flatnonzero(steps >= self.HALF)
        if restarts.size:
            steps[restarts] = restart_step
        base = raw[0] if self.last is None else self.last
        ticks = base + np.cumsum(steps)
        self.last_raw = int(raw[-1])
        self.last = int(ticks[-1])
        return ticks, steps, restarts


@dataclass(frozen=True)
class Gap:
    """Records missing before record ``index`` (found from the timer step)."""

    index: int
    missing: int
    t_before: float
    t_after: float

    def to_dict(self) -> dict:
        return {"index": int(self.index), "missing": int(self.missing),
                "t_before": float(self.t_before), "t_after": float(self.t_after)}


def find_gaps(steps, period_ticks: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices whose timer step spans more than one output period, and how many are missing.

    ``missing = round(step / period) - 1``; the unit's clock is good to
    0.01 %, so a step within half a period of k periods means k-1 records lost.
    """
    steps = np.asarray(steps, dtype=np.float64)
    k = np.rint(steps / period_ticks)
    idx = np.flatnonzero(k >= 2)
    return idx, (k[idx] - 1).astype(np.int64)


# --------------------------------------------------------------------------- SI samples
def to_si(rec: np.ndarray) -> dict:
    """Structured records -> dict of float64 arrays in SI (plus raw codes and timer).

    accel g -> m/s^2 (x 9.80665); rate rad/s; delta_velocity g*s -> m/s;
    magnetometer stays in gauss (``mag_gauss``); Euler angles rad; the
    orientation matrix and quaternion unitless.
    """
    out = {}
    names = rec.dtype.names
    for name in names:
        if name in ("cmd", "checksum"):
            continue
        v = rec[name]
        if name in ("accel", "delta_velocity"):
            out[name] = v.astype(np.float64) * G
        elif name == "mag":
            out["mag_gauss"] = v.astype(np.float64)
        elif name == "timer":
            out["timer"] = v.astype(np.int64)
        elif v.dtype.kind == "f":
            out[name] = v.astype(np.float64)
        else:
            out[name] = v.astype(np.int64) if v.dtype.kind in "ui" else v
    return out


@dataclass(frozen=True)
class SampleBlock:
    """A block of 0xC2 samples in SI, with timing and line statistics.

    Attributes
    ----------
    seq : int
        Index of the first sample since the stream (or manager) started.
    t : (n,) float64
        Seconds from the first record's timer (unwrapped).
    accel : (n, 3) m/s^2;  gyro : (n, 3) rad/s
    timer : (n,) raw u32 timer;  ticks : (n,) unwrapped ticks
    gaps : tuple of Gap (records missing before index i of this block)
    restarts : tuple of int (timer went backwards before these indices)
    discarded_bytes : int  bytes dropped by the parser while reading this block
    host_time : float  time.time() when the last bytes of the block arrived
    """

    seq: int
    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    timer: np.ndarray
    ticks: np.ndarray
    gaps: tuple = ()
    restarts: tuple = ()
    discarded_bytes: int = 0
    host_time: float = 0.0

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def missing(self) -> int:
        return int(sum(g.missing for g in self.gaps))

    def samples(self) -> np.ndarray:
        """(n, 7) array ``t, ax, ay, az, gx, gy, gz`` (the CSV columns)."""
        return np.column_stack([self.t, self.accel, self.gyro])

    def to_dict(self) -> dict:
        return {"seq": int(self.seq), "t": self.t.tolist(), "accel": self.accel.tolist(),
                "gyro": self.gyro.tolist(), "timer": self.timer.tolist(),
                "gaps": [g.to_dict() for g in self.gaps], "restarts": [int(i) for i in self.restarts],
                "discarded_bytes": int(self.discarded_bytes), "host_time": float(self.host_time)}


class SampleDecoder:
    """Turns 0xC2 records into :class:`SampleBlock` s, keeping the clock across calls.

    Keep one decoder for a whole capture (even across reconnects) so that t
    continues and the gap of an unplugged cable shows as missing records.
    """

    def __init__(self, period_ticks: float | None = None):
        self.period_ticks = period_ticks
        self.unwrapper = TimerUnwrapper()
        self.t0_ticks: int | None = None
        self.count = 0
        self.missing = 0
        self.gaps = 0
        self.restarts = 0
        self._last_host = 0.0

    def set_rate(self, rate_hz: float):
        self.period_ticks = TICK_HZ / float(rate_hz)

    def _decode_compiled(self, fields, period, restart_step, discarded_bytes, host_time) -> SampleBlock:
        """:meth:`decode` of a large block: timer unwrapping and the gap search in one compiled pass."""
        accel, gyro, timer = fields
        n = timer.size
        u = self.unwrapper
        ticks = np.empty(n, np.int64)
        t = np.empty(n)
        gaps = np.empty((n, 3), np.int64)
        restarts = np.empty(n, np.int64)
        t0, ng, nr = _jit(_c2_clock)(
            timer, -1 if u.last_raw is None else u.last_raw, -1 if u.last is None else u.last, restart_step,
            -1 if self.t0_ticks is None else self.t0_ticks, self.count == 0, float(period), ticks, t,
            gaps, restarts)
        u.last_raw = int(timer[-1])
        u.last = int(ticks[-1])
        self.t0_ticks = int(t0)
        found = tuple(Gap(i, m, float(t[i] - st / TICK_HZ), float(t[i])) for i, m, st in gaps[:ng].tolist())
        return self._block(t, accel, gyro, timer, ticks, found, restarts[:nr], discarded_bytes, host_time)

    def _block(self, t, accel, gyro, timer, ticks, gaps, restarts, discarded_bytes, host_time) -> SampleBlock:
        block = SampleBlock(
            seq=self.count, t=t,
            accel=accel, gyro=gyro, timer=timer, ticks=ticks, gaps=gaps,
            restarts=tuple(int(i) for i in restarts), discarded_bytes=int(discarded_bytes),
            host_time=time.time() if host_time is None else host_time)
        self.count += len(block)
        self.gaps += len(gaps)
        self.missing += block.missing
        self.restarts += len(restarts)
        return block

    def decode(self, rec: np.ndarray, *, discarded_bytes: int = 0, host_time: float | None = None) -> SampleBlock:
        period = self.period_ticks or 0.0
        now = time.monotonic()
        # A timer that went backwards (unit reset) carries no elapsed time: use the host's.
        restart_step = int(round(max(period, (now - self._last_host) * TICK_HZ if self._last_host else 0.0)))
        self._last_host = now
        fields = _c2_decode(rec)
        if fields is not None and rec.size:
            return self._decode_compiled(fields, period, restart_step, discarded_bytes, host_time)
        if fields is None:
            fields = (rec["accel"].astype(np.float64) * G, rec["rate"].astype(np.float64),
                      rec["timer"].astype(np.int64))
        accel, gyro, timer = fields
        ticks, steps, restarts = self.unwrapper.unwrap(timer, restart_step=restart_step)
        if self.t0_ticks is None and ticks.size:
            self.t0_ticks = int(ticks[0])
        t = (ticks - (self.t0_ticks or 0)) / TICK_HZ
        gaps = ()
        if period and steps.size:
            st = steps.copy()
            if self.count == 0:
                st[0] = 0
            idx, miss = find_gaps(st, period)
            gaps = tuple(Gap(int(i), int(m), float(t[i] - steps[i] / TICK_HZ), float(t[i])) for i, m in zip(idx, miss))
        return self._block(t, accel, gyro, timer, ticks, gaps, restarts, discarded_bytes, host_time)


# --------------------------------------------------------------------------- driver
@dataclass(frozen=True)
class SamplingSettings:
    """Sampling settings in force (0xDB reply)."""

    decimation: int
    flags: int
    window: int
    mag_window: int
    up_comp: int
    north_comp: int

    @property
    def rate_hz(self) -> float:
        """Output rate, 1000 / decimation Hz."""
        return 1000.0 / self.decimation

    @property
    def little_endian(self) -> bool:
        return bool(self.flags & FLAG_LITTLE_ENDIAN)

    def to_dict(self) -> dict:
        return {"decimation": self.decimation, "rate_hz": self.rate_hz, "flags": self.flags,
                "window": self.window, "mag_window": self.mag_window, "up_comp": self.up_comp,
                "north_comp": self.north_comp, "little_endian": self.little_endian}


@dataclass(frozen=True)
class DeviceInfo:
    """Identity of a unit (0xE9 and 0xEA)."""

    firmware: int
    model_number: str
    serial: str
    model: str
    options: str
    lot: str

    @property
    def firmware_version(self) -> str:
        """1127 -> "1.1.27"."""
        f = self.firmware
        return f"{f // 1000}.{(f // 100) % 10}.{f % 100:02d}"

    def to_dict(self) -> dict:
        return {"firmware": self.firmware, "firmware_version": self.firmware_version,
                "model_number": self.model_number, "serial": self.serial, "model": self.model,
                "options": self.options, "lot": self.lot}


def _rx_summary(raw: bytes) -> str:
    return f"{len(raw)} bytes (first: {raw[:12].hex(' ')})" if raw else "no bytes at all"


class GX3Driver:
    """3DM-GX3-25 over pyserial (a real port, a pty, or a pyserial URL).

    Parameters
    ----------
    port : str
        Device path (``/dev/ttyUSB0``, a symlink to a pty) or a pyserial URL.
    baud : int
        Line speed; 115200 is the unit's default.
    timeout : float
        Seconds to wait for a command's reply.
    expected_model : str or None
        Model name (ID string 2) that :meth:`identify` insists on.
    stall_s : float
        While streaming, no valid record for this long raises (a timeout when
        no bytes arrive, a baud mismatch when only garbage arrives).
    pump : bool
        Read the port in its own thread (:class:`serialio.PortPump`), so a
        starved caller loses no byte; False reads it in the caller's thread.

    Examples
    --------
    >>> with GX3Driver("/tmp/gx3") as imu:            # doctest: +SKIP
    ...     info = imu.identify()
    ...     imu.set_sampling(rate_hz=200)
    ...     imu.start_streaming()
    ...     block = imu.read_samples(0.5)
    """

    MODEL = "3DM-GX3-25"

    def __init__(self, port: str, baud: int = 115200, *, timeout: float = 0.5,
                 expected_model: str | None = MODEL, stall_s: float = 3.0, exclusive: bool = True,
                 pump: bool = True):
        self.port = str(port)
        self.baud = int(baud)
        self.timeout = float(timeout)
        self.expected_model = expected_model
        self.stall_s = float(stall_s)
        self.exclusive = exclusive
        self._ser = None
        self.pump = pump
        self._pump: serialio.PortPump | None = None
        self.parser = StreamParser(())
        self.streaming: int | None = None
        self.settings: SamplingSettings | None = None
        self.info: DeviceInfo | None = None
        self.decoder = SampleDecoder()
        self._pending: list[np.ndarray] = []   # stream records that arrived during a command
        self._pending_discard = 0
        self._replies: dict[int, np.ndarray] = {}  # replies picked out of the stream (ask_in_stream)
        self._last_valid = time.monotonic()
        self._last_bytes = time.monotonic()
        self._garbage_since_valid = 0
        self._rx_log = bytearray()  # recent raw bytes, for diagnostics

    # ---------------------------------------------------------------- port
    def open(self) -> "GX3Driver":
        """Open the port and quiet the unit (stop continuous mode, flush input)."""
        self._ser = serialio.open_serial(self.port, self.baud, exclusive=self.exclusive)
        self._pump = self._start_pump(self._ser)
        self.parser = StreamParser((), little_endian=False)
        self.streaming = None
        self._pending.clear()
        self._write(cmd_stop())
        time.sleep(0.01)
        self._flush_input()
        return self

    def _start_pump(self, ser):
        """A reader thread of the port's descriptor (:class:`serialio.PortPump`); None for a port without one
        (a pyserial URL such as ``loop://``: it is read directly)."""
        if not self.pump:
            return None
        try:
            fd = ser.fileno()
        except Exception:  # pyserial raises its own kinds for ports without a descriptor
            return None
        return serialio.PortPump(fd, name=f"gx3-pump-{self.port}")

    def close(self):
        if self._ser is not None:
            try:
                if self.streaming is not None:
                    self._ser.write(cmd_stop())
            except Exception:
                pass
            if self._pump is not None:
                self._pump.close()
                self._pump = None
            try:
                self._ser.close()
            except Exception:
                pass
        self._ser = None
        self.streaming = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._ser.is_open

    def __enter__(self):
        if not self.is_open:
            self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def _require(self):
        if self._ser is None:
            raise DeviceDisconnected(self.port, f"port {self.port} is not open; call open() first")
        return self._ser

    def _write(self, data: bytes):
        ser = self._require()
        try:
            ser.write(data)
        except (serial.SerialException, OSError) as e:
            raise DeviceDisconnected(self.port, f"port {self.port}: write failed ({e}); "
                                     "the cable was probably pulled; plug it back in") from e

    def _read_raw(self) -> bytes:
        """Whatever is waiting, or block up to the port timeout for one byte."""
        ser = self._require()
        try:
            if self._pump is not None:
                data = self._pump.read(ser.timeout or 0.02)
            else:
                n = ser.in_waiting
                data = ser.read(n if n else 1)
        except (serial.SerialException, OSError) as e:
            raise DeviceDisconnected(self.port, f"port {self.port} disappeared ({e}); "
                                     "the cable was probably pulled; plug it back in") from e
        if data:
            self._last_bytes = time.monotonic()
            self._rx_log += data
            if len(self._rx_log) > 4096:
                del self._rx_log[:-4096]
        return data

    def _flush_input(self):
        """Drain bytes until the line is quiet for 20 ms (max 0.3 s)."""
        ser = self._require()
        end = time.monotonic() + 0.3
        quiet_since = time.monotonic()
        try:
            ser.reset_input_buffer()
        except Exception:
            pass
        if self._pump is not None:
            self._pump.clear()
        while time.monotonic() < end:
            if self._read_raw():
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since > 0.02:
                break
        self.parser.reset()
        self._rx_log.clear()

    # ---------------------------------------------------------------- transactions
    def _transact(self, command: bytes, reply: int, what: str, *, timeout: float | None = None) -> np.ndarray:
        """Send ``command`` and wait for its reply (stream records arriving meanwhile are kept)."""
        confirm = COMMANDS.get(command[0], (0, None))[1] is not None
        kinds = {reply} | ({0x21} if confirm else set())
        if self.streaming is not None:
            kinds.add(self.streaming)
        self.parser.kinds = kinds
        self._rx_log.clear()
        try:
            self._write(command)
            deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
            while time.monotonic() < deadline:
                data = self._read_raw()
                if not data:
                    continue
                p = self.parser.feed(data)
                if self.streaming is not None and self.streaming in p.records:
                    self._pending.append(p.records[self.streaming])
                    self._pending_discard += p.discarded
                if 0x21 in p.records and (reply not in p.records or
                                          p.positions[0x21][0] < p.positions[reply][0]):
                    raise CommandRejected(self.port, f"port {self.port}: the unit rejected {what} "
                                          f"(0x{command[0]:02X}) with 0x21 0x00 0x21 (wrong confirm bytes)")
                if reply in p.records:
                    return p.records[reply][0]
            raise self._silence_error(what, command[0], bytes(self._rx_log))
        finally:
            # Back to the stream alone, so 0x21/reply look-alikes inside data are not searched.
            self.parser.kinds = {self.streaming} if self.streaming is not None else ()

    def _silence_error(self, what: str, cmd: int, raw: bytes) -> DeviceError:
        wait = f"{self.timeout:g} s"
        if not raw:
            return DeviceTimeout(self.port, (
                f"no reply from {self.port} to {what} (0x{cmd:02X}) within {wait}: nothing was received. "
                "Check that the unit is powered, the cable is plugged in and this is the IMU's port."))
        if self._any_valid(raw):
            return DeviceTimeout(self.port, (
                f"{self.port} sends valid 3DM-GX3 records but did not answer {what} (0x{cmd:02X}) "
                f"within {wait}; reset the unit (power cycle) and retry."))
        return BaudMismatch(self.port, (
            f"{self.port} sent {_rx_summary(raw)} at {self.baud} baud but no valid 3DM-GX3 reply: "
            "the unit is probably set to another baud rate. Try --baud with one of "
            + ", ".join(str(b) for b in BAUDS) + ", or power-cycle the unit (115200 is its default)."))

    @staticmethod
    def _any_valid(raw: bytes) -> bool:
        for le in (False, True):
            p = StreamParser(tuple(k for k in SPECS if k != 0x21), little_endian=le)
            if p.feed(raw).count:
                return True
        return False

    # ---------------------------------------------------------------- identity
    def firmware(self) -> int:
        """0xE9: firmware number (1127 means 1.1.27)."""
        return int(self._transact(cmd_firmware(), 0xE9, "the firmware query")["firmware"])

    def id_string(self, selector: int) -> str:
        """0xEA: ID string ``selector`` (0 model number, 1 serial, 2 model name, 3 options, 4 lot)."""
        r = self._transact(cmd_id_string(selector), 0xEA, f"the ID string query {selector}")
        return bytes(r["text"]).decode("ascii", "replace").strip(" \x00")

    def identify(self) -> DeviceInfo:
        """Firmware and ID strings; raises :class:`DeviceMismatch` for another model."""
        fw = self.firmware()
        strings = [self.id_string(i) for i in range(5)]
        info = DeviceInfo(fw, strings[0], strings[1], strings[2], strings[3], strings[4])
        if self.expected_model and self.expected_model.upper() not in info.model.upper():
            raise DeviceMismatch(self.port, f"port {self.port} answers as {info.model or '(empty model name)'}, "
                                 f"expected {self.expected_model}; connect the right unit or choose its port")
        self.info = info
        return info

    # ---------------------------------------------------------------- settings
    def read_settings(self) -> SamplingSettings:
        return self._settings_from(self._transact(cmd_sampling(0), 0xDB, "the sampling-settings query"))

    def _settings_from(self, r) -> SamplingSettings:
        s = SamplingSettings(int(r["decimation"]), int(r["flags"]), int(r["window"]), int(r["mag_window"]),
                             int(r["up_comp"]), int(r["north_comp"]))
        self.settings = s
        self.parser.little_endian = s.little_endian
        if self.streaming is None:
            self.decoder.set_rate(s.rate_hz)
        return s

    def set_sampling(self, *, rate_hz: float | None = None, decimation: int | None = None,
                     window: int | None = None, mag_window: int | None = None,
                     little_endian: bool | None = None, flags: int | None = None,
                     store: bool = False) -> SamplingSettings:
        """0xDB set: output rate 1000 / decimation Hz, filter windows 1..32.

        Values the unit clamps come back as the settings in force; a rate that
        is not 1000/integer gets the nearest decimation.
        """
        if rate_hz is not None:
            if not (1.0 <= rate_hz <= 1000.0):
                raise InputError("rate_hz", f"{rate_hz} Hz is outside 1..1000 Hz (rate = 1000 / decimation)")
            decimation = int(round(1000.0 / rate_hz))
        if window is not None and not 1 <= window <= 32:
            raise InputError("window", f"filter window {window} is outside 1..32 samples")
        cur = self.settings or self.read_settings()
        fl = cur.flags if flags is None else int(flags)
        if little_endian is not None:
            fl = (fl | FLAG_LITTLE_ENDIAN) if little_endian else (fl & ~FLAG_LITTLE_ENDIAN)
        cmd = cmd_sampling(2 if store else 1,
                           cur.decimation if decimation is None else int(decimation), fl,
                           cur.window if window is None else int(window),
                           cur.mag_window if mag_window is None else int(mag_window),
                           cur.up_comp, cur.north_comp)
        return self._settings_from(self._transact(cmd, 0xDB, "the sampling-settings command"))

    def set_baud(self, baud: int, *, store: bool = False) -> int:
        """0xD9: change the line speed; the port follows after the reply."""
        if baud not in BAUDS:
            raise InputError("baud", f"{baud} is not supported; use one of {', '.join(map(str, BAUDS))}")
        r = self._transact(cmd_comm(2 if store else 1, baud), 0xD9, "the baud-rate command")
        new = int(r["baud"])
        time.sleep(0.01)
        self._require().baudrate = new
        self.baud = new
        self.parser.reset()
        return new

    def read_baud(self) -> int:
        return int(self._transact(cmd_comm(0, self.baud), 0xD9, "the communication-settings query")["baud"])

    def read_timer(self) -> int:
        return int(self._transact(cmd_timer(0), 0xD7, "the timer query")["timer"])

    def restart_timer(self, value: int = 0) -> int:
        """0xD7 func 1: restart the timer at ``value`` ticks."""
        return int(self._transact(cmd_timer(1, value), 0xD7, "the timer restart")["timer"])

    def mode(self) -> int:
        return int(self._transact(cmd_mode(0), 0xD4, "the mode query")["mode"])

    def set_mode(self, mode: int) -> int:
        if mode not in MODES:
            raise InputError("mode", f"mode {mode} is not one of {MODES}")
        return int(self._transact(cmd_mode(mode), 0xD4, "the mode command")["mode"])

    def reset(self):
        """0xFE soft reset (no reply); the unit comes back with its stored settings."""
        self._write(cmd_reset())
        self.streaming = None
        time.sleep(0.05)
        self._flush_input()
        self.settings = None

    # ---------------------------------------------------------------- biases
    def write_accel_bias(self, bias_m_s2) -> np.ndarray:
        """0xC9: write an accel bias (m/s^2, sent in g); returns the bias in force (m/s^2)."""
        b = np.asarray(bias_m_s2, dtype=float).reshape(3) / G
        r = self._transact(cmd_accel_bias(b), 0xC9, "the accel-bias command")
        return r["bias"].astype(np.float64) * G

    def write_gyro_bias(self, bias_rad_s) -> np.ndarray:
        """0xCA: write a gyro bias (rad/s); returns the bias in force."""
        r = self._transact(cmd_gyro_bias(np.asarray(bias_rad_s, dtype=float).reshape(3)), 0xCA,
                           "the gyro-bias command")
        return r["bias"].astype(np.float64)

    def capture_gyro_bias(self, duration_ms: int = 10000) -> np.ndarray:
        """0xCD: the unit averages its gyros for ``duration_ms`` (hold it still); returns rad/s."""
        if not 1 <= duration_ms <= 65535:
            raise InputError("duration_ms", f"{duration_ms} ms is outside 1..65535 (10000..30000 recommended)")
        r = self._transact(cmd_capture_gyro_bias(duration_ms), 0xCD, "the gyro-bias capture",
                           timeout=duration_ms / 1000.0 + self.timeout + 0.5)
        return r["bias"].astype(np.float64)

    def store_bias(self, *, accel: bool = True, gyro: bool = True):
        """0xD0: store the written biases in non-volatile memory."""
        for q, on, name in ((1, accel, "accel"), (2, gyro, "gyro")):
            if not on:
                continue
            r = self._transact(cmd_store_bias(q), 0xD0, f"the store-{name}-bias command")
            if int(r["quantity"]) == 0xFFFF:
                raise CommandRejected(self.port, f"port {self.port}: the unit refused to store the {name} bias")

    # ---------------------------------------------------------------- data
    def poll(self, record: int = 0xC2) -> dict:
        """Poll one data record; returns :func:`to_si` of it."""
        spec = DATA_RECORDS.get(record)
        if spec is None:
            cmd_poll(record)
        r = self._transact(cmd_poll(record), record, f"the poll for {spec.name}")
        return {k: (v[0] if np.ndim(v) else v) for k, v in to_si(np.atleast_1d(r)).items()}

    def read_temperature(self) -> dict:
        """0xD1: the four temperatures, also while streaming.

        While streaming the poll goes out between records and its 15-byte
        reply is picked out of the stream (records arriving meanwhile are
        kept for the next :meth:`read_records`); once a second that is 0.1 %
        of a 115200-baud line and leaves the stream's timer steps intact.
        Returns ``{"codes": [4], "sensors_c": [4], "imu_c", "timer"}``
        (sensors in :data:`TEMPERATURE_SENSORS` order; ``imu_c`` the mean of
        the three inertial boards).
        """
        return temperature_reading(self._transact(cmd_temperatures(), 0xD1, "the temperature poll"))

    def start_streaming(self, record: int = 0xC2, *, decoder: SampleDecoder | None = None):
        """0xC4: continuous mode for ``record``; checks the throughput limit of the baud.

        ``decoder``: keep this clock (t, gap detection) from an earlier stream,
        e.g. across a reconnect; by default a new stream starts at t = 0.
        """
        s = self.settings or self.read_settings()
        limit = MAX_RATE_HZ_31B.get(self.baud)
        if record == 0xC2 and limit is not None and s.rate_hz > limit:
            raise InputError("rate_hz", f"{s.rate_hz:g} Hz of 0xC2 records needs more than {self.baud} baud "
                             f"(limit {limit:g} Hz); lower the rate or raise the baud with set_baud()")
        self.decoder = decoder if decoder is not None else SampleDecoder()
        self.decoder.set_rate(s.rate_hz)
        self.streaming = None
        self._pending.clear()
        self.streaming = record
        try:
            self._transact(cmd_continuous(record), 0xC4, "the continuous-mode command")
        except Exception:
            self.streaming = None
            raise
        self.parser.kinds = {record}
        self._last_valid = time.monotonic()
        self._garbage_since_valid = 0

    def stop_streaming(self):
        """0xFA: stop continuous mode and drain what was in flight."""
        self._write(cmd_stop())
        self.streaming = None
        self._pending.clear()
        time.sleep(0.01)
        self._flush_input()

    def read_records(self, duration: float = 0.05) -> tuple[np.ndarray | None, int]:
        """Stream records received during about ``duration`` seconds.

        Returns ``(records or None, discarded_bytes)``. Raises
        :class:`DeviceDisconnected` when the port goes away, and after
        ``stall_s`` without a valid record :class:`DeviceTimeout` (silence) or
        :class:`BaudMismatch` (only garbage).
        """
        if self.streaming is None:
            raise DeviceError(self.port, "not streaming; call start_streaming() first")
        discarded = 0
        end = time.monotonic() + duration
        chunks = []
        while True:
            data = self._read_raw()
            if data:
                chunks.append(data)
            now = time.monotonic()
            if now >= end:
                break
            if data:
                # Let the block's bytes gather: a few reads and one parse per block, not a read and a parser
                # call per record (at 32 units x 200 Hz those kept the GIL busy). At most GATHER_S at a time:
                # a real UART's 4 KiB kernel buffer holds ~0.35 s at 115200 baud, 44 ms at 921600,
                # and it drops, not blocks.
                time.sleep(min(end - now, GATHER_S))
        rec, more = self._stream_records(chunks)
        if rec is None:
            self.check_stall()
        return rec, discarded + more

    def _stream_records(self, chunks) -> tuple[np.ndarray | None, int]:
        """The stream records in ``chunks`` (bytes) after those kept from a command: (records or None, discarded)."""
        parts = list(self._pending)
        discarded = self._pending_discard
        self._pending.clear()
        self._pending_discard = 0
        if chunks:
            p = self.parser.feed(b"".join(chunks))
            discarded += p.discarded
            self._garbage_since_valid += p.discarded
            r = p.records.get(self.streaming)
            if r is not None:
                parts.append(r)
                self._last_valid = time.monotonic()
                self._garbage_since_valid = 0
            for k, v in p.records.items():  # a reply asked for in the stream (ask_in_stream)
                if k != self.streaming:
                    self._replies[k] = v[-1]
        if not parts:
            return None, discarded
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)), discarded

    def check_stall(self) -> None:
        """Raise after ``stall_s`` without a valid stream record: :class:`BaudMismatch` when only garbage came,
        else :class:`DeviceTimeout` (once per stall period)."""
        stalled = time.monotonic() - self._last_valid
        if self.streaming is None or stalled <= self.stall_s:
            return
        self._last_valid = time.monotonic()  # one error per stall period
        if self._garbage_since_valid > 2 * SPECS[self.streaming].length:
            raise BaudMismatch(self.port, (
                f"{self.port}: {self._garbage_since_valid} bytes in {stalled:.1f} s at {self.baud} baud "
                "but no valid record; the baud rate is probably wrong (try "
                + ", ".join(str(b) for b in BAUDS) + ")"))
        raise DeviceTimeout(self.port, f"{self.port}: no data for {stalled:.1f} s while streaming; "
                            "check the cable and the unit's power")

    @property
    def port_pump(self) -> "serialio.PortPump | None":
        """The port's :class:`serialio.PortPump` while open (None without one: a pyserial URL)."""
        return self._pump

    def feed_stream(self, data: bytes) -> SampleBlock | None:
        """Decode stream bytes that the port pump handed over (its consumer, instead of :meth:`read_samples`).

        The caller owns the driver meanwhile (no command runs); records kept from a command come first.
        """
        if self.streaming is None:
            return None
        if data:
            self._last_bytes = time.monotonic()
        rec, discarded = self._stream_records([data] if data else [])
        if rec is None:
            return None
        return self.decoder.decode(rec, discarded_bytes=discarded)

    def ask_in_stream(self, command: bytes, reply: int) -> None:
        """Send ``command`` while streaming without leaving the stream: its reply is picked out of the bytes
        :meth:`feed_stream` decodes (:meth:`take_reply`). Call it from the thread that feeds the stream."""
        self._replies.pop(reply, None)
        self.parser.kinds = {self.streaming, reply}
        self._write(command)

    def take_reply(self, reply: int):
        """The reply record of an :meth:`ask_in_stream` once it came (None before); the stream alone after."""
        r = self._replies.pop(reply, None)
        if r is not None:
            self.parser.kinds = {self.streaming}
        return r

    def read_samples(self, duration: float = 0.05) -> SampleBlock | None:
        """0xC2 samples in SI received during about ``duration`` s (None if none)."""
        rec, discarded = self.read_records(duration)
        if rec is None:
            return None
        return self.decoder.decode(rec, discarded_bytes=discarded)

    def reconnect(self, timeout: float = 10.0, *, interval: float = 0.25, same_unit: bool = True) -> DeviceInfo:
        """Reopen the port after it went away (cable pulled, pty closed and reopened).

        Waits up to ``timeout`` s for the port to come back, identifies the
        unit (``same_unit``: it must have the serial number seen before),
        restores the sampling settings (a power-cycled unit comes back with
        its stored ones) and, if it was streaming, restarts streaming with the
        same decoder, so t continues and the outage shows as a gap.
        """
        was_streaming, settings, decoder, info = self.streaming, self.settings, self.decoder, self.info
        self.close()
        deadline = time.monotonic() + timeout
        last: DeviceError | None = None
        while True:
            try:
                self.open()
                new = self.identify()
                if same_unit and info is not None and new.serial != info.serial:
                    raise DeviceMismatch(self.port, (
                        f"another unit (serial {new.serial}) is now on {self.port}, expected serial {info.serial}; "
                        "plug the original unit back in (or connect the new one as a new device)"))
                cur = self.read_settings()
                if settings is not None and (cur.decimation, cur.window, cur.flags) != \
                        (settings.decimation, settings.window, settings.flags):
                    self.set_sampling(decimation=settings.decimation, window=settings.window, flags=settings.flags)
                if was_streaming is not None:
                    self.start_streaming(was_streaming, decoder=decoder)
                return new
            except DeviceMismatch:
                self.close()
                raise
            except (PortNotFound, DeviceDisconnected, DeviceTimeout, BaudMismatch) as e:
                self.close()
                last = e
                if time.monotonic() + interval > deadline:
                    raise DeviceTimeout(self.port, f"{self.port} did not come back within {timeout:g} s "
                                        f"(last: {last.message})") from e
                time.sleep(interval)

    # ---------------------------------------------------------------- helpers
    @classmethod
    def probe_baud(cls, port: str, bauds: Iterable[int] = BAUDS, *, timeout: float = 0.3) -> int | None:
        """The baud at which ``port`` answers the firmware query, or None."""
        for b in bauds:
            d = cls(port, b, timeout=timeout, expected_model=None)
            try:
                d.open()
                d.firmware()
                return b
            except DeviceError:
                continue
            finally:
                d.close()
        return None


def connect(port: str, baud: int = 115200, *, timeout: float = 0.5, expected_model: str | None = GX3Driver.MODEL,
            probe: bool = True, stall_s: float = 3.0) -> GX3Driver:
    """Open ``port`` and identify the unit; the driver comes back open.

    When the unit does not answer at ``baud`` (silence or garbage) and
    ``probe`` is true, the other supported bauds are tried so the message can
    say which one the unit uses.

    Raises
    ------
    PortNotFound, DeviceTimeout, BaudMismatch, DeviceMismatch, DeviceDisconnected
    """
    d = GX3Driver(port, baud, timeout=timeout, expected_model=expected_model, stall_s=stall_s)
    d.open()
    try:
        d.identify()
        return d
    except (DeviceTimeout, BaudMismatch) as e:
        d.close()
        if probe:
            other = GX3Driver.probe_baud(port, [b for b in BAUDS if b != baud], timeout=min(timeout, 0.3))
            if other is not None:
                raise BaudMismatch(port, f"{port} answers at {other} baud, not {baud}: use --baud {other} "
                                         f"(or set the unit back to {baud} with 0xD9)") from e
        raise
    except BaseException:
        d.close()
        raise


__all__ += ["connect", "MODES"]

"""A simulated 3DM-GX3-25 that speaks the real protocol on a pseudo-terminal.

The unit is built from :meth:`imulab.core.sim.ImuModel.gx3_25` (the project's
error model, so its truth is known) and behaves like the manual says:

* it samples internally at 1 kHz and averages the last ``window`` samples (the
  onboard moving-average filter, first null at 1000/window Hz), then outputs
  every ``decimation``-th sample (rate = 1000 / decimation Hz);
* the timer counts 62,500 ticks per second (62.5 per ms) and wraps at 2**32;
  it can start near the rollover for tests;
* ID strings and firmware 1127; settings, baud, timer, bias, store and mode
  commands with their confirm bytes (0x21 0x00 0x21 on a wrong pair);
* continuous mode is paced against a monotonic clock: record k is due at
  ``start + k * period`` exactly, so there is no sleep drift.

Its pose comes from a simulated fixture (a face up, a tilt, a small random
placement error) or a simulated rate table (:mod:`imulab.devices.ratetable`).
Faults can be injected for tests: garbage bytes, a corrupted record, dropped
records, unplug/replug (pty closed, new pty behind the same symlink), a unit
that never answers, another model's ID string, a different baud.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import select
import signal
import struct
import sys
import threading
import time

import numpy as np

from ..core import earth
from ..core import sim as coresim
from ..core.errors import InputError
from ..core.lazy import lazy
from . import gx3
from .serialio import PtyLink
from .thermal_sim import ThermalLag, apply_thermal

sps = lazy("scipy.signal")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = ["SimulatedGX3", "SimHost", "SimPose", "SimulatedFixture", "run_imu_simulator", "FAULTS"]

log = logging.getLogger(__name__)

FAULTS = ("garbage", "corrupt", "drop", "unplug", "replug", "silent", "identity", "baud")

_HIST = 1100  # internal samples kept: the longest window (1000 ms decimation) + margin
_SKIP_AFTER = 20000  # idle internal samples advanced analytically instead of drawn
#: Stream records computed ahead of the wire (s): one block of numpy work per AHEAD_S instead of a signal
#: chain run per record; each record still goes out alone at its due time. A command or a new pose sends
#: the chain back to where the block began and the records not sent yet are drawn again (_rewind). 1 s
#: blocks cost a 32-unit host a third less CPU, but each unit's block then took the host's thread for
#: milliseconds at a time and the records reached bench/live.py's server in bursts: its latency p50 rose
#: from 29-36 to 43-62 ms (interleaved runs, 2026-12-18); 0.1 s keeps the writes even.
AHEAD_S = 0.1
#: Commands that change nothing a streamed record holds and read no drawn sample (temperature, firmware,
#: device strings): they leave the records computed ahead as they are (the 1 Hz temperature poll used to
#: throw away and draw again half a block of every unit each second).
_READS_ONLY = frozenset((0xD1, 0xE9, 0xEA))
_MAG_NED_GAUSS = np.array([0.22, 0.0, 0.42])  # a mid-latitude field (simulator's choice)


def _vec(x):
    a = np.asarray(x, dtype=float)
    return np.full(3, float(a)) if a.shape == () else a


class _Noise:
    """Stateful white + Gauss-Markov + random-walk noise of a :class:`SensorModel`.

    The same discretisation as ``SensorModel.measure`` (exact Gauss-Markov
    step ``phi = exp(-1 / (fs tau))``, random-walk steps ``rw / sqrt(fs)``),
    but carried across calls so the in-run bias evolves continuously. Samples
    are drawn ``chunk`` at a time and handed out in order (cheap small takes).
    """

    def __init__(self, model: coresim.SensorModel, fs: float, rng: np.random.Generator, chunk: int = 1000):
        self.rng = rng
        self.chunk = chunk
        self.sigma_w = _vec(model.white) * math.sqrt(fs)
        self.bi = _vec(model.bias_instability)
        self.phi = math.exp(-1.0 / (fs * model.bias_corr_s))
        self.rw = _vec(model.random_walk) / math.sqrt(fs)
        self.has_gm = bool(np.any(self.bi > 0))
        self.has_rw = bool(np.any(self.rw > 0))
        if self.has_gm:
            # Imported now, when the unit is made, not at its first block: under load the import took
            # seconds, the unit's first answers came late and the host's driver marked it in error.
            sps.load()
        self.gm = rng.standard_normal(3) * self.bi  # stationary start
        self.walk = np.zeros(3)
        self._buf = np.zeros((0, 3))
        self._pos = 0

    def _draw(self, n: int) -> np.ndarray:
        out = self.rng.standard_normal((n, 3)) * self.sigma_w
        if self.has_gm:
            drive = self.rng.standard_normal((n, 3)) * (self.bi * math.sqrt(1.0 - self.phi**2))
            y, _ = sps.lfilter([1.0], [1.0, -self.phi], drive, axis=0, zi=(self.phi * self.gm)[None, :])
            self.gm = y[-1].copy()
            out += y
        if self.has_rw:
            w = self.walk + np.cumsum(self.rng.standard_normal((n, 3)) * self.rw, axis=0)
            self.walk = w[-1].copy()
            out += w
        return out

    def draw(self, n: int) -> np.ndarray:
        left = len(self._buf) - self._pos
        if n <= left:
            out = self._buf[self._pos:self._pos + n]
            self._pos += n
            return out
        head = self._buf[self._pos:]
        need = n - left
        self._buf = self._draw(max(self.chunk, need))
        self._pos = need
        return np.concatenate([head, self._buf[:need]])

    def state(self) -> tuple:
        """What :meth:`restore` needs to draw the same samples again (the buffer is never written in place)."""
        return self._buf, self._pos, self.gm.copy(), self.walk.copy(), self.rng.bit_generator.state

    def restore(self, st: tuple):
        self._buf, self._pos, gm, walk, self.rng.bit_generator.state = st
        self.gm, self.walk = gm.copy(), walk.copy()

    def skip(self, n: int):
        """Advance by n samples without drawing them (buffered ones are used up first)."""
        left = len(self._buf) - self._pos
        if n <= left:
            self._pos += n
            return
        n -= left
        self._buf, self._pos = np.zeros((0, 3)), 0
        if self.has_gm:
            pn = self.phi**n
            self.gm = pn * self.gm + self.bi * math.sqrt(max(0.0, 1.0 - pn * pn)) * self.rng.standard_normal(3)
        if self.has_rw:
            self.walk = self.walk + self.rw * math.sqrt(n) * self.rng.standard_normal(3)


class _History:
    """The last internal samples, appended in blocks (amortised, no per-tick full copy)."""

    def __init__(self, keep: int = _HIST):
        self.keep = keep
        self._a = np.zeros((4 * keep, 3))
        self._n = 0  # valid rows in _a

    def clear(self):
        self._n = 0

    def append(self, x: np.ndarray):
        k = len(x)
        if k >= self.keep:
            self._a[: self.keep] = x[-self.keep:]
            self._n = self.keep
            return
        if self._n + k > len(self._a):
            self._a[: self.keep - k] = self._a[self._n - (self.keep - k): self._n]
            self._n = self.keep - k
        self._a[self._n: self._n + k] = x
        self._n += k

    @property
    def data(self) -> np.ndarray:
        return self._a[max(0, self._n - self.keep): self._n]

    def state(self) -> np.ndarray:
        return self.data.copy()

    def restore(self, data: np.ndarray):
        self.clear()
        if len(data):
            self.append(data)

    def __len__(self) -> int:
        return min(self._n, self.keep)


def _rz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.zeros(np.shape(yaw) + (3, 3))
    m[..., 0, 0] = c
    m[..., 0, 1] = -s
    m[..., 1, 0] = s
    m[..., 1, 1] = c
    m[..., 2, 2] = 1.0
    return m


#: A knocked unit's jolt (SimPose.set_knock): m/s^2 and rad/s on every axis, far above the stillness limits.
KNOCK_ACCEL = 1.0
KNOCK_RATE = 0.3


class SimPose:
    """Attitude and motion of the simulated unit.

    ``mat_ns(t) = Rz(yaw0 + yaw_rate (t - t0)) @ A``: a static pose has
    ``yaw_rate = 0``; on a rate table A is the tilt (roll, pitch, placement
    error) and the table turns about the local vertical, ``yaw_rate =
    -Omega`` for ccw (a positive rotation about up is negative about NED
    down), ``+Omega`` for cw. True inputs in the sensor frame::

        f = mat_sn @ (0, 0, -g)
        w = mat_sn @ ((0, 0, yaw_rate) + omega_ie_n)     (Earth rate if latitude given)
    """

    def __init__(self, clock_s, gravity: float = earth.G0, latitude_deg: float | None = None):
        self._clock_s = clock_s
        self._lock = threading.Lock()
        self.gravity = float(gravity)
        self.latitude_deg = latitude_deg
        self._A = np.eye(3)
        self._yaw0 = 0.0
        self._t0 = 0.0
        self._yaw_rate = 0.0
        self._state = {"mount": "fixture", "face": "-z", "roll_deg": 0.0, "pitch_deg": 0.0,
                       "rpm": 0.0, "direction": "ccw", "placement_error_deg": 0.0}
        self._knock: tuple | None = None  # (t0, period_s, width_s): a loose unit rattling (set_knock)
        #: Counts the changes of pose or motion: records generated ahead for the old one are drawn again.
        self.version = 0

    def _earth_n(self):
        if self.latitude_deg is None:
            return np.zeros(3)
        lat = np.deg2rad(self.latitude_deg)
        return earth.RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])

    def _yaw_now(self, t):
        return self._yaw0 + self._yaw_rate * (t - self._t0)

    def set_static(self, mat_ns, **state):
        """Hold the unit still at ``mat_ns`` (keeps the current heading)."""
        with self._lock:
            t = self._clock_s()
            m = np.asarray(mat_ns, dtype=float)
            self._A, self._yaw0, self._t0, self._yaw_rate = m, 0.0, t, 0.0
            self._knock = None
            self._state.update(mount="fixture", rpm=0.0, **state)
            self.version += 1

    def set_knock(self, period_s: float = 0.6, width_s: float = 0.1):
        """Rattle where it is until the next placement: ``width_s`` of a jolt every ``period_s``
        (KNOCK_ACCEL and KNOCK_RATE on every axis), still in between."""
        with self._lock:
            self._knock = (self._clock_s(), float(period_s), float(width_s))
            self.version += 1

    def set_table(self, roll_deg: float, pitch_deg: float, rpm: float, direction: str,
                  placement=None, **state):
        """Unit on a rate table at roll/pitch, turning at rpm (docs/conventions.md §5 geometry)."""
        sign = 1.0 if direction == "ccw" else -1.0
        with self._lock:
            t = self._clock_s()
            yaw = self._yaw_now(t) if self._state.get("mount") == "table" else 0.0
            a = coresim.mat_ns_from_rph(np.deg2rad(roll_deg), np.deg2rad(pitch_deg), 0.0)
            if placement is not None:
                a = placement @ a
            self._A, self._yaw0, self._t0 = a, yaw, t
            self._yaw_rate = -sign * 2.0 * np.pi * rpm / 60.0
            self._state.update(mount="table", roll_deg=float(roll_deg), pitch_deg=float(pitch_deg),
                               rpm=float(rpm), direction=direction, face=None, **state)
            self.version += 1

    def inputs(self, t) -> tuple[np.ndarray, np.ndarray]:
        """True specific force (m/s^2) and rate (rad/s) in the sensor frame at times t (n,)."""
        t = np.asarray(t, dtype=float)
        with self._lock:
            a_t = self._A.T
            f = a_t @ np.array([0.0, 0.0, -self.gravity])
            w_tab = a_t @ np.array([0.0, 0.0, self._yaw_rate])
            e_n = self._earth_n()
            n = t.size
            f = np.tile(f, (n, 1))
            if not np.any(e_n):
                w = np.tile(w_tab, (n, 1))
            elif self._yaw_rate == 0.0:
                w = np.tile(w_tab + a_t @ (_rz(self._yaw0).T @ e_n), (n, 1))
            else:
                rz_t = np.swapaxes(_rz(self._yaw_now(t)), -1, -2)
                w = w_tab + (rz_t @ e_n) @ self._A  # (A^T Rz^T e)^T = e^T Rz A
            if self._knock is not None:
                t0, period, width = self._knock
                jolt = (t >= t0) & (np.mod(t - t0, period) < width)
                f[jolt] += KNOCK_ACCEL  # f and w are fresh arrays (np.tile, sums)
                w[jolt] += KNOCK_RATE
            return f, w

    def mat_ns(self, t) -> np.ndarray:
        """Attitude (sensor -> NED) at times t, shape (n, 3, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        with self._lock:
            return _rz(self._yaw_now(t)) @ self._A

    def state(self) -> dict:
        with self._lock:
            return dict(self._state)


class SimulatedFixture:
    """A six-face fixture holding a simulated unit (``set_face``) or any attitude.

    Each placement adds a random rotation of ``placement_error_deg`` sigma per
    axis (a machined cube is good to ~0.05 deg), drawn from the simulator's
    seeded generator.
    """

    kind = "fixture"

    def __init__(self, imu: "SimulatedGX3", *, placement_error_deg: float = 0.05):
        self.imu = imu
        self.placement_error_deg = float(placement_error_deg)
        self._knocks: dict[str, int] = {}

    def knock_on(self, face: str, times: int = 1):
        """The next ``times`` times the unit is turned ``face`` up it rattles there (SimPose.set_knock) until
        it is turned again: every capture of that face fails its stillness check; a retake turns it again."""
        if face not in earth.FACE_UP:
            raise InputError("face", f"{face!r} is not a face; use one of {' '.join(earth.FACES)}")
        self._knocks[face] = int(times)

    def set_face(self, label: str, *, yaw_deg: float = 0.0):
        """Put the unit with ``label`` (``+x -x +y -y +z -z``) up."""
        if label not in earth.FACE_UP:
            raise InputError("face", f"{label!r} is not a face; use one of {' '.join(earth.FACES)}")
        m = coresim.face_attitude(label, yaw_deg=yaw_deg, tilt_error_deg=self.placement_error_deg,
                                  rng=self.imu._rng_place)
        nominal = coresim.face_attitude(label, yaw_deg=yaw_deg)
        err = _angle_between(m, nominal)
        self.imu.pose.set_static(m, face=label, roll_deg=coresim.FACE_RP[label][0],
                                 pitch_deg=coresim.FACE_RP[label][1], placement_error_deg=err)
        if self._knocks.get(label, 0) > 0:
            self._knocks[label] -= 1
            self.imu.pose.set_knock()

    def set_attitude(self, roll_deg: float, pitch_deg: float, yaw_deg: float = 0.0):
        """Hold the unit at an arbitrary roll/pitch/yaw (no placement error)."""
        m = coresim.mat_ns_from_rph(*np.deg2rad([roll_deg, pitch_deg, yaw_deg]))
        self.imu.pose.set_static(m, face=None, roll_deg=float(roll_deg), pitch_deg=float(pitch_deg),
                                 placement_error_deg=0.0)

    def state(self) -> dict:
        s = self.imu.pose.state()
        return {"mount": s["mount"], "face": s.get("face"), "placement_error_deg": s.get("placement_error_deg")}


def _angle_between(a, b) -> float:
    r = np.asarray(a) @ np.asarray(b).T
    return float(np.rad2deg(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def _euler(mat_ns):
    """Roll, pitch, yaw (Z-Y-X) from sensor->NED matrices (n, 3, 3)."""
    roll = np.arctan2(mat_ns[:, 2, 1], mat_ns[:, 2, 2])
    pitch = -np.arcsin(np.clip(mat_ns[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(mat_ns[:, 1, 0], mat_ns[:, 0, 0])
    return np.column_stack([roll, pitch, yaw])


def _quaternion(m):
    """Scalar-first unit quaternion of rotation matrices (n, 3, 3) (Shepperd, w-branch with guard)."""
    tr = np.trace(m, axis1=1, axis2=2)
    q = np.empty((m.shape[0], 4))
    w = np.sqrt(np.maximum(1.0 + tr, 1e-12)) / 2.0
    q[:, 0] = w
    q[:, 1] = (m[:, 2, 1] - m[:, 1, 2]) / (4 * w)
    q[:, 2] = (m[:, 0, 2] - m[:, 2, 0]) / (4 * w)
    q[:, 3] = (m[:, 1, 0] - m[:, 0, 1]) / (4 * w)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class SimulatedGX3:
    """A 3DM-GX3-25 on a pseudo-terminal, serving the single-byte protocol.

    Parameters
    ----------
    seed : int or None
        Seeds the unit's errors (``ImuModel.gx3_25(seed)``), its noise and its
        placements; None draws one (see :attr:`seed`).
    model : ImuModel, optional
        Use this error model instead.
    link : str, optional
        Symlink to publish the pty under (what the host opens).
    baud : int
        The unit's line speed (the host must match it).
    decimation, window : int
        Power-up sampling settings (vendor defaults 10 -> 100 Hz, window 15).
    timer_start : int
        Timer value at power-up (e.g. ``2**32 - 62500`` to roll over after 1 s).
    latitude_deg : float, optional
        Include Earth rate in the true rate.
    gravity : float
        Local gravity (m/s^2).
    model_name, serial, firmware
        Identity (ID string 2, ID string 1, 0xE9).
    placement_error_deg : float
        Sigma of the random placement error of fixture faces.
    thermal : ThermalModel, optional
        Bias and scale against temperature and the thermal lags (default
        ``ThermalModel.gx3_25`` drawn from the seed). The air around the unit
        is ``lag.ambient`` (:class:`~imulab.devices.thermal_sim.ThermalLag`, a function of the clock, 25 C unless a
        :class:`~imulab.devices.chamber.SimulatedChamber` holds the unit); the
        case follows it with ``tau_case_s``, the sensor die follows the case
        with ``tau_sensor_s``. Biases follow the die; the 0xD1 codes read the
        boards (the case), so ramps show lag and hysteresis.
    line_buffer : int
        Bytes kept for a host that does not read (beyond the pty's own ~20 kB);
        older ones are lost on the wire (``stats["bytes_overflow"]``). A real
        serial port's kernel buffer holds ~4 kB.
    """

    #: Fixed offsets (C) of the four temperature sensors from the case temperature
    #: (the mag board sits apart; the inertial boards average to the case).
    SENSOR_OFFSETS_C = (0.8, 0.1, -0.1, 0.0)

    def __init__(self, seed: int | None = None, *, model: coresim.ImuModel | None = None,
                 link: str | None = None, baud: int = 115200, decimation: int = 10, window: int = 15,
                 timer_start: int = 0, latitude_deg: float | None = None, gravity: float = earth.G0,
                 model_name: str = "3DM-GX3-25", serial: str | None = None, firmware: int = 1127,
                 placement_error_deg: float = 0.05, clock=time.monotonic,
                 thermal: coresim.ThermalModel | None = None, ambient_c: float = 25.0,
                 line_buffer: int = 65536):
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**31))
        self.seed = int(seed)
        self.model = model if model is not None else coresim.ImuModel.gx3_25(self.seed)
        ss = np.random.SeedSequence([self.seed, 0x6733])
        r_noise_a, r_noise_g, r_place, r_fault = (np.random.default_rng(s) for s in ss.spawn(4))
        self._rng_place = r_place
        self._rng_fault = r_fault
        self.clock = clock
        self.link = PtyLink(link)
        self.model_name = model_name
        self.serial = serial if serial is not None else f"{10000 + self.seed % 90000}"
        self.firmware = int(firmware)
        self.strings = {0: "6225-4220", 1: self.serial, 2: model_name, 3: "5g 300dps", 4: "SIM"}
        self._t_boot = clock()
        self.thermal = thermal if thermal is not None else coresim.ThermalModel.gx3_25([self.seed, 0x7E])
        #: Case and die temperatures following the air (:attr:`ThermalLag.ambient`, 25 C unless in a chamber).
        self.lag = ThermalLag(self.thermal, self._t_boot, ambient_c)
        self.pose = SimPose(self.device_time, gravity=gravity, latitude_deg=latitude_deg)
        self.fixture = SimulatedFixture(self, placement_error_deg=placement_error_deg)
        self.fixture.set_face("-z")
        self._noise_a = _Noise(self.model.accel, 1000.0, r_noise_a)
        self._noise_g = _Noise(self.model.gyro, 1000.0, r_noise_g)
        self._power_baud = int(baud)
        self._stored = {"decimation": int(decimation), "flags": 0x0003, "window": int(window),
                        "mag_window": 17, "up_comp": 10, "north_comp": 10, "baud": int(baud),
                        "accel_bias_g": np.zeros(3), "gyro_bias": np.zeros(3)}
        self._timer_start = int(timer_start) % gx3.TIMER_MODULUS
        self.line_buffer = int(line_buffer)
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._host: SimHost | None = None
        self._left_host = False
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._actions: list = []
        self.silent = False
        #: Timer values of the records handed to the line (for loss accounting in tests).
        self.sent_timers: collections.deque = collections.deque(maxlen=200000)
        #: ``clock()`` when each of those records was written (same order), for latency benches.
        self.sent_times: collections.deque = collections.deque(maxlen=200000)
        self.stats = {"records_sent": 0, "records_dropped": 0, "records_corrupted": 0,
                      "records_unplugged": 0, "garbage_bytes": 0, "bytes_written": 0,
                      "bytes_overflow": 0, "commands": 0, "unplugs": 0}
        self._boot(first=True)

    # ---------------------------------------------------------------- state
    def _boot(self, first=False):
        """Power-up / soft-reset state: stored settings, timer restarted."""
        self._ahead: dict | None = None  # stream records computed ahead (_fill)
        st = self._stored
        self.decimation, self.flags = st["decimation"], st["flags"]
        self.window, self.mag_window = st["window"], st["mag_window"]
        self.up_comp, self.north_comp = st["up_comp"], st["north_comp"]
        self.baud = st["baud"] if not first else self._power_baud
        self.accel_bias_g = np.array(st["accel_bias_g"], dtype=float)
        self.gyro_bias = np.array(st["gyro_bias"], dtype=float)
        self.mode = 1
        self.continuous = 0xC2
        self.streaming = False
        self._k_next = 0
        self._m_stream0 = 0
        m = self._m_now()
        start = self._timer_start if first else 0
        self._timer_base = start - (m * 125) // 2
        if first:
            self._m_gen = 0
            self._hist_a = _History()
            self._hist_w = _History()
            self._hist_start = 0
            self._inbuf = bytearray()
            self._in_time = 0.0
            self._out = bytearray()
            self._pending_drop = 0
            self._pending_corrupt = 0
            self._pending_garbage = 0
        self._capture = None  # gyro-bias capture (0xCD) in progress
        self._scheduled: list = []

    def _thermal_at(self, t_clock) -> tuple[np.ndarray, np.ndarray]:
        """Case and die temperatures (C) at ``clock()`` times (:meth:`ThermalLag.at`)."""
        return self.lag.at(t_clock)

    def thermal_lags(self) -> list[ThermalLag]:
        """What a simulated chamber puts in its air: this unit's one lag."""
        return [self.lag]

    def temperatures(self) -> dict:
        """True case and die temperatures now (C)."""
        with self._lock:
            c, d = self._thermal_at(self.clock())
        return {"case_c": float(c[0]), "sensor_c": float(d[0])}

    def device_time(self) -> float:
        """Seconds since power-up on the simulator's clock."""
        return self.clock() - self._t_boot

    def _m_now(self) -> int:
        return int(math.floor((self.clock() - self._t_boot) * 1000.0))

    def timer_at(self, m) -> np.ndarray:
        """Timer value at internal sample index m (62.5 ticks per ms, u32)."""
        return (self._timer_base + (np.asarray(m, dtype=np.int64) * 125) // 2) % gx3.TIMER_MODULUS

    @property
    def rate_hz(self) -> float:
        return 1000.0 / self.decimation

    @property
    def port(self) -> str | None:
        """The path the host opens (the symlink if given)."""
        return self.link.path

    def truth(self) -> dict:
        """True parameters as the data show them (docs/contract.md §2.4's ``truth`` shape, SI).

        ``{"accel": {"bias", "matrix", "scale", "misalignment"}, "gyro": {... ,
        "g_sensitivity"}}``; the biases already include the effect of biases
        written to the unit (0xC9/0xCA/0xCD), which it subtracts from its output.
        """
        t = self.model.truth()
        with self._lock:
            t["accel"]["bias"] = (self.model.accel.bias - self.accel_bias_g * gx3.G).tolist()
            t["gyro"]["bias"] = (self.model.gyro.bias - self.gyro_bias).tolist()
            t["onboard_bias"] = {"accel": (self.accel_bias_g * gx3.G).tolist(), "gyro": self.gyro_bias.tolist()}
            th = self.thermal.bias_poly(self.model)
            th["accel_bias_poly"] = [[row[0] - ob] + row[1:] for row, ob in
                                     zip(th["accel_bias_poly"], (self.accel_bias_g * gx3.G).tolist())]
            th["gyro_bias_poly"] = [[row[0] - ob] + row[1:] for row, ob in
                                    zip(th["gyro_bias_poly"], self.gyro_bias.tolist())]
            t["thermal"] = th
        return t

    def true_inputs(self) -> dict:
        """The true specific force and rate now (sensor frame, SI) and the pose."""
        t = self.device_time()
        f, w = self.pose.inputs(np.array([t]))
        return {"specific_force": f[0].tolist(), "rate": w[0].tolist(),
                "mat_ns": self.pose.mat_ns(t)[0].tolist(), **self.pose.state()}

    def expected_output(self) -> dict:
        """Noise-free mean output (accel m/s^2, gyro rad/s) for the current pose."""
        tr = self.truth()
        inp = self.true_inputs()
        f, w = np.array(inp["specific_force"]), np.array(inp["rate"])
        a = np.array(tr["accel"]["bias"]) + np.array(tr["accel"]["matrix"]) @ f
        g = np.array(tr["gyro"]["bias"]) + np.array(tr["gyro"]["matrix"]) @ w
        if "g_sensitivity" in tr["gyro"]:
            g = g + np.array(tr["gyro"]["g_sensitivity"]) @ f
        return {"accel": a, "gyro": g}

    # ---------------------------------------------------------------- lifecycle
    def start(self, host: "SimHost | None" = None) -> "SimulatedGX3":
        """Serve the protocol in a thread of its own, or in ``host``'s one thread with its other units."""
        if self._thread is not None:
            return self
        self.link.plug()
        self._stop.clear()
        if host is not None:
            self._host = host
            self._thread = host.add(self)
            return self
        self._thread = threading.Thread(target=self._run, name=f"sim-gx3-{self.serial}", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop serving and remove the symlink."""
        self._stop.set()
        self._wake()
        if self._host is not None:
            self._host.remove(self)
            self._host = None
            self._thread = None
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.link.close()

    def close(self):
        self.stop()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def _wake(self):
        if self._host is not None:
            self._host.wake()
            return
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _in_loop(self, fn):
        """Run fn in the I/O thread (which alone touches the pty fds)."""
        if self._thread is None or threading.current_thread() is self._thread:
            with self._lock:
                return fn()
        done = threading.Event()
        box = {}

        def job():
            try:
                box["r"] = fn()
            except BaseException as e:  # pragma: no cover - surfaced to the caller
                box["e"] = e
            done.set()

        with self._lock:
            self._actions.append(job)
        self._wake()
        if not done.wait(5.0):
            raise TimeoutError("simulator loop did not respond")
        if "e" in box:
            raise box["e"]
        return box.get("r")

    # ---------------------------------------------------------------- faults
    def inject_garbage(self, nbytes: int = 64):
        """Random bytes before the next streamed record."""
        with self._lock:
            self._pending_garbage += int(nbytes)

    def corrupt_next(self, count: int = 1):
        """Flip a data byte in each of the next ``count`` records (bad checksum)."""
        with self._lock:
            self._pending_corrupt += int(count)

    def drop_next(self, count: int = 1):
        """Do not send the next ``count`` records (the timer still advances)."""
        with self._lock:
            self._pending_drop += int(count)

    def unplug(self):
        """Pull the cable: the pty is closed and the symlink removed (the unit keeps running)."""
        def f():
            self.link.unplug()
            self._out.clear()
            self._inbuf.clear()
            self.stats["unplugs"] += 1
        self._in_loop(f)

    def replug(self, *, power_cycle: bool = False) -> str:
        """Plug the cable back: a new pty behind the same symlink (optionally a reboot)."""
        def f():
            if power_cycle:
                self._boot()
            return self.link.plug()
        return self._in_loop(f)

    def set_silent(self, silent: bool = True):
        """A unit that never answers (reads commands, sends nothing)."""
        with self._lock:
            self.silent = bool(silent)

    def set_identity(self, model_name: str | None = None, serial: str | None = None):
        with self._lock:
            if model_name is not None:
                self.model_name = model_name
                self.strings[2] = model_name
            if serial is not None:
                self.serial = serial
                self.strings[1] = serial

    def set_device_baud(self, baud: int):
        """Change the unit's baud behind the host's back (a baud mismatch)."""
        with self._lock:
            self.baud = int(baud)

    # ---------------------------------------------------------------- signal chain
    def _generate_to(self, m_end: int):
        """Draw internal 1 kHz samples up to index m_end (exclusive)."""
        n = m_end - self._m_gen
        if n <= 0:
            return
        if n > _SKIP_AFTER and self._capture is None:
            skip = n - _HIST
            self._noise_a.skip(skip)
            self._noise_g.skip(skip)
            self._m_gen += skip
            self._hist_a.clear()
            self._hist_w.clear()
            self._hist_start = self._m_gen
            n = m_end - self._m_gen
        while n > 0:
            k = min(n, 5000)
            m = np.arange(self._m_gen, self._m_gen + k)
            f, w = self.pose.inputs(m / 1000.0)
            acc, gyr = self.model.accel, self.model.gyro
            a = acc.deterministic(f) + self._noise_a.draw(k)
            g = gyr.deterministic(w, specific_force=f) + self._noise_g.draw(k)
            # thermal: bias and scale follow the die temperature (sampled every 100 ms, interpolated)
            tc = self._t_boot + m / 1000.0
            knots = tc[::100] if len(tc) > 1 else tc
            _, die_k = self._thermal_at(np.append(knots, tc[-1]))
            die = np.interp(tc, np.append(knots, tc[-1]), die_k)
            a, g = apply_thermal(self.model, self.thermal, die, a, g, f, w)
            a, g = _saturate_quantize(acc, a), _saturate_quantize(gyr, g)
            if self._capture is not None:
                c0, c1 = self._capture["m0"], self._capture["m1"]
                sel = (m >= c0) & (m < c1)
                self._capture["sum"] += g[sel].sum(axis=0)
                self._capture["n"] += int(sel.sum())
            self._hist_a.append(a)
            self._hist_w.append(g)
            self._m_gen += k
            self._hist_start = self._m_gen - len(self._hist_a)
            n -= k

    def _window(self, hist: "_History", ms: np.ndarray, width: int, mean: bool) -> np.ndarray:
        """Mean (or sum) over the ``width`` internal samples ending at each index in ms."""
        h = hist.data
        # A host that fell far behind (a loaded machine) can ask for records whose window has left the
        # history: they get the oldest samples kept instead of a crash of the streaming thread.
        hi = np.clip(ms - self._hist_start + 1, 1, len(h))
        lo = np.maximum(hi - width, 0)
        base = int(lo.min())  # only the tail that the windows touch
        c = np.empty((int(hi.max()) - base + 1, 3))
        c[0] = 0.0
        np.cumsum(h[base:int(hi.max())], axis=0, out=c[1:])
        s = c[hi - base] - c[lo - base]
        return s / (hi - lo)[:, None] if mean else s

    def _outputs(self, kind: int, ms: np.ndarray) -> dict:
        """Field values of records of ``kind`` at internal indices ms (after the onboard filter)."""
        self._generate_to(int(ms[-1]) + 1)
        spec = gx3.DATA_RECORDS[kind]
        names = {f[0] for f in spec.fields}
        v = {"timer": self.timer_at(ms)}
        accel_g = rate = None
        if names & {"accel", "accel_raw"}:
            accel_g = self._window(self._hist_a, ms, self.window, True) / gx3.G - self.accel_bias_g
        if names & {"rate", "rate_raw"}:
            rate = self._window(self._hist_w, ms, self.window, True) - self.gyro_bias
        if "accel" in names:
            v["accel"] = accel_g
        if "rate" in names:
            v["rate"] = rate
        if "accel_raw" in names:  # ADC codes (simulator's scaling: +-5 g and +-300 deg/s over 16 bits)
            v["accel_raw"] = np.round(32768.0 + accel_g * (32768.0 / 5.0))
            v["rate_raw"] = np.round(32768.0 + rate * (32768.0 / np.deg2rad(300.0)))
        if "delta_angle" in names:  # integrals over the output period (rad, g*s)
            period_s = self.decimation * 1e-3
            v["delta_angle"] = (self._window(self._hist_w, ms, self.decimation, True) - self.gyro_bias) * period_s
            v["delta_velocity"] = (self._window(self._hist_a, ms, self.decimation, True) / gx3.G
                                   - self.accel_bias_g) * period_s
        if names & {"matrix", "euler", "mag", "quaternion"}:
            m_ns = self.pose.mat_ns(ms / 1000.0)
            m_sn = np.swapaxes(m_ns, 1, 2)
            if "matrix" in names:
                v["matrix"] = m_sn  # v_local = M v_earth
            if "euler" in names:
                v["euler"] = _euler(m_ns)
            if "quaternion" in names:
                v["quaternion"] = _quaternion(m_ns)
            if "mag" in names:
                v["mag"] = m_sn @ _MAG_NED_GAUSS + self._rng_fault.normal(0.0, 1e-3, (len(ms), 3))
        if "temperature" in names:
            case, _ = self._thermal_at(self._t_boot + ms / 1000.0)
            c = case[:, None] + np.asarray(self.SENSOR_OFFSETS_C)[None, :] + self._rng_fault.normal(0.0, 0.03, (len(ms), 4))
            v["temperature"] = gx3.temperature_codes(c)
        return v

    def _encode(self, kind: int, values: dict, n: int) -> bytes:
        le = bool(self.flags & gx3.FLAG_LITTLE_ENDIAN)
        return gx3.encode_records(kind, values, n, little_endian=le)

    # ---------------------------------------------------------------- I/O loop
    def _run(self):
        while not self._stop.is_set():
            self._run_actions()
            fd = self.link.master
            timeout = self._next_timeout()
            rl = [self._wake_r] + ([fd] if fd is not None else [])
            wl = [fd] if (fd is not None and self._out) else []
            try:
                r, w, _ = select.select(rl, wl, [], timeout)
            except (OSError, ValueError):
                continue
            if self._wake_r in r:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    pass
            self._step(fd, fd is not None and fd in r)

    def _run_actions(self):
        with self._lock:
            actions, self._actions = self._actions, []
        for job in actions:
            with self._lock:
                job()

    def _step(self, fd, readable: bool):
        """Take the host's commands (``readable``: the pty ``fd`` has bytes), send what is due."""
        with self._lock:
            if self._left_host:  # it left its SimHost during the host's turn (its pty may be closed)
                return
            if readable and self.link.master == fd:
                self._receive(self.link.read(4096))
            self._tick()
            self._flush()

    def _next_timeout(self) -> float:
        with self._lock:
            t = 0.05
            now = self.clock()
            if self.streaming:
                m = self._m_stream0 + self._k_next * self.decimation
                t = min(t, max(0.0, self._t_boot + m / 1000.0 - now))
            for due, _ in self._scheduled:
                t = min(t, max(0.0, self._t_boot + due / 1000.0 - now))
            if self._inbuf:
                t = min(t, 0.05)
            return t

    def _mismatch(self) -> bool:
        host = self.link.host_baud()
        return host is not None and host != self.baud

    def _send(self, data: bytes):
        """Queue bytes for the host, as they would arrive at the host's baud."""
        if not data or self.link.master is None:
            return
        if self._mismatch():
            # Wrong line speed: the host's UART sees framing garbage, not the bytes.
            host = self.link.host_baud() or self.baud
            n = max(1, int(len(data) * host / self.baud))
            data = self._rng_fault.integers(0, 256, n, dtype=np.uint8).tobytes()
        self._out += data
        self._flush()  # what the host's buffer takes first (a starved thread's catch-up comes in one burst)
        if len(self._out) > self.line_buffer:  # nobody reads: the oldest bytes are lost on the wire
            cut = len(self._out) - self.line_buffer
            del self._out[:cut]
            self.stats["bytes_overflow"] += cut

    def _flush(self):
        while self._out and self.link.master is not None:
            n = self.link.write(bytes(self._out[:16384]))
            if n <= 0:
                break
            del self._out[:n]
            self.stats["bytes_written"] += n

    def _receive(self, data: bytes):
        if not data:
            return
        if self.silent or self._mismatch():
            return  # never answers / framing errors at the wrong baud
        self._inbuf += data
        self._in_time = self.clock()
        self._parse_commands()

    def _parse_commands(self):
        buf = self._inbuf
        while buf:
            c = buf[0]
            spec = gx3.COMMANDS.get(c)
            if spec is None:
                del buf[0]
                continue
            length, confirm = spec
            if len(buf) < length:
                if self.clock() - self._in_time > 0.25:  # a cut command: give up on it
                    del buf[0]
                    continue
                break
            cmd = bytes(buf[:length])
            del buf[:length]
            self.stats["commands"] += 1
            if confirm is not None and (cmd[1], cmd[2]) != confirm:
                self._send(b"\x21\x00\x21")
                continue
            self._execute(cmd)

    def _reply(self, cmd: int, values: dict):
        self._send(self._encode(cmd, values, 1))

    def _execute(self, cmd: bytes):
        if cmd[0] not in _READS_ONLY:
            self._rewind()  # what the command changes applies from the records not sent yet
        c = cmd[0]
        m = self._m_now()
        if c in gx3.DATA_RECORDS:
            self._send(self._encode(c, self._outputs(c, np.array([m])), 1))
        elif c == 0xC4:
            rec = cmd[3]
            if rec != 0 and rec not in gx3.DATA_RECORDS:
                self._send(b"\x21\x00\x21")
                return
            # A real unit sent every record due before the command in its time: a simulator thread that
            # was starved sends them now, before it restarts the stream (else they would be lost).
            self._stream_due(m)
            self._reply(0xC4, {"record": rec, "timer": self.timer_at(m)})
            if rec == 0:
                self._stop_stream()
            elif self.streaming and rec == self.continuous:
                pass  # already streaming this record: it goes on at its cadence (no step in the timer)
            else:
                self.continuous = rec
                self._start_stream(m)
        elif c == 0xFA:
            self._stop_stream()
        elif c == 0xFE:
            self._boot()
            self._out.clear()
        elif c == 0xE9:
            self._reply(0xE9, {"firmware": self.firmware})
        elif c == 0xEA:
            text = self.strings.get(cmd[1], "")[:16].ljust(16).encode("ascii")
            self._reply(0xEA, {"selector": cmd[1], "text": text})
        elif c == 0xDB:
            self._sampling(cmd, m)
        elif c == 0xD9:
            self._comm(cmd)
        elif c == 0xD7:
            func, value = cmd[3], int.from_bytes(cmd[4:8], "big")
            if func == 1:
                self._timer_base = value - (m * 125) // 2
            self._reply(0xD7, {"timer": self.timer_at(m)})
        elif c in (0xC9, 0xCA):
            b = np.frombuffer(cmd[3:15], dtype=">f4").astype(float)
            if c == 0xC9:
                self.accel_bias_g = b
            else:
                self.gyro_bias = b
            self._reply(c, {"bias": b, "timer": self.timer_at(m)})
        elif c == 0xCD:
            ms = max(1, int.from_bytes(cmd[3:5], "big"))
            self._generate_to(m + 1)
            self._capture = {"m0": m + 1, "m1": m + 1 + ms, "sum": np.zeros(3), "n": 0}
            self._scheduled.append((m + 1 + ms, self._finish_capture))
        elif c == 0xD0:
            q = int.from_bytes(cmd[3:5], "big")
            if q == 1:
                self._stored["accel_bias_g"] = self.accel_bias_g.copy()
            elif q == 2:
                self._stored["gyro_bias"] = self.gyro_bias.copy()
            else:
                q = 0xFFFF
            self._reply(0xD0, {"quantity": q, "timer": self.timer_at(m)})
        elif c == 0xD4:
            mode = cmd[3]
            if mode in gx3.MODES:
                if mode == 2:
                    self._start_stream(m)
                else:
                    self._stop_stream()
                self.mode = mode
            self._reply(0xD4, {"mode": self.mode})

    def _finish_capture(self, m_due: int):
        self._generate_to(m_due)
        cap, self._capture = self._capture, None
        bias = cap["sum"] / max(cap["n"], 1)
        self.gyro_bias = bias
        self._reply(0xCD, {"bias": bias, "timer": self.timer_at(m_due)})

    def _sampling(self, cmd: bytes, m: int):
        (func, dec, flags, win, magwin, up, north, _power) = struct.unpack(">BHHBBHHB", cmd[3:15])
        if func in (1, 2, 3):
            self.decimation = int(min(max(dec, 1), 1000))
            self.flags = int(flags) & 0x1133
            self.window = int(min(max(win, 1), 32))
            self.mag_window = int(min(max(magwin, 1), 32))
            self.up_comp, self.north_comp = int(up), int(north)
            if func == 2:
                for k in ("decimation", "flags", "window", "mag_window", "up_comp", "north_comp"):
                    self._stored[k] = getattr(self, k)
            if self.streaming:
                self._start_stream(m)
        if func != 3:
            self._reply(0xDB, {"decimation": self.decimation, "flags": self.flags, "window": self.window,
                               "mag_window": self.mag_window, "up_comp": self.up_comp,
                               "north_comp": self.north_comp})

    def _comm(self, cmd: bytes):
        port, func = cmd[3], cmd[4]
        baud = int.from_bytes(cmd[5:9], "big")
        new = self.baud
        if func in (1, 2, 3):
            new = min(gx3.BAUDS, key=lambda b: abs(b - baud))  # out-of-range values are clamped
            if func == 2:
                self._stored["baud"] = new
        if func != 3:
            self._reply(0xD9, {"port": port, "baud": new, "config": cmd[9], "reserved": 0})
        self._flush()
        self.baud = new  # the new speed takes effect after the reply

    def _start_stream(self, m: int):
        self._rewind()
        self.streaming = True
        self.mode = 2
        self._m_stream0 = m + self.decimation
        self._k_next = 0

    def _stop_stream(self):
        self._rewind()
        self.streaming = False
        if self.mode == 2:
            self.mode = 1

    def _tick(self):
        m_now = self._m_now()
        for item in [s for s in self._scheduled if s[0] <= m_now]:
            self._scheduled.remove(item)
            item[1](item[0])
        if self._inbuf and self.clock() - self._in_time > 0.25:
            self._parse_commands()
        self._stream_due(m_now)

    def _stream_due(self, m_now: int):
        """Send the stream's records due up to device time ``m_now`` (ms) not sent yet."""
        if not self.streaming:
            return
        k_last = (m_now - self._m_stream0) // self.decimation
        if k_last < self._k_next:
            return
        if self.link.master is None or self.silent:
            if self.link.master is None:
                self.stats["records_unplugged"] += int(k_last + 1 - self._k_next)
            self._k_next = int(k_last) + 1
            return
        L = gx3.SPECS[self.continuous].length
        while self._k_next <= k_last:
            a = self._ahead
            if a is None or a["version"] != self.pose.version or not a["k0"] <= self._k_next < a["k1"]:
                self._rewind()
                a = self._fill(int(k_last))
            hi = min(int(k_last) + 1, a["k1"])
            i0, i1 = self._k_next - a["k0"], hi - a["k0"]
            self._k_next = hi
            self._put(a["blob"][i0 * L:i1 * L], a["timers"][i0:i1], L)

    def _fill(self, k_last: int) -> dict:
        """Compute the stream's records from the next one unsent to ``k_last`` and AHEAD_S beyond (none beyond
        while a gyro-bias capture sums the samples: it cannot be drawn again)."""
        ahead = self._capture is None
        k0 = self._k_next
        k1 = max(k_last + 1, k0 + (max(1, round(AHEAD_S * self.rate_hz)) if ahead else 1))
        version = self.pose.version  # read first: a pose set meanwhile makes this block stale at once
        snap = (self._m_gen, self._hist_start, self._hist_a.state(), self._hist_w.state(),
                self._noise_a.state(), self._noise_g.state()) if ahead else None
        ms = self._m_stream0 + np.arange(k0, k1, dtype=np.int64) * self.decimation
        step = max(1, 900 // self.decimation)  # each part inside the internal history (a long catch-up)
        parts = [self._outputs(self.continuous, ms[i:i + step]) for i in range(0, len(ms), step)]
        blob = b"".join(self._encode(self.continuous, v, len(v["timer"])) for v in parts)
        self._ahead = {"k0": k0, "k1": k1, "version": version, "snap": snap, "blob": blob,
                       "timers": np.concatenate([v["timer"] for v in parts])}
        return self._ahead

    def _rewind(self):
        """Forget the records computed ahead; if some were not sent, the signal chain goes back to where their
        block began (the same noise is drawn again, with the new pose or settings)."""
        a, self._ahead = self._ahead, None
        if a is None or a["snap"] is None or self._k_next >= a["k1"]:
            return
        m_gen, hist_start, ha, hw, na, ng = a["snap"]
        self._m_gen, self._hist_start = m_gen, hist_start
        self._hist_a.restore(ha)
        self._hist_w.restore(hw)
        self._noise_a.restore(na)
        self._noise_g.restore(ng)

    def _put(self, blob: bytes, timers: np.ndarray, L: int):
        """Hand records (``L`` bytes each) to the line, with the faults asked for."""
        if not (self._pending_drop or self._pending_corrupt or self._pending_garbage):
            self._send(blob)
            self.stats["records_sent"] += len(timers)
            self.sent_timers.extend(timers.tolist())
            self.sent_times.extend([self.clock()] * len(timers))
            return
        out = bytearray()
        for i in range(len(timers)):
            rec = bytearray(blob[i * L:(i + 1) * L])
            if self._pending_garbage:
                g = self._rng_fault.integers(0, 256, self._pending_garbage, dtype=np.uint8).tobytes()
                out += g
                self.stats["garbage_bytes"] += len(g)
                self._pending_garbage = 0
            if self._pending_drop:
                self._pending_drop -= 1
                self.stats["records_dropped"] += 1
                continue
            if self._pending_corrupt:
                self._pending_corrupt -= 1
                j = 1 + int(self._rng_fault.integers(0, L - 3))
                rec[j] ^= 0x5A
                self.stats["records_corrupted"] += 1
            else:
                self.stats["records_sent"] += 1
                self.sent_timers.append(int(timers[i]))
                self.sent_times.append(self.clock())
            out += rec
        self._send(bytes(out))


class SimHost:
    """One thread serving many :class:`SimulatedGX3` (``sim.start(host)``): a bench's or a batch's units.

    Each unit is still its own pty, its own clock and its own records, each
    written alone; the thread wakes on a grid of ``grid_s`` (1 ms) and then
    writes every record of every unit that is due, so 32 units at 200 Hz cost
    at most 1000 wake-ups a second instead of 6400 among 32 threads taking
    turns at the GIL. A record leaves up to ``grid_s`` after its due time
    (a unit's clock jitter; its timer value is the due time's) and
    ``sent_times`` logs the write itself, so a latency measured from it is
    the host's alone.
    """

    def __init__(self, grid_s: float = 0.001):
        self.grid_s = float(grid_s)
        self._lock = threading.Lock()
        self._sims: list[SimulatedGX3] = []
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-host", daemon=True)
        self._thread.start()

    def add(self, sim: SimulatedGX3) -> threading.Thread:
        with self._lock:
            sim._left_host = False
            self._sims.append(sim)
        self.wake()
        return self._thread

    def remove(self, sim: SimulatedGX3) -> None:
        """Stop serving ``sim``; returns once the thread no longer touches it."""
        with self._lock:
            if sim in self._sims:
                self._sims.remove(sim)
        with sim._lock:  # a step under way holds it; the thread's list of this turn may still hold the unit
            sim._left_host = True

    def wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self.wake()
        self._thread.join(2.0)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    #: Every unit's next due time is asked again at least this often (s), woken or not: what another thread
    #: changes without waking the host (a fault, a pose) is seen within it, as within the old 50 ms timeout.
    REFRESH_S = 0.02

    def _run(self):
        """Wake on the grid (or for a command's bytes, or :meth:`wake`), step the units that are due.

        The units' due times are kept between turns and asked again only of the units stepped (or given an
        action) and, for all, after a wake-up and every :data:`REFRESH_S`; select() is handed one
        list that changes only when a unit is plugged or unplugged. Asking all 32 units on each of 1000 turns
        a second was a sixth of this thread's CPU.
        """
        rl: list[int] = [self._wake_r]  # the descriptors select() watches, rebuilt when a unit (un)plugs
        fds: dict[int, SimulatedGX3] = {}
        due: dict[SimulatedGX3, float] = {}
        last = refreshed = 0.0
        while not self._stop.is_set():
            with self._lock:
                sims = list(self._sims)
            now_fds = {}
            for sim in sims:
                if sim._actions:
                    sim._run_actions()
                    due.pop(sim, None)
                fd = sim.link.master
                if fd is not None:
                    now_fds[fd] = sim
            if now_fds != fds:
                fds, rl = now_fds, [self._wake_r, *now_fds]
            now = time.monotonic()
            if now - refreshed >= self.REFRESH_S or len(due) > len(sims):
                due.clear()
                refreshed = now
            for sim in sims:
                if sim not in due:
                    due[sim] = now + sim._next_timeout()
            nxt = min(due.values(), default=now + 0.05)
            timeout = max(nxt - now, last + self.grid_s - now, 0.0)  # the next due record, on the grid
            wl = [fd for fd, sim in fds.items() if sim._out]  # bytes the host's buffer did not take yet
            try:
                r, _, _ = select.select(rl, wl, [], timeout)
            except (OSError, ValueError):  # a unit unplugged meanwhile
                r = []
            if self._wake_r in r:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    pass
                due.clear()  # woken: something changed (a unit added, an action, a stop)
            last = time.monotonic()
            r = set(r)
            for sim in sims:
                fd = sim.link.master
                readable = fd is not None and fd in r
                if readable or due.get(sim, 0.0) <= last or sim._out:  # the others have nothing to do yet
                    due.pop(sim, None)
                    try:
                        sim._step(fd, readable)
                    except Exception:  # one unit's failure must not stop the others
                        log.exception("simulated unit %s failed a step", sim.serial)


def _saturate_quantize(model: coresim.SensorModel, x: np.ndarray) -> np.ndarray:
    if np.isfinite(model.saturation):
        x = np.clip(x, -model.saturation, model.saturation)
    if model.quantization > 0:
        x = np.round(x / model.quantization) * model.quantization
    return x


def run_imu_simulator(link: str, seed: int | None = None) -> int:
    """``imulab simulate imu --link PATH [--seed N]``: serve until SIGTERM/SIGINT.

    Makes ``link`` a symlink to the pty, prints where it is and the seed (the
    truth is ``SimulatedGX3(seed).truth()``), and removes the link on exit.
    Returns the exit code.
    """
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        sim = SimulatedGX3(seed, link=link)
        try:
            sim.start()
        except FileExistsError as e:
            print(f"imulab simulate imu: {e}", file=sys.stderr)
            return 2
        try:
            print(f"simulated 3DM-GX3-25 serial {sim.serial} (seed {sim.seed}, firmware {sim.firmware}) on "
                  f"{link} -> {sim.link.slave_name}; {sim.rate_hz:g} Hz, {sim.baud} baud. "
                  "Stop with SIGTERM or Ctrl-C.", file=sys.stderr, flush=True)
            while not stop.wait(0.2):
                pass
        finally:
            sim.close()
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)

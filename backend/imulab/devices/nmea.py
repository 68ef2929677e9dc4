"""NMEA 0183 GPS: the one NMEA parser (devices and replays), a serial reader, a simulated receiver.

Facts (``docs/formats.md`` §1): RMC carries UTC time, status (A valid, V
warning), latitude ddmm.mmmm, longitude dddmm.mmmm, speed over ground in knots,
course over ground (degrees true), date ddmmyy, and from NMEA 2.3 a mode
indicator (A autonomous, D differential, E estimated, N not valid, ...). GGA
adds fix quality, satellites, HDOP, the altitude above mean sea level and the
geoid separation (ellipsoid height = MSL altitude + separation). The checksum is
``*`` and two hex digits, the XOR of every character between ``$`` and ``*``.
Horizontal velocity is ``speed * (cos course, sin course)`` (north, east);
1 knot = 1852/3600 m/s exactly.

One parser, one set of rules (:class:`NmeaDecoder`, used line by line by
:class:`NmeaReader` and over a whole log by :func:`parse_log`):

* Only RMC and GGA are decoded; other types are counted and skipped unparsed.
  Framing and checksum are checked first (``$``, talker + type, ``*HH`` at the
  end, XOR of the characters between ``$`` and ``*``).
* A GGA joins the RMC of the same UTC second whether it comes before or after
  it (Garmin sends RMC first, u-blox GGA first).
* Bytes before the last ``$`` of a line (binary protocol bytes, a cut sentence)
  are dropped and the sentence after them is decoded (counted as ``recovered``).
* A date that is not a calendar date (receivers after the GPS week-number
  rollover send things like ``2208-1``) leaves ``utc`` None; the fix is kept,
  with its time of day in ``time_utc``.
* A fix is ``valid`` when the status is A and the mode (if sent) is a measured
  one: A, D, P, R, F. Mode E (estimated: the receiver's own dead reckoning), N,
  S (simulator) and M (manual) are not measurements; those fixes are returned
  with ``valid=False`` and never aid the navigation filter.
* A wrong or missing checksum, a cut line, unparsable fields, or an RMC without
  a position never become fixes; they are counted (:class:`NmeaCounts`) and
  listed with a reason.

Why our own parser and not pynmea2 (the DESIGN rule: pynmea2 where it is fast
enough, ours where it must be faster, never both): a replay of a 1 h drive takes
about 1.6 s of CPU; reading its 3600 RMC + 3600 GGA with pynmea2 (parse, then
the fields a fix needs) takes about 0.47 s, a third more on top of the replay,
where this parser takes 0.16 s (``bench/nmea.py``). pynmea2 stays the reference:
the tests decode real receiver logs with both and compare every field
(``tests/devices/test_nmea.py``); the field conversions follow pynmea2's own
(minutes as ``float(ddd) + float(mm.mmmm) / 60``, microseconds as
``int(float(frac) * 1e6)``, two-digit years as strptime's ``%y``), so the
numbers are equal, not merely close.
"""

from __future__ import annotations

import collections
import datetime as _dt
import functools
import math
import select
import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import serial

from ..core import earth
from ..core.errors import InputError
from .errors import DeviceDisconnected
from .serialio import PtyLink, open_serial

__all__ = [
    "KNOT",
    "VALID_MODES",
    "nmea_checksum",
    "format_sentence",
    "GpsFix",
    "NmeaCounts",
    "NmeaDecoder",
    "NmeaLog",
    "parse_log",
    "NmeaReader",
    "SimulatedGps",
    "stationary",
    "straight_line",
]

#: One knot in m/s (exactly 1852 m per hour).
KNOT = 1852.0 / 3600.0
#: Mode indicators of a measured fix (autonomous, differential, precise, RTK, float RTK).
#: Not valid: E estimated (dead reckoning), N not valid, S simulator, M manual input.
VALID_MODES = frozenset("ADPRF")
_MODE_WHY = {"E": "mode E: estimated by the receiver (dead reckoning), not measured",
             "N": "mode N: the receiver says the fix is not valid",
             "S": "mode S: simulator output, not a measurement",
             "M": "mode M: position entered by hand, not measured"}
_MAX_LINE = 120  # NMEA allows 82 characters; leave margin for proprietary talkers
_NAN = float("nan")


def nmea_checksum(body: str) -> int:
    """XOR of the characters between ``$`` and ``*``."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return c


def format_sentence(body: str) -> str:
    """``$body*HH`` (no line ending)."""
    return f"${body}*{nmea_checksum(body):02X}"


class GpsFix(NamedTuple):
    """One position from an RMC sentence, with the altitude of the GGA of the same second.

    A named tuple (immutable, ``_replace``; 5x cheaper to make than a frozen
    dataclass, which counts at thousands of fixes per replay).

    Attributes
    ----------
    t : float
        Receive time of the RMC in seconds on the host's (or the log's) clock;
        NaN when the log gave no times.
    utc : datetime or None
        UTC date and time (aware) from the RMC date and time; None when the date
        field is empty or not a calendar date (GPS week-number rollover).
    time_utc : datetime.time
        UTC time of day (aware), always present.
    lat_deg, lon_deg : float
        WGS-84, degrees, north and east positive.
    alt_msl_m : float
        Altitude above mean sea level from the GGA of the same second, m; NaN
        when there was none (or its fix quality was 0).
    geoid_sep_m : float
        Geoid separation from that GGA (ellipsoid minus geoid), m; NaN when not sent.
    speed_mps : float
        Speed over ground, m/s (knots x 1852/3600); NaN when not sent.
    course_deg : float
        Course over ground, degrees true; NaN when not sent.
    mode : str
        RMC mode indicator ("" before NMEA 2.3).
    status : str
        RMC status, "A" (valid) or "V" (warning).
    quality, satellites : int
        GGA fix quality and satellites in use (0 without a GGA).
    hdop : float
        GGA horizontal dilution of precision (NaN without a GGA).
    valid : bool
        Status A and a measured mode (:data:`VALID_MODES`, or no mode field).
    """

    t: float
    utc: _dt.datetime | None
    time_utc: _dt.time
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    geoid_sep_m: float
    speed_mps: float
    course_deg: float
    mode: str
    status: str
    quality: int
    satellites: int
    hdop: float
    valid: bool

    @property
    def height_m(self) -> float:
        """Height above the WGS-84 ellipsoid, m: ``alt_msl_m + geoid_sep_m``.

        A GGA without a separation is taken as separation 0 (NMEA: receivers
        without a geoid model report the ellipsoid height as the altitude).
        """
        sep = self.geoid_sep_m
        return self.alt_msl_m + (sep if math.isfinite(sep) else 0.0)

    @property
    def velocity_ne(self) -> tuple[float, float]:
        """North and east velocity, m/s: ``speed * (cos course, sin course)``; NaN without a course."""
        s, c = self.speed_mps, self.course_deg
        if not (math.isfinite(s) and math.isfinite(c)):
            return (0.0, 0.0) if s == 0.0 else (_NAN, _NAN)
        a = math.radians(c)
        return (s * math.cos(a), s * math.sin(a))

    def to_dict(self) -> dict:
        def f(x):
            return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)

        return {"t": f(self.t), "utc": self.utc.isoformat() if self.utc else None,
                "time_utc": self.time_utc.isoformat(), "lat_deg": f(self.lat_deg), "lon_deg": f(self.lon_deg),
                "alt_msl_m": f(self.alt_msl_m), "geoid_sep_m": f(self.geoid_sep_m),
                "height_m": f(self.height_m), "speed_mps": f(self.speed_mps), "course_deg": f(self.course_deg),
                "velocity_ne": [f(v) for v in self.velocity_ne], "mode": self.mode, "status": self.status,
                "quality": int(self.quality), "satellites": int(self.satellites), "hdop": f(self.hdop),
                "valid": bool(self.valid)}


@dataclass
class NmeaCounts:
    """What happened to the lines; every line lands in exactly one of the buckets
    ``fixes``, ``invalid``, ``gga``, ``ignored``, ``bad_checksum``, ``malformed``
    (``recovered`` counts, in addition, lines whose sentence followed junk bytes).
    """

    lines: int = 0
    fixes: int = 0         # RMC with a position, valid
    invalid: int = 0       # RMC with a position but status V / mode E, N, S, M; RMC or GGA without a fix
    gga: int = 0           # GGA (its altitude joins the RMC of the same second)
    ignored: int = 0       # other sentence types, comments
    bad_checksum: int = 0
    malformed: int = 0     # cut, garbled, no checksum, unparsable fields
    recovered: int = 0     # junk before '$' was dropped and the sentence decoded

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class _Reject(Exception):
    def __init__(self, bucket: str, reason: str):
        super().__init__(reason)
        self.bucket, self.reason = bucket, reason


def _xor(body: str) -> int:
    """XOR of the characters (the NMEA checksum): the bytes as one integer, folded in halves.

    Thirty times faster than a per-character loop on an 80-character sentence.
    """
    b = body.encode("ascii")
    x, width = int.from_bytes(b, "little"), len(b)
    while width > 1:
        half = (width + 1) // 2
        x = (x >> (8 * half)) ^ (x & ((1 << (8 * half)) - 1))
        width = half
    return x


def _time(text: str) -> _dt.time:
    """``hhmmss[.sss]`` as an aware time, microseconds as pynmea2 computes them (``int(float(frac) * 1e6)``)."""
    if len(text) < 6 or not text[:6].isdigit():
        raise ValueError(text)
    frac = text[6:]
    return _dt.time(int(text[0:2]), int(text[2:4]), int(text[4:6]), int(float(frac) * 1000000) if frac else 0,
                    tzinfo=_dt.timezone.utc)


def _time_key(text: str) -> int:
    """Milliseconds of the day of an ``hhmmss[.sss]`` field: the key that pairs a GGA with its RMC."""
    if len(text) < 6 or not text[:6].isdigit():
        raise ValueError(text)
    return (int(text[0:2]) * 60 + int(text[2:4])) * 60000 + round(float(text[4:]) * 1000)


def _float(text: str, what: str) -> float:
    """A number field; NaN when empty."""
    if not text:
        return _NAN
    try:
        return float(text)
    except ValueError:
        raise _Reject("malformed", f"{what} {text!r} is not a number") from None


@functools.lru_cache(maxsize=64)
def _date(text: str) -> _dt.date | None:
    """``ddmmyy`` (years 69-99 are 19xx, 00-68 20xx, as strptime's %y); None when not a calendar date."""
    if len(text) != 6 or not text.isdigit():
        return None
    yy = int(text[4:6])
    try:
        return _dt.date(2000 + yy if yy < 69 else 1900 + yy, int(text[2:4]), int(text[0:2]))
    except ValueError:
        return None


def _dm(text: str) -> float:
    """``dddmm.mmmm`` to degrees: ``float(ddd) + float(mm.mmmm) / 60``."""
    dot = text.find(".")
    if dot < 3 or dot == len(text) - 1 or not (text[:dot].isdigit() and text[dot + 1:].isdigit()):
        raise ValueError(text)
    return float(text[:dot - 2]) + float(text[dot - 2:]) / 60


def _position(d: list, i: int, kind: str) -> tuple[float, float]:
    """Latitude and longitude (degrees, north and east positive) from fields ``i .. i+3``."""
    lat_s, ns, lon_s, ew = d[i:i + 4]
    if ns not in ("N", "S") or ew not in ("E", "W"):
        raise _Reject("malformed", f"{kind}: hemisphere {ns!r}/{ew!r} is not N/S and E/W")
    try:
        lat, lon = _dm(lat_s), _dm(lon_s)
    except ValueError:
        raise _Reject("malformed", f"{kind}: position {lat_s},{lon_s} is not ddmm.mmmm,dddmm.mmmm") from None
    if not (lat <= 90.0 and lon <= 180.0):
        raise _Reject("malformed", f"{kind}: position {lat_s}{ns}, {lon_s}{ew} is off the globe")
    return (-lat if ns == "S" else lat), (-lon if ew == "W" else lon)


class NmeaDecoder:
    """Lines -> :class:`GpsFix` with counters; the one set of NMEA rules (module docstring).

    An RMC is held until the GGA of the same second arrives, another RMC or GGA
    of a different second arrives, or :meth:`flush` is called, so the GGA may
    come before or after it.

    Parameters
    ----------
    include_invalid : bool
        Also return fixes that are not :attr:`GpsFix.valid` (status V, mode E/N/S/M).
    keep_rejected : int, optional
        Remember only the last this many rejected lines (a live link runs for days).
    """

    def __init__(self, include_invalid: bool = False, *, keep_rejected: int | None = None):
        self.include_invalid = include_invalid
        self.counts = NmeaCounts()
        #: ``(index, t, reason)`` of the lines that did not become a fix or a GGA, and of invalid fixes
        #: (the last ``keep_rejected`` of them; all when None).
        self.rejected: collections.deque = collections.deque(maxlen=keep_rejected)
        self._pending: GpsFix | None = None
        self._pending_index = -1
        self._pending_key = -1
        self._gga: tuple | None = None  # (key, alt, sep, quality, sats, hdop)
        self._index = -1

    # -- public ---------------------------------------------------------------
    def feed(self, line, t: float = _NAN) -> list[GpsFix]:
        """Decode one line (str or bytes) received at ``t``; the fixes now complete (0, 1 or 2)."""
        self._index += 1
        self.counts.lines += 1
        out: list[GpsFix] = []
        try:
            self._line(line, float(t), out)
        except _Reject as r:
            setattr(self.counts, r.bucket, getattr(self.counts, r.bucket) + 1)
            if r.bucket != "ignored":
                self.rejected.append((self._index, float(t), r.reason))
        return out

    def flush(self) -> list[GpsFix]:
        """The held RMC (without an altitude if no GGA came), at the end of a log or a quiet link."""
        out: list[GpsFix] = []
        self._emit(out)
        return out

    @property
    def pending_t(self) -> float | None:
        """Receive time of the held RMC, None when nothing is held."""
        return None if self._pending is None else self._pending.t

    def decode(self, line, t: float = _NAN) -> GpsFix | None:
        """One line in, the last fix completed by it out (held RMCs are flushed first: for single lines)."""
        out = self.feed(line, t) + self.flush()
        return out[-1] if out else None

    # -- rules ----------------------------------------------------------------
    def _line(self, line, t: float, out: list) -> None:
        if isinstance(line, (bytes, bytearray)):
            line = bytes(line).decode("latin-1")  # never fails; non-ASCII is junk found below
        line = line.strip()
        if line.startswith("#"):
            raise _Reject("ignored", "comment")
        k = line.rfind("$")
        if k < 0:
            raise _Reject("malformed", "no '$': not an NMEA sentence" if line else "empty line")
        if k > 0:
            if "$" in line[:k]:  # a sentence cut short ran into this one: it is lost, this one is not
                self.counts.lines += 1
                self.counts.malformed += 1
                self.rejected.append((self._index, t, "cut sentence ran into the next one"))
            line = line[k:]
            self.counts.recovered += 1
        if not line.isascii():
            raise _Reject("malformed", "garbled line (bytes that are not ASCII)")
        if len(line) < 7 or line[6] != ",":
            raise _Reject("malformed", f"no sentence type in {line[:12]!r}")
        kind = line[3:6]
        if kind not in ("RMC", "GGA"):
            raise _Reject("ignored", f"{kind} sentence")
        if len(line) > _MAX_LINE:
            raise _Reject("malformed", f"{kind} line of {len(line)} characters: two sentences run together?")
        star = len(line) - 3
        if star < 7 or line[star] != "*":
            if "*" in line:
                raise _Reject("malformed", "the checksum is not two hex digits at the end: the line was cut")
            raise _Reject("malformed", "no checksum: the line was cut")
        cs, body = line[star + 1:], line[1:star]
        try:
            if not cs.isalnum() or "*" in body:
                raise ValueError(cs)
            given = int(cs, 16)
        except ValueError:
            raise _Reject("malformed", f"checksum {cs!r} is not two hex digits at the end: the line was cut") from None
        if _xor(body) != given:
            raise _Reject("bad_checksum", "checksum does not match (line damaged in transit)")
        d = body.split(",")[1:]
        if len(d) < 12:
            d += [""] * (12 - len(d))
        try:
            ts = _time(d[0]) if kind == "RMC" else None  # GGA: only its key (the time object is not kept)
            key = _time_key(d[0])
        except ValueError:
            if kind == "RMC" and d[1].upper() == "V" and not d[2]:
                raise _Reject("invalid", "RMC status V without a position (no fix yet)") from None
            raise _Reject("malformed", f"{kind}: UTC time {d[0]!r} is not hhmmss[.ss]") from None
        if kind == "GGA":
            self._on_gga(d, key, out)
        else:
            self._on_rmc(d, ts, key, t, out)

    def _on_gga(self, d, key, out) -> None:
        if self._pending is not None and self._pending_key != key:
            self._emit(out)  # a new second: the held RMC had no GGA
        if not d[5].isdigit():
            if not d[5] and not d[1]:
                raise _Reject("invalid", "GGA without a fix (empty fix quality)")
            raise _Reject("malformed", f"GGA: fix quality {d[5]!r} is not a number")
        q = int(d[5])
        if q == 0 or not d[8]:
            self._gga = None
            raise _Reject("invalid", "GGA fix quality 0 (no fix)" if q == 0 else "GGA without an altitude")
        alt = _float(d[8], "GGA altitude")
        sep = _float(d[10], "GGA geoid separation")
        sats = int(d[6]) if d[6].isdigit() else 0
        hdop = _float(d[7], "GGA HDOP")
        self._gga = (key, alt, sep, q, sats, hdop)
        self.counts.gga += 1
        if self._pending is not None:  # RMC first, then its GGA (Garmin)
            p, self._pending = self._pending, None
            self._out(_with_gga(p, self._gga), out, self._pending_index)

    def _on_rmc(self, d, ts, key, t, out) -> None:
        self._emit(out)  # a second RMC: the held one had no GGA
        status = d[1].upper()
        mode = d[11][:1].upper()
        if not d[2] or not d[4]:
            if status == "V" or mode == "N":
                raise _Reject("invalid", "RMC status V without a position (no fix yet)")
            raise _Reject("malformed", "RMC without a position")
        lat, lon = _position(d, 2, "RMC")
        speed = _float(d[6], "RMC speed") * KNOT
        course = _float(d[7], "RMC course")
        day = _date(d[8]) if d[8] else None
        utc = _dt.datetime.combine(day, ts) if day is not None else None
        valid = status == "A" and (mode == "" or mode in VALID_MODES)
        fix = GpsFix(t, utc, ts, lat, lon, _NAN, _NAN, speed, course, mode, status, 0, 0, _NAN, valid)
        g = self._gga
        if g is not None and g[0] == key:  # its GGA came first (u-blox), or a second
            self._out(_with_gga(fix, g), out, self._index)  # talker's RMC of the same second (GP + GA)
            return
        self._pending, self._pending_index, self._pending_key = fix, self._index, key

    def _emit(self, out) -> None:
        if self._pending is not None:
            p, self._pending = self._pending, None
            self._out(p, out, self._pending_index)

    def _out(self, fix: GpsFix, out: list, index: int) -> None:
        if fix.valid:
            self.counts.fixes += 1
        else:
            self.counts.invalid += 1
            why = ("RMC status V (receiver warning: no valid fix)" if fix.status != "A"
                   else _MODE_WHY.get(fix.mode, f"mode {fix.mode!r}: not a measured fix"))
            self.rejected.append((index, fix.t, why))
            if not self.include_invalid:
                return
        out.append(fix)


def _with_gga(fix: GpsFix, g: tuple) -> GpsFix:
    return _new_fix(fix[:5] + g[1:3] + fix[7:11] + g[3:] + fix[14:])


_new_fix = functools.partial(tuple.__new__, GpsFix)  # from a ready tuple: no keyword parsing


@dataclass(frozen=True)
class NmeaLog:
    """The fixes of a log in order (a sequence of :class:`GpsFix`) and what happened to the lines.

    Attributes
    ----------
    fixes : tuple of GpsFix
        Every RMC with a position, valid or not (see :attr:`GpsFix.valid`).
    counts : NmeaCounts
    rejected : tuple of dict
        ``{"index", "t", "reason"}`` for every line that did not become a fix or
        a GGA (bad checksum, cut, garbled...) and every fix that is not valid.
    """

    fixes: tuple
    counts: NmeaCounts = field(default_factory=NmeaCounts)
    rejected: tuple = ()

    def __len__(self) -> int:
        return len(self.fixes)

    def __iter__(self):
        return iter(self.fixes)

    def __getitem__(self, i):
        return self.fixes[i]

    @property
    def valid(self) -> tuple:
        """The valid fixes only."""
        return tuple(f for f in self.fixes if f.valid)

    def column(self, name: str) -> np.ndarray:
        """One attribute of every fix as a float array (e.g. ``"lat_deg"``, ``"height_m"``)."""
        return np.array([getattr(f, name) for f in self.fixes], dtype=float).reshape(len(self.fixes))

    def to_dict(self) -> dict:
        return {"fixes": [f.to_dict() for f in self.fixes], "counts": self.counts.to_dict(),
                "rejected": [dict(r) for r in self.rejected]}


def parse_log(lines, *, field_name: str = "nmea") -> NmeaLog:
    """The fixes of an NMEA log in order (the one parser for devices and replays).

    Parameters
    ----------
    lines : iterable
        Sentences (str or bytes, e.g. the lines of a receiver log), or
        ``[t, sentence]`` pairs with t the receive time in seconds (the replay
        input, t on the IMU clock). Comment lines starting with ``#`` are skipped.
    field_name : str
        Name of the input in error messages.

    Returns
    -------
    NmeaLog
        A sequence of :class:`GpsFix` (``utc``, ``lat_deg``, ``lon_deg``,
        ``alt_msl_m``, ``speed_mps``, ``course_deg``, ``mode``, ...), with the
        counts and the rejected lines.

    Raises
    ------
    InputError
        When an entry is neither a sentence nor a ``[t, sentence]`` pair with a
        finite t. Bad sentences are counted and listed, never raised.

    Examples
    --------
    >>> log = parse_log(["$GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E*68"])
    >>> round(log[0].lat_deg, 6), round(log[0].speed_mps, 6)
    (49.274167, 0.257222)
    """
    dec = NmeaDecoder(include_invalid=True)
    fixes: list[GpsFix] = []
    for i, item in enumerate(lines):
        if isinstance(item, (str, bytes, bytearray)):
            t, line = _NAN, item
        else:
            try:
                t, line = item
                t = float(t)
            except (TypeError, ValueError):
                raise InputError(f"{field_name}[{i}]", "each entry must be a sentence or [t, sentence] with t in "
                                                       f"seconds on the IMU clock; got {item!r:.60}") from None
            if not math.isfinite(t):
                raise InputError(f"{field_name}[{i}]", f"receive time {t} is not a finite number of seconds")
            if not isinstance(line, (str, bytes, bytearray)):
                raise InputError(f"{field_name}[{i}]", f"the sentence must be text, got {type(line).__name__}")
        fixes += dec.feed(line, t)
    fixes += dec.flush()
    rejected = tuple({"index": i, "t": None if math.isnan(t) else t, "reason": r}
                     for i, t, r in sorted(dec.rejected, key=lambda r: r[0]))
    return NmeaLog(tuple(fixes), dec.counts, rejected)


class NmeaReader:
    """GPS receiver on a serial port: assembles lines, decodes fixes (:class:`NmeaDecoder`).

    ``t`` of each fix is ``clock()`` when its RMC line ended (host receive time).
    An RMC waits up to ``hold_s`` for the GGA of its second (receivers that send
    RMC first send the GGA within milliseconds).
    """

    #: Longest wait for the GGA after its RMC, s.
    hold_s = 0.3

    def __init__(self, port: str, baud: int = 9600, *, clock=time.monotonic, include_invalid: bool = False):
        self.port = port
        self.baud = baud
        self.clock = clock
        self.decoder = NmeaDecoder(include_invalid, keep_rejected=100)
        self._ser = None
        self._buf = bytearray()
        self.last_fix: GpsFix | None = None

    @property
    def counts(self) -> NmeaCounts:
        return self.decoder.counts

    def open(self) -> "NmeaReader":
        self._ser = open_serial(self.port, self.baud)
        try:
            self._ser.reset_input_buffer()
        except Exception:
            pass
        self._buf.clear()
        return self

    def close(self):
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:
                pass
        self._ser = None

    def __enter__(self):
        return self.open() if self._ser is None else self

    def __exit__(self, *exc):
        self.close()

    def feed(self, data: bytes, t: float | None = None) -> list[GpsFix]:
        """Add received bytes; return the fixes of the completed lines."""
        t = self.clock() if t is None else t
        self._buf += data
        out = []
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                break
            line = bytes(self._buf[:i])
            del self._buf[: i + 1]
            if not line.strip():
                continue
            out += self.decoder.feed(line, t)
        out += self._stale(t)
        if out:
            self.last_fix = out[-1]
        if len(self._buf) > 4 * _MAX_LINE:  # no line end for far too long: garbage
            self.decoder.counts.lines += 1
            self.decoder.counts.malformed += 1
            self._buf.clear()
        return out

    def read_fixes(self, duration: float = 0.1) -> list[GpsFix]:
        """Fixes completed during about ``duration`` seconds."""
        if self._ser is None:
            raise DeviceDisconnected(self.port, f"GPS port {self.port} is not open")
        end = time.monotonic() + duration
        out = []
        while True:
            try:
                n = self._ser.in_waiting
                data = self._ser.read(n if n else 1)
            except (serial.SerialException, OSError) as e:
                raise DeviceDisconnected(self.port, f"GPS port {self.port} disappeared ({e}); plug it back in") from e
            if data:
                out += self.feed(data)
            if time.monotonic() >= end:
                late = self._stale(self.clock())
                if late:
                    self.last_fix = late[-1]
                return out + late

    def _stale(self, now: float) -> list[GpsFix]:
        pt = self.decoder.pending_t
        return self.decoder.flush() if pt is not None and now - pt >= self.hold_s else []


# --------------------------------------------------------------------------- simulation
def stationary(lat_deg: float = 46.5197, lon_deg: float = 6.5663, alt_m: float = 400.0):
    """Trajectory callable of a receiver standing still."""

    def traj(t):
        return lat_deg, lon_deg, alt_m, (0.0, 0.0, 0.0)

    return traj


def straight_line(lat_deg: float, lon_deg: float, alt_m: float, velocity_ned):
    """Constant NED velocity from a start point (radii of curvature of WGS-84 at the start)."""
    v = np.asarray(velocity_ned, dtype=float)
    lat = math.radians(lat_deg)
    s2 = math.sin(lat) ** 2
    rn = earth.A / math.sqrt(1 - earth.E2 * s2)
    rm = rn * (1 - earth.E2) / (1 - earth.E2 * s2)

    def traj(t):
        return (lat_deg + math.degrees(v[0] * t / (rm + alt_m)),
                lon_deg + math.degrees(v[1] * t / ((rn + alt_m) * math.cos(lat))),
                alt_m - v[2] * t, tuple(v))

    return traj


def _latlon(value: float, is_lat: bool) -> tuple[str, str]:
    hemi = ("N" if value >= 0 else "S") if is_lat else ("E" if value >= 0 else "W")
    total = round(abs(value) * 60.0, 4)
    deg = int(total // 60)
    minutes = total - 60 * deg
    return (f"{deg:02d}" if is_lat else f"{deg:03d}") + f"{minutes:07.4f}", hemi


class SimulatedGps:
    """A GPS receiver on a pty: GGA then RMC every ``1/rate_hz`` s from a trajectory.

    Parameters
    ----------
    trajectory : callable t -> (lat_deg, lon_deg, alt_m, velocity_ned) or dict
        t in seconds since start. Default: :func:`stationary`.
    link : str, optional
        Symlink to publish the pty under.
    rate_hz : float
        Output rate (1 Hz as receivers do).
    noise_m, noise_m_s : float
        Sigma of horizontal position noise (vertical 1.5x) and velocity noise.
    start_utc : datetime, optional
        UTC of t = 0 (default: now).
    """

    model = "simulated NMEA GPS"

    def __init__(self, trajectory=None, *, link: str | None = None, rate_hz: float = 1.0,
                 noise_m: float = 0.0, noise_m_s: float = 0.0, seed: int | None = None,
                 talker: str = "GP", start_utc: _dt.datetime | None = None, clock=time.monotonic):
        self.trajectory = trajectory or stationary()
        self.link = PtyLink(link)
        self.rate_hz = float(rate_hz)
        self.noise_m, self.noise_m_s = float(noise_m), float(noise_m_s)
        self.rng = np.random.default_rng(seed)
        self.talker = talker
        self.clock = clock
        self.start_utc = start_utc or _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
        self._t0 = clock()
        self._k = 0
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()
        self._actions = []
        self._corrupt = 0
        self._cut = 0
        self.valid = True
        self.stats = {"epochs": 0, "lines": 0, "unplugs": 0}

    @property
    def port(self) -> str | None:
        return self.link.path

    def start(self) -> "SimulatedGps":
        if self._thread is None:
            self.link.plug()
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-gps", daemon=True)
            self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.link.close()

    close = stop

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _in_loop(self, fn):
        if self._thread is None:
            return fn()
        done = threading.Event()
        box = {}

        def job():
            box["r"] = fn()
            done.set()

        with self._lock:
            self._actions.append(job)
        if not done.wait(3.0):
            raise TimeoutError("GPS simulator loop did not respond")
        return box.get("r")

    def unplug(self):
        def f():
            self.link.unplug()
            self.stats["unplugs"] += 1
        self._in_loop(f)

    def replug(self) -> str:
        return self._in_loop(self.link.plug)

    def corrupt_next(self, count: int = 1):
        """Wrong checksum on the next ``count`` sentences."""
        self._corrupt += count

    def cut_next(self, count: int = 1):
        """Cut the next ``count`` sentences in the middle (no checksum, no CRLF)."""
        self._cut += count

    def set_valid(self, valid: bool):
        """False: status V, mode N, GGA quality 0 (receiver without a fix)."""
        self.valid = bool(valid)

    def sentences(self, t: float) -> list[str]:
        """GGA and RMC for time t (s since start), with noise."""
        p = self.trajectory(t)
        if isinstance(p, dict):
            lat, lon, alt, v = p["lat_deg"], p["lon_deg"], p["alt_m"], p.get("velocity_ned", (0, 0, 0))
        else:
            lat, lon, alt, v = p
        v = np.asarray(v, dtype=float)
        if self.noise_m > 0:
            dn, de, dd = self.rng.normal(0.0, self.noise_m, 3) * (1.0, 1.0, 1.5)
            lat += math.degrees(dn / earth.A)
            lon += math.degrees(de / (earth.A * math.cos(math.radians(lat))))
            alt -= dd
        if self.noise_m_s > 0:
            v = v + self.rng.normal(0.0, self.noise_m_s, 3)
        utc = self.start_utc + _dt.timedelta(seconds=t)
        hms = utc.strftime("%H%M%S") + f".{utc.microsecond // 10000:02d}"
        la, ns = _latlon(lat, True)
        lo, ew = _latlon(lon, False)
        ok = self.valid
        gga = (f"{self.talker}GGA,{hms},{la},{ns},{lo},{ew},{1 if ok else 0},{9 if ok else 0:02d},"
               f"{0.9 if ok else 99.9:.1f},{alt:.1f},M,0.0,M,,")
        knots = math.hypot(v[0], v[1]) / KNOT
        course = math.degrees(math.atan2(v[1], v[0])) % 360.0
        rmc = (f"{self.talker}RMC,{hms},{'A' if ok else 'V'},{la},{ns},{lo},{ew},{knots:.3f},{course:.2f},"
               f"{utc.strftime('%d%m%y')},,,{'A' if ok else 'N'}")
        return [format_sentence(gga), format_sentence(rmc)]

    def _line(self, s: str) -> bytes:
        if self._corrupt:
            self._corrupt -= 1
            body, cs = s[:-3], s[-2:]
            return f"{body}*{(int(cs, 16) ^ 0x01):02X}\r\n".encode("ascii")
        if self._cut:
            self._cut -= 1
            return s[: len(s) // 2].encode("ascii")  # the receiver lost power mid-line
        return (s + "\r\n").encode("ascii")

    def _run(self):
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            with self._lock:
                actions, self._actions = self._actions, []
            for job in actions:
                job()
            fd = self.link.master
            if fd is not None:
                self.link.read(4096)  # the host may send configuration; ignored
            due = self._t0 + self._k * period
            now = self.clock()
            if now >= due:
                t = self._k * period
                self._k = int((now - self._t0) // period) + 1
                self.stats["epochs"] += 1
                if fd is not None:
                    data = b"".join(self._line(s) for s in self.sentences(t))
                    self.link.write(data)
                    self.stats["lines"] += 2
                continue
            wait = min(0.05, due - now)
            try:
                select.select([fd] if fd is not None else [], [], [], wait)
            except (OSError, ValueError):
                time.sleep(wait)

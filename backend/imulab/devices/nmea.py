"""NMEA 0183 GPS: sentence decoding (pynmea2), a serial reader, log parsing, a simulated receiver.

Facts (``reference/formats.md``): RMC carries UTC time, status (A valid, V
warning), latitude ddmm.mmmm, longitude dddmm.mmmm, speed over ground in knots,
course over ground (degrees true), date ddmmyy, and from NMEA 2.3 a mode
indicator (A autonomous, D differential, E estimated, N not valid, ...). GGA
adds fix quality, satellites, HDOP and altitude above mean sea level. The
checksum is ``*`` and two hex digits, the XOR of every character between ``$``
and ``*``. Horizontal velocity is ``speed * (cos course, sin course)`` (north,
east); 1 knot = 1852/3600 m/s.

Bad lines never come out as fixes: a wrong or missing checksum, a cut line,
status V, mode N/E or GGA quality 0 are counted and dropped.
"""

from __future__ import annotations

import datetime as _dt
import math
import select
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pynmea2

from ..core import earth
from ..core.errors import InputError
from .errors import DeviceDisconnected
from .serialio import PtyLink, open_serial

__all__ = [
    "KNOT",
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

#: One knot in m/s.
KNOT = 1852.0 / 3600.0
#: Mode indicators that are a real fix (autonomous, differential, precise, RTK, float RTK).
VALID_MODES = {"A", "D", "P", "R", "F"}
_MAX_LINE = 120  # NMEA allows 82 characters; leave margin for proprietary talkers


def nmea_checksum(body: str) -> int:
    """XOR of the characters between ``$`` and ``*``."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return c


def format_sentence(body: str) -> str:
    """``$body*HH`` (no line ending)."""
    return f"${body}*{nmea_checksum(body):02X}"


@dataclass(frozen=True)
class GpsFix:
    """One valid (or, on request, invalid) position from RMC (+ GGA altitude) or GGA.

    Attributes
    ----------
    t : float
        Receive time in seconds on the host's (or the log's) clock.
    utc : datetime or None
        UTC date and time of the fix (RMC date + time; GGA has no date).
    lat_deg, lon_deg : float
    alt_m : float
        Altitude above mean sea level from GGA (NaN when not known).
    speed_m_s, course_deg : float
        Speed over ground and course (NaN from GGA).
    velocity_ne : (float, float)
        North and east velocity, m/s.
    status : str   RMC status ("A"/"V"), "" for GGA
    mode : str     mode indicator ("" before NMEA 2.3)
    quality, satellites : int;  hdop : float  (from GGA when known)
    valid : bool
    sentence : str  "RMC" or "GGA"
    """

    t: float
    utc: _dt.datetime | None
    lat_deg: float
    lon_deg: float
    alt_m: float
    speed_m_s: float
    course_deg: float
    velocity_ne: tuple
    status: str
    mode: str
    quality: int
    satellites: int
    hdop: float
    valid: bool
    sentence: str

    def to_dict(self) -> dict:
        def f(x):
            return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)

        return {"t": float(self.t), "utc": self.utc.isoformat() if self.utc else None,
                "lat_deg": f(self.lat_deg), "lon_deg": f(self.lon_deg), "alt_m": f(self.alt_m),
                "speed_m_s": f(self.speed_m_s), "course_deg": f(self.course_deg),
                "velocity_ne": [f(v) for v in self.velocity_ne], "status": self.status, "mode": self.mode,
                "quality": int(self.quality), "satellites": int(self.satellites), "hdop": f(self.hdop),
                "valid": bool(self.valid), "sentence": self.sentence}


@dataclass
class NmeaCounts:
    """What happened to the lines (every line lands in exactly one bucket)."""

    lines: int = 0
    fixes: int = 0
    bad_checksum: int = 0
    malformed: int = 0  # cut, garbled, no checksum, unparsable fields
    invalid: int = 0    # status V, mode N/E, GGA quality 0
    ignored: int = 0    # other sentence types (GSA, GSV, ...) and GGA merged into RMC

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _num(x, default=float("nan")) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return default


def _int(x, default=0) -> int:
    try:
        return int(x)
    except (TypeError, ValueError):
        return default


class NmeaDecoder:
    """Line -> :class:`GpsFix` with counters; merges GGA altitude into RMC of the same second.

    Parameters
    ----------
    include_invalid : bool
        Also return fixes with status V / mode N (``valid=False``).
    """

    def __init__(self, include_invalid: bool = False):
        self.include_invalid = include_invalid
        self.counts = NmeaCounts()
        self._gga = None  # (time, alt, quality, sats, hdop)

    def decode(self, line, t: float = 0.0) -> GpsFix | None:
        """Decode one line (str or bytes); None if it is not a usable fix."""
        c = self.counts
        c.lines += 1
        if isinstance(line, (bytes, bytearray)):
            try:
                line = bytes(line).decode("ascii")
            except UnicodeDecodeError:
                c.malformed += 1
                return None
        line = line.strip()
        k = line.rfind("$")
        if k < 0:
            c.malformed += 1
            return None
        if k > 0:  # a cut sentence (or noise) ran into this one: the tail is a sentence
            c.malformed += 1
            c.lines += 1
            line = line[k:]
        if len(line) > _MAX_LINE or "*" not in line:
            c.malformed += 1
            return None
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError as e:
            if "missing" in str(e):
                c.malformed += 1
            else:
                c.bad_checksum += 1
            return None
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            c.malformed += 1
            return None
        kind = getattr(msg, "sentence_type", "")
        try:
            if kind == "RMC":
                return self._rmc(msg, t)
            if kind == "GGA":
                return self._gga_fix(msg, t)
        except (ValueError, TypeError, AttributeError):
            c.malformed += 1
            return None
        c.ignored += 1
        return None

    def _rmc(self, msg, t) -> GpsFix | None:
        c = self.counts
        status = (msg.status or "").upper()
        mode = (getattr(msg, "mode_indicator", "") or "").upper()
        if not msg.lat or not msg.lon or msg.timestamp is None:
            if status == "V":
                c.invalid += 1
            else:
                c.malformed += 1
            return None
        lat, lon = float(msg.latitude), float(msg.longitude)
        knots = msg.spd_over_grnd
        speed = (float(knots) if knots is not None else 0.0) * KNOT
        course = msg.true_course
        course = float(course) if course is not None else float("nan")
        ang = math.radians(course) if math.isfinite(course) else 0.0
        vne = (speed * math.cos(ang), speed * math.sin(ang))
        utc = None
        if msg.datestamp is not None:
            utc = _dt.datetime.combine(msg.datestamp, msg.timestamp.replace(tzinfo=None), tzinfo=_dt.timezone.utc)
        alt, qual, sats, hdop = float("nan"), 0, 0, float("nan")
        if self._gga is not None and self._gga[0] == msg.timestamp:
            _, alt, qual, sats, hdop = self._gga
        valid = status == "A" and (mode == "" or mode in VALID_MODES)
        fix = GpsFix(float(t), utc, lat, lon, alt, speed, course, vne, status, mode, qual, sats, hdop, valid, "RMC")
        return self._out(fix)

    def _gga_fix(self, msg, t) -> GpsFix | None:
        c = self.counts
        qual = _int(msg.gps_qual)
        if not msg.lat or not msg.lon or msg.timestamp is None:
            if qual == 0:
                c.invalid += 1
            else:
                c.malformed += 1
            return None
        alt = _num(msg.altitude)
        sats, hdop = _int(msg.num_sats), _num(msg.horizontal_dil)
        self._gga = (msg.timestamp, alt, qual, sats, hdop)
        # GGA's altitude rides on the RMC of the same second; alone it is counted, not returned.
        c.ignored += 1
        return None

    def _out(self, fix: GpsFix) -> GpsFix | None:
        if fix.valid:
            self.counts.fixes += 1
            return fix
        self.counts.invalid += 1
        return fix if self.include_invalid else None


@dataclass(frozen=True)
class NmeaLog:
    """Valid RMC fixes of a log as arrays (t on the log's clock) and the line counts."""

    t: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    speed_m_s: np.ndarray
    course_deg: np.ndarray
    velocity_ne: np.ndarray
    utc: tuple
    counts: NmeaCounts = field(default_factory=NmeaCounts)

    def __len__(self) -> int:
        return int(self.t.size)

    def to_dict(self) -> dict:
        def lst(a):
            return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]

        return {"t": self.t.tolist(), "lat_deg": self.lat_deg.tolist(), "lon_deg": self.lon_deg.tolist(),
                "alt_m": lst(self.alt_m), "speed_m_s": self.speed_m_s.tolist(),
                "course_deg": lst(self.course_deg), "velocity_ne": self.velocity_ne.tolist(),
                "utc": [u.isoformat() if u else None for u in self.utc], "counts": self.counts.to_dict()}


def parse_log(pairs, *, field_name: str = "nmea") -> NmeaLog:
    """Parse ``[(t, sentence), ...]`` (CONTRACT.md replay input) into valid RMC fixes.

    Raises :class:`InputError` when an entry is not a ``[t, sentence]`` pair.
    Bad sentences are counted (``counts``), never returned.
    """
    dec = NmeaDecoder()
    fixes = []
    for i, item in enumerate(pairs):
        try:
            t, line = item
            t = float(t)
        except (TypeError, ValueError):
            raise InputError(f"{field_name}[{i}]", "each entry must be [t, sentence] with t in seconds "
                                                   f"on the IMU clock; got {item!r:.60}")
        if not isinstance(line, (str, bytes)):
            raise InputError(f"{field_name}[{i}]", f"the sentence must be a string, got {type(line).__name__}")
        f = dec.decode(line, t)
        if f is not None and f.sentence == "RMC":
            fixes.append(f)
    n = len(fixes)
    arr = lambda name: np.array([getattr(f, name) for f in fixes], dtype=float).reshape(n)  # noqa: E731
    return NmeaLog(t=arr("t"), lat_deg=arr("lat_deg"), lon_deg=arr("lon_deg"), alt_m=arr("alt_m"),
                   speed_m_s=arr("speed_m_s"), course_deg=arr("course_deg"),
                   velocity_ne=np.array([f.velocity_ne for f in fixes], dtype=float).reshape(n, 2),
                   utc=tuple(f.utc for f in fixes), counts=dec.counts)


class NmeaReader:
    """GPS receiver on a serial port: assembles lines, decodes fixes.

    ``t`` of each fix is ``clock()`` when its line ended (host receive time).
    """

    def __init__(self, port: str, baud: int = 9600, *, clock=time.monotonic, include_invalid: bool = False):
        self.port = port
        self.baud = baud
        self.clock = clock
        self.decoder = NmeaDecoder(include_invalid)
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
            f = self.decoder.decode(line, t)
            if f is not None:
                out.append(f)
                self.last_fix = f
        if len(self._buf) > 4 * _MAX_LINE:  # no line end for far too long: garbage
            self.decoder.counts.lines += 1
            self.decoder.counts.malformed += 1
            self._buf.clear()
        return out

    def read_fixes(self, duration: float = 0.1) -> list[GpsFix]:
        """Fixes completed during about ``duration`` seconds."""
        import serial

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
                return out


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

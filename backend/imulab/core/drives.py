"""Simulated drives with known truth: the study's two paths and custom ones.

A drive is described by segments (duration, along-track acceleration, yaw
rate, road pitch, road roll) joined by smooth (raised-sine) transitions. The
truth is computed in closed form where possible and integrated finely
elsewhere, on the WGS-84 ellipsoid in local NED:

* speed ``s(t)`` and yaw ``psi(t)`` are exact integrals of the smoothed
  acceleration and yaw rate; pitch and roll follow the road;
* the vehicle moves along its body x axis,
  ``v_n = s (cos psi cos theta, sin psi cos theta, -sin theta)``, with the
  exact derivative ``dv_n/dt``;
* position integrates ``v_n`` over the radii of curvature (trapezoid on the
  sample grid: micrometre error over minutes);
* the IMU senses ``w_ib^b = w_nb^b + C_n^b (w_ie + w_en)`` (Euler-rate
  kinematics) and ``f^b = C_n^b (dv_n/dt + (2 w_ie + w_en) x v_n - g_n)``,
  the inverse of the mechanization in :mod:`imulab.core.nav`;
* installation errors are added on request: the IMU at ``lever_arm`` from the
  reference point senses ``dw/dt x r + w x (w x r)`` more; its axes are turned
  by ``mounting_deg`` (``C_s^b``, eq. [18]); then the sensor error model of
  :mod:`imulab.core.sim` makes the samples;
* GPS: RMC + GGA at 1 Hz with valid checksums, position noise, speed/course
  from a noisy velocity, receive times on the IMU clock.

The two demo paths (docs/method.md §5):
``"loop"``: a level loop starting at heading -112 deg, 220 s;
``"slope"``: a path with longitudinal and lateral slopes starting at heading
72 deg, 140 s, the heading turning a full circle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import earth, sim, transform
from .errors import InputError
from .nav import Trajectory

__all__ = ["Segment", "GRADES", "imu_model", "Drive", "simulate_drive", "demo_drive", "DEMO_PATHS",
           "nmea_checksum", "rmc_sentence", "gga_sentence"]

D2R = np.pi / 180.0
#: One knot in m/s (exactly 1852 m per hour).
KNOT = 1852.0 / 3600.0


@dataclass(frozen=True)
class Segment:
    """A piece of a drive; values hold from its start (after a smooth transition).

    Attributes
    ----------
    duration_s : float
    accel : float
        Along-track acceleration, m/s^2.
    yaw_rate_deg_s : float
        Positive turns right (clockwise seen from above).
    pitch_deg, roll_deg : float
        Road grade (nose up positive) and lateral slope (right side down positive).
    """

    duration_s: float
    accel: float = 0.0
    yaw_rate_deg_s: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0


#: IMU grades of docs/method.md §2: accel bias (mg), VRW (m/s/sqrt(h)),
#: gyro bias (deg/h), ARW (deg/sqrt(h)). "commercial" is MEMS grade.
GRADES = {
    "navigation": (0.01, 0.01, 0.01, 0.01),
    "tactical": (0.1, 0.03, 1.0, 0.05),
    "industrial": (1.0, 0.1, 10.0, 0.2),
    "commercial": (10.0, 1.0, 100.0, 2.0),
}


def imu_model(grade="commercial", seed=0) -> sim.ImuModel:
    """An :class:`imulab.core.sim.ImuModel` of a grade (docs/method.md §2).

    Biases are drawn per axis with the grade's figure as sigma (fixed seed); the
    in-run bias instability is a tenth of that (Gauss-Markov, 100 s). ``"gx3-25"``
    gives :meth:`ImuModel.gx3_25` as it leaves the factory (uncalibrated).
    """
    if grade == "gx3-25":
        return sim.ImuModel.gx3_25(seed)
    if grade not in GRADES:
        raise InputError("grade", f"unknown IMU grade {grade!r}; use one of {sorted(GRADES) + ['gx3-25']}")
    a_mg, vrw, g_dh, arw = GRADES[grade]
    rng = np.random.default_rng(seed)
    ab = a_mg * 1e-3 * earth.G0
    gb = g_dh * D2R / 3600.0
    accel = sim.SensorModel(bias=rng.normal(0.0, ab, 3), white=vrw / 60.0, bias_instability=0.1 * ab,
                            bias_corr_s=100.0)
    gyro = sim.SensorModel(bias=rng.normal(0.0, gb, 3), white=arw * D2R / 60.0, bias_instability=0.1 * gb,
                           bias_corr_s=100.0)
    return sim.ImuModel(accel=accel, gyro=gyro)


# ---------------------------------------------------------------------------
# Smooth profiles
# ---------------------------------------------------------------------------

def _steps(t, edges, values, ramp):
    """Piecewise-constant values with raised-sine transitions of width ``ramp``
    centred on each edge: value, first and second derivative, and integral."""
    v = np.full_like(t, values[0])
    dv = np.zeros_like(t)
    ddv = np.zeros_like(t)
    iv = values[0] * (t - t[0])
    for te, a, b in zip(edges[1:], values[:-1], values[1:]):
        d = b - a
        if d == 0.0:
            continue
        u = (t - te) / ramp
        inside = np.abs(u) < 0.5
        s = np.where(u >= 0.5, 1.0, 0.0)
        s[inside] = 0.5 * (1.0 + np.sin(np.pi * u[inside]))
        si = np.where(u >= 0.5, 0.5 + (u - 0.5), 0.0)
        si[inside] = 0.5 * (u[inside] + 0.5) - np.cos(np.pi * u[inside]) / (2.0 * np.pi)
        v += d * s
        dv[inside] += d * 0.5 * np.pi * np.cos(np.pi * u[inside]) / ramp
        ddv[inside] += -d * 0.5 * np.pi**2 * np.sin(np.pi * u[inside]) / ramp**2
        # Integral from t[0] (edges lie after t[0] + ramp / 2).
        iv += d * ramp * si
    return v, dv, ddv, iv


@dataclass(frozen=True)
class Drive:
    """A simulated drive: truth, IMU samples and NMEA on the IMU clock.

    Attributes
    ----------
    name : str
    fs : float
        IMU rate, Hz.
    t : (n,) ndarray
        IMU sample times, s.
    gyro, accel : (n, 3) ndarray
        Sensor samples (sensor axes, rad/s and m/s^2), with the installation and
        sensor errors.
    truth : Trajectory
        The vehicle reference point, body axes.
    rate_b, specific_force_b : (n, 3) ndarray
        Error-free body rate and specific force at the reference point.
    nmea : list of (t, sentence)
        RMC and GGA lines with their receive times (IMU clock).
    static_s : float
        Length of the initial rest period, s.
    initial : dict
        ``lat_deg``, ``lon_deg``, ``alt_m``, ``yaw_deg`` at t = 0.
    grade : str
    imu_truth : dict
        The sensor error model's parameters.
    mounting_deg : (3,) ndarray
        Roll, pitch, yaw of ``C_s^b``.
    lever_arm : (3,) ndarray
        IMU position from the reference point, body axes, m.
    antenna : (3,) ndarray
        GPS antenna position from the IMU, body axes, m.
    gps_position_sd, gps_velocity_sd : float
        Simulated receiver noise (horizontal per axis, m; per axis, m/s).
    fixes : tuple of (t, lat_deg, lon_deg, alt_m, speed_mps, course_deg, valid)
        The same GPS epochs as numbers (what :class:`imulab.core.fusion.Fix`
        takes; ``alt_m`` the ellipsoid height, None without GGA), unrounded.
    """

    name: str
    fs: float
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    truth: Trajectory
    rate_b: np.ndarray
    specific_force_b: np.ndarray
    nmea: list
    static_s: float
    initial: dict
    grade: str
    imu_truth: dict
    mounting_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lever_arm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    antenna: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gps_position_sd: float = 2.0
    gps_velocity_sd: float = 0.1
    fixes: tuple = ()

    def imu_samples(self) -> list:
        """Rows ``[t, ax, ay, az, gx, gy, gz]`` as the REST replay takes them."""
        return np.column_stack([self.t, self.accel, self.gyro]).tolist()

    def to_request(self, *, with_yaw=False) -> dict:
        """The body of ``POST /api/replays`` that replays this drive (docs/contract.md §2.3)."""
        init = {k: float(self.initial[k]) for k in ("lat_deg", "lon_deg", "alt_m")}
        if with_yaw:
            init["yaw_deg"] = float(self.initial["yaw_deg"])
        return {
            "imu": {"rate_hz": float(self.fs), "samples": self.imu_samples()},
            "nmea": [[float(t), s] for t, s in self.nmea],
            "initial": init,
            "static_s": float(self.static_s),
        }

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "fs": float(self.fs),
            "grade": self.grade,
            "static_s": float(self.static_s),
            "initial": {k: float(v) for k, v in self.initial.items()},
            "truth": self.truth.to_dict(),
            "imu_truth": self.imu_truth,
            "mounting_deg": self.mounting_deg.tolist(),
            "lever_arm": self.lever_arm.tolist(),
            "antenna": self.antenna.tolist(),
            "gps_position_sd": float(self.gps_position_sd),
            "gps_velocity_sd": float(self.gps_velocity_sd),
            "n_samples": int(len(self.t)),
            "n_nmea": len(self.nmea),
        }


# ---------------------------------------------------------------------------
# NMEA
# ---------------------------------------------------------------------------

def nmea_checksum(body: str) -> str:
    """Two hex digits: XOR of every character between ``$`` and ``*``."""
    c = 0
    for ch in body:
        c ^= ord(ch)
    return f"{c:02X}"


def _dm(value, width):
    a = abs(value)
    deg = int(a)
    minutes = (a - deg) * 60.0
    if round(minutes, 5) >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{width}d}{minutes:08.5f}"


def _hms(utc_s):
    utc_s = utc_s % 86400.0
    h = int(utc_s // 3600)
    m = int((utc_s % 3600) // 60)
    s = utc_s - 3600 * h - 60 * m
    return f"{h:02d}{m:02d}{s:05.2f}"


def rmc_sentence(utc_s, lat_deg, lon_deg, speed_mps, course_deg, *, date="010624", valid=True, talker="GP"):
    """An RMC sentence (docs/formats.md §1) with a valid checksum. ``utc_s``: seconds of the day."""
    body = (f"{talker}RMC,{_hms(utc_s)},{'A' if valid else 'V'},{_dm(lat_deg, 2)},{'N' if lat_deg >= 0 else 'S'},"
            f"{_dm(lon_deg, 3)},{'E' if lon_deg >= 0 else 'W'},{speed_mps / KNOT:.3f},{course_deg % 360.0:.2f},"
            f"{date},,,{'A' if valid else 'N'}")
    return f"${body}*{nmea_checksum(body)}"


def gga_sentence(utc_s, lat_deg, lon_deg, alt_m, *, quality=1, sats=9, hdop=0.9, geoid_sep=0.0, talker="GP"):
    """A GGA sentence; ``alt_m`` is the height above the ellipsoid, written as MSL height
    ``alt_m - geoid_sep`` with the separation in its own field."""
    body = (f"{talker}GGA,{_hms(utc_s)},{_dm(lat_deg, 2)},{'N' if lat_deg >= 0 else 'S'},{_dm(lon_deg, 3)},"
            f"{'E' if lon_deg >= 0 else 'W'},{quality},{sats:02d},{hdop:.1f},{alt_m - geoid_sep:.2f},M,"
            f"{geoid_sep:.1f},M,,")
    return f"${body}*{nmea_checksum(body)}"


# ---------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------

def _position(v_n, fs, *, lat_deg, lon_deg, alt_m):
    """Latitude, longitude (rad) and height (m) on the grid from the NED velocity ``v_n`` (n, 3)."""
    n = v_n.shape[0]
    # Position: trapezoid on the grid; the radii depend on latitude, so integrate twice
    # (the second pass uses the first pass's latitude: error ~ (dR/R)^2, negligible).
    dt = 1.0 / fs

    def cumtrapz(y):
        out = np.zeros_like(y)
        out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1])) * dt
        return out

    h = alt_m + cumtrapz(-v_n[:, 2])
    lat = np.full(n, lat_deg * D2R)
    for _ in range(2):
        rn, re = earth.principal_radii(np.rad2deg(lat))
        lat = lat_deg * D2R + cumtrapz(v_n[:, 0] / (rn + h))
    rn, re = earth.principal_radii(np.rad2deg(lat))
    lon = lon_deg * D2R + cumtrapz(v_n[:, 1] / ((re + h) * np.cos(lat)))
    return lat, lon, h


def _gps(t, fs, mat_nb, v_n, w_nb, lat_d, lon, h, ant_b, rng, *, rate_hz, latency_s, position_sd, altitude_sd,
         velocity_sd, utc_start_s, gga):
    """NMEA lines (receive time, sentence) and fixes of a receiver whose antenna sits at ``ant_b`` (body axes, m,
    from the reference point), with its noise drawn from ``rng``."""
    nmea, fixes = [], []
    period = 1.0 / rate_hz
    epochs = np.arange(0.0, t[-1] - latency_s + 1e-9, period)
    for te in epochs:
        k = int(round(te * fs))
        off_n = mat_nb[k] @ ant_b
        v_ant = v_n[k] + mat_nb[k] @ np.cross(w_nb[k], ant_b)
        noise = rng.standard_normal(3) * np.array([position_sd, position_sd, altitude_sd])
        la, lo, al = transform.ned_to_lla(off_n + noise, (lat_d[k], np.rad2deg(lon[k]), h[k]))
        vh = v_ant[:2] + rng.standard_normal(2) * velocity_sd
        spd = float(np.hypot(vh[0], vh[1]))
        crs = float(np.rad2deg(np.arctan2(vh[1], vh[0])) % 360.0)
        utc = utc_start_s + te
        t_rx = te + latency_s
        nmea.append((float(t_rx), rmc_sentence(utc, float(la), float(lo), spd, crs)))
        if gga:
            nmea.append((float(t_rx), gga_sentence(utc, float(la), float(lo), float(al))))
        fixes.append((float(t_rx), float(la), float(lo), float(al) if gga else None, spd, crs, True))
    return nmea, fixes


def simulate_drive(segments, *, name="custom", fs=200.0, lat_deg=45.07, lon_deg=7.69, alt_m=240.0, yaw_deg=0.0,
                   static_s=None, grade="commercial", model=None, seed=0, mounting_deg=(0.0, 0.0, 0.0),
                   lever_arm=(0.0, 0.0, 0.0), antenna=(0.0, 0.0, 0.0), gps_rate_hz=1.0,
                   gps_position_sd=2.0, gps_altitude_sd=3.0, gps_velocity_sd=0.1, gps_latency_s=0.0,
                   gga=True, utc_start_s=12 * 3600.0, ramp_s=2.0) -> Drive:
    """Simulate a drive from segments (see the module docstring).

    Parameters
    ----------
    segments : sequence of Segment
        The first one should be a rest period (accel 0) for the alignment.
    fs : float
        IMU rate, Hz.
    lat_deg, lon_deg, alt_m, yaw_deg : float
        Start (WGS-84 height above the ellipsoid) and initial heading.
    static_s : float, optional
        Rest period reported for alignment; default the first segment's length
        less half a transition.
    grade, model, seed : IMU errors: ``model`` (an ImuModel) or ``imu_model(grade, seed)``;
        ``grade=None`` and no model gives error-free samples.
    mounting_deg, lever_arm, antenna : installation (see :class:`Drive`).
    gps_* : receiver noise and timing; ``gps_latency_s`` delays the receive times.
    gga : bool
        Also emit GGA (altitude); without it only RMC.
    ramp_s : float
        Width of the smooth transitions, s.
    """
    segs = [s if isinstance(s, Segment) else Segment(*s) for s in segments]
    if not segs:
        raise InputError("segments", "a drive needs at least one segment")
    durations = np.array([s.duration_s for s in segs], dtype=float)
    if np.any(durations <= ramp_s):
        raise InputError("segments", f"every segment must last longer than the {ramp_s} s transition")
    total = float(durations.sum())
    n = int(round(total * fs)) + 1
    t = np.arange(n) / fs
    edges = np.concatenate([[0.0], np.cumsum(durations)[:-1]])

    acc, dacc, _, speed = _steps(t, edges, [s.accel for s in segs], ramp_s)
    r, dr, _, yaw_int = _steps(t, edges, [s.yaw_rate_deg_s * D2R for s in segs], ramp_s)
    th, dth, ddth, _ = _steps(t, edges, [s.pitch_deg * D2R for s in segs], ramp_s)
    ph, dph, ddph, _ = _steps(t, edges, [s.roll_deg * D2R for s in segs], ramp_s)
    if np.any(speed < -1e-6):
        raise InputError("segments", "the accelerations make the speed negative; brake less or drive longer")
    speed = np.maximum(speed, 0.0)  # round-off around a stop
    psi = yaw_deg * D2R + yaw_int

    cp, sp, cy, sy = np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    u = np.stack([cy * cp, sy * cp, -sp], axis=1)
    v_n = speed[:, None] * u
    du_dpsi = np.stack([-sy * cp, cy * cp, np.zeros(n)], axis=1)
    du_dth = np.stack([-cy * sp, -sy * sp, -cp], axis=1)
    a_n = acc[:, None] * u + speed[:, None] * (du_dpsi * r[:, None] + du_dth * dth[:, None])

    lat, lon, h = _position(v_n, fs, lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m)
    lat_d = np.rad2deg(lat)

    rph = np.stack([ph, th, psi], axis=1)
    mat_nb = transform.mat_from_rph(np.rad2deg(rph))
    # Euler-rate kinematics (Z-Y-X): w_nb^b.
    cr, sr = np.cos(ph), np.sin(ph)
    w_nb = np.stack([dph - r * sp, dth * cr + r * sr * cp, -dth * sr + r * cr * cp], axis=1)
    w_ie = earth.earth_rate_n(lat_d)
    w_en = earth.transport_rate_n(lat_d, h, v_n)
    w_ib = w_nb + np.einsum("kji,kj->ki", mat_nb, w_ie + w_en)
    g_n = np.zeros((n, 3))
    g_n[:, 2] = earth.gravity(lat_d, h)
    f_n = a_n + np.cross(2.0 * w_ie + w_en, v_n) - g_n
    f_b = np.einsum("kji,kj->ki", mat_nb, f_n)

    # Installation: lever arm (IMU at r from the reference point), then mounting.
    r_b = np.asarray(lever_arm, dtype=float)
    f_imu = f_b.copy()
    if np.any(r_b != 0):
        # dw/dt of w_nb (Earth-rate terms change negligibly): exact derivatives of the profiles.
        wdot = np.stack([ddph - dr * sp - r * cp * dth,
                         ddth * cr - dth * sr * dph + dr * sr * cp + r * (cr * dph * cp - sr * sp * dth),
                         -ddth * sr - dth * cr * dph + dr * cr * cp + r * (-sr * dph * cp - cr * sp * dth)], axis=1)
        f_imu = f_b + np.cross(wdot, r_b) + np.cross(w_ib, np.cross(w_ib, r_b))
    mat_sb = transform.mat_from_rph(np.asarray(mounting_deg, dtype=float)).T  # body -> sensor
    w_s = w_ib @ mat_sb.T
    f_s = f_imu @ mat_sb.T

    rng = np.random.default_rng(seed)
    if model is None and grade is not None:
        model = imu_model(grade, seed)
    if model is not None:
        accel, gyro = model.measure(f_s, w_s, fs, rng)
        imu_truth = model.truth()
    else:
        accel, gyro = f_s.copy(), w_s.copy()
        imu_truth = sim.ImuModel.ideal().truth()
        grade = "ideal"

    rph_deg = np.rad2deg(rph)
    rph_deg[:, 2] = transform.wrap_deg(rph_deg[:, 2])
    truth = Trajectory(t, lat_d, np.rad2deg(lon), h, v_n, rph_deg)

    nmea, fixes = _gps(t, fs, mat_nb, v_n, w_nb, lat_d, lon, h, r_b + np.asarray(antenna, dtype=float), rng,
                       rate_hz=gps_rate_hz, latency_s=gps_latency_s, position_sd=gps_position_sd,
                       altitude_sd=gps_altitude_sd, velocity_sd=gps_velocity_sd, utc_start_s=utc_start_s, gga=gga)

    if static_s is None:
        static_s = float(durations[0] - ramp_s / 2) if segs[0].accel == 0 and segs[0].yaw_rate_deg_s == 0 else 0.0
    initial = {"lat_deg": float(lat_deg), "lon_deg": float(lon_deg), "alt_m": float(alt_m),
               "yaw_deg": float(transform.wrap_deg(yaw_deg))}
    return Drive(name, float(fs), t, gyro, accel, truth, w_ib, f_b, nmea, float(static_s), initial,
                 str(grade), imu_truth, np.asarray(mounting_deg, dtype=float), r_b,
                 np.asarray(antenna, dtype=float), float(gps_position_sd), float(gps_velocity_sd), tuple(fixes))


#: The study's two paths (docs/method.md §5) as segments and start heading.
DEMO_PATHS = {
    # Level loop: rest, accelerate straight (the mounting-yaw run), four right turns
    # of 90 deg with straights between (lengths chosen to close the loop), brake,
    # rest: 220 s, heading -112 deg at the start.
    "loop": (-112.0, [
        Segment(20.0),
        Segment(10.0, accel=1.0),
        Segment(25.0),
        Segment(10.0, yaw_rate_deg_s=9.0),
        Segment(35.0),
        Segment(10.0, yaw_rate_deg_s=9.0),
        Segment(30.0),
        Segment(10.0, yaw_rate_deg_s=9.0),
        Segment(30.0),
        Segment(10.0, yaw_rate_deg_s=9.0),
        Segment(10.0, accel=-1.0),
        Segment(20.0),
    ]),
    # Sloped path: rest, accelerate, climb a 3 deg grade, a full circle on a 2 deg
    # cross-slope with the grade changing, descend, brake, rest: 140 s, heading 72 deg.
    "slope": (72.0, [
        Segment(15.0),
        Segment(8.0, accel=1.0),
        Segment(12.0, pitch_deg=3.0),
        Segment(15.0, yaw_rate_deg_s=6.0, pitch_deg=1.0, roll_deg=2.0),
        Segment(15.0, yaw_rate_deg_s=6.0, pitch_deg=-2.0, roll_deg=2.5),
        Segment(15.0, yaw_rate_deg_s=6.0, pitch_deg=-1.0, roll_deg=1.5),
        Segment(15.0, yaw_rate_deg_s=6.0, pitch_deg=2.0, roll_deg=2.0),
        Segment(12.0, pitch_deg=-3.0),
        Segment(8.0, accel=-1.0),
        Segment(25.0),
    ]),
}


def demo_drive(path="loop", *, grade="commercial", seed=0, fs=200.0, **kwargs) -> Drive:
    """One of the study's demo paths (``"loop"`` or ``"slope"``) at an IMU grade.

    Keyword arguments go to :func:`simulate_drive` (mounting, lever arm, GPS noise...).
    """
    if path not in DEMO_PATHS:
        raise InputError("path", f"unknown demo path {path!r}; use one of {sorted(DEMO_PATHS)}")
    yaw0, segs = DEMO_PATHS[path]
    return simulate_drive(segs, name=path, fs=fs, yaw_deg=yaw0, grade=grade, seed=seed, **kwargs)

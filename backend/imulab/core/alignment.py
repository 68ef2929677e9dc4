"""Initial alignment of a strapdown INS (docs/method.md §4).

* Levelling from the static accelerometer mean, eq. [28]-[29]:
  ``theta = atan(f_x / sqrt(f_y^2 + f_z^2))``, ``phi = atan2(-f_y, -f_z)``.
* Gyrocompassing from the levelled static gyro mean, eq. [30]:
  ``psi = atan2(-w_y', w_x')``, with an automatic feasibility check: it is
  refused when the gyro bias or the noise left over the static period is not
  small against the horizontal Earth rate ``omega_ie cos(lat)`` (every MEMS
  gyro; docs/method.md §4.2).
* Heading from a magnetometer: the field levelled the same way,
  ``psi = atan2(-m_y', m_x') + declination``.
* Heading from the GPS course over ground once the speed passes a threshold
  (a ground vehicle moves along its body x axis, whose horizontal azimuth is
  the yaw).

Here "levelled" means resolved in the heading-aligned horizontal frame,
``v' = Ry(theta) Rx(phi) v_b``, so that ``v_n = Rz(psi) v'``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import earth, transform
from .checks import Check
from .errors import InputError

__all__ = [
    "Levelling",
    "Heading",
    "Alignment",
    "level",
    "levelled",
    "gyrocompass_check",
    "gyrocompass",
    "heading_from_magnetometer",
    "heading_from_course",
    "course_run",
    "align",
    "MIN_LEVEL_S",
]

#: Shortest static period accepted for levelling, s (a few cycles of vehicle vibration).
MIN_LEVEL_S = 1.0


def _triad(name, x, min_n=1):
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and a.shape == (3,):
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < min_n:
        raise InputError(name, f"expected samples of shape (n, 3) with n >= {min_n}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(name, "contains values that are not finite numbers; remove or repair them")
    return a


def levelled(v_b, roll_deg, pitch_deg):
    """Resolve body vectors in the heading-aligned horizontal frame: ``Ry(theta) Rx(phi) v``."""
    phi, theta = np.deg2rad(roll_deg), np.deg2rad(pitch_deg)
    cr, sr, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    m = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
    return np.asarray(v_b, dtype=float) @ m.T


@dataclass(frozen=True)
class Levelling:
    """Roll and pitch from a static accelerometer record, eq. [28]-[29].

    Attributes
    ----------
    roll_deg, pitch_deg : float
    roll_sd_deg, pitch_sd_deg : float
        1-sigma from the white noise of the record (``sigma_f / (g sqrt(n_eff))``);
        an accelerometer bias b adds about ``b / g`` rad on top, which no static
        record can reveal.
    f_mean : (3,) ndarray
        Mean specific force, m/s^2.
    gravity_measured : float
        ``|f_mean|``, m/s^2.
    checks : tuple of Check
    """

    roll_deg: float
    pitch_deg: float
    roll_sd_deg: float
    pitch_sd_deg: float
    f_mean: np.ndarray
    gravity_measured: float
    checks: tuple = ()

    def to_dict(self) -> dict:
        return {
            "roll_deg": float(self.roll_deg),
            "pitch_deg": float(self.pitch_deg),
            "roll_sd_deg": float(self.roll_sd_deg),
            "pitch_sd_deg": float(self.pitch_sd_deg),
            "f_mean": np.asarray(self.f_mean).tolist(),
            "gravity_measured": float(self.gravity_measured),
            "checks": [c.to_dict() for c in self.checks],
        }


def _stillness(accel, gyro, fs, field_name):
    """Checks that the unit did not move: 1-s window means must agree."""
    checks = []
    n_win = int(max(1, round(fs)))
    k = accel.shape[0] // n_win
    if k >= 2:
        am = accel[: k * n_win].reshape(k, n_win, 3).mean(axis=1)
        spread = float(np.max(np.ptp(am, axis=0)))
        limit = 0.2  # m/s^2: a 1.2 deg tilt change or a 0.2 m/s^2 push
        checks.append(Check("stillness_accel", spread <= limit,
                            f"1-s means of the accelerometers vary by {spread:.3f} m/s^2 (limit {limit}); "
                            + ("still" if spread <= limit else "the vehicle moved: keep it at rest during the static period"),
                            subject=field_name, value=spread, limit=limit, severity="warning"))
        if gyro is not None:
            gm = gyro[: k * n_win].reshape(k, n_win, 3).mean(axis=1)
            spread_g = float(np.rad2deg(np.max(np.ptp(gm, axis=0))))
            limit_g = 1.0  # deg/s
            checks.append(Check("stillness_gyro", spread_g <= limit_g,
                                f"1-s means of the gyros vary by {spread_g:.3f} deg/s (limit {limit_g}); "
                                + ("still" if spread_g <= limit_g else "the vehicle turned: keep it at rest"),
                                subject=field_name, value=spread_g, limit=limit_g, severity="warning"))
    return checks


def level(accel, fs=None, *, gyro=None, lat_deg=None, alt_m=0.0, field_name="static") -> Levelling:
    """Roll and pitch from the mean of a static accelerometer record, eq. [28]-[29].

    Parameters
    ----------
    accel : array_like, shape (n, 3) or (3,)
        Specific force at rest, m/s^2 (level reads (0, 0, -g)).
    fs : float, optional
        Sampling rate, Hz; enables the stillness checks and the noise estimate
        on 1-s blocks (robust to slow drift).
    gyro : array_like, shape (n, 3), optional
        Gyro record of the same period, for the stillness check.
    lat_deg, alt_m : float, optional
        Position, to compare ``|f|`` with the local normal gravity.
    field_name : str
        Name of the input for error messages.

    Returns
    -------
    Levelling
    """
    accel = _triad(field_name, accel)
    f = accel.mean(axis=0)
    g_meas = float(np.linalg.norm(f))
    if g_meas < 1.0:
        raise InputError(field_name, f"the mean specific force is {g_meas:.3f} m/s^2, not about 9.8: the "
                         "accelerometer record is not in m/s^2 or the unit was not at rest on the ground")
    # eq. [28]-[29]
    pitch = np.arctan2(f[0], np.hypot(f[1], f[2]))
    roll = np.arctan2(-f[1], -f[2])
    n = accel.shape[0]
    sd = accel.std(axis=0, ddof=1) if n > 1 else np.zeros(3)
    sd_pitch = float(np.rad2deg(sd[0] / g_meas / np.sqrt(n)))
    sd_roll = float(np.rad2deg(np.hypot(sd[1], sd[2]) / g_meas / np.sqrt(n)))
    checks = []
    if lat_deg is not None:
        g_model = earth.gravity(lat_deg, alt_m)
        dev = abs(g_meas - g_model)
        limit = 0.02 * g_model  # 2 %: an uncalibrated MEMS scale error is < 1 %
        checks.append(Check("gravity_magnitude", dev <= limit,
                            f"|f| = {g_meas:.4f} m/s^2 against normal gravity {g_model:.4f} m/s^2 "
                            f"(difference {dev:.4f}, limit {limit:.3f}); "
                            + ("consistent" if dev <= limit else "check the units and the accelerometer calibration"),
                            subject=field_name, value=dev, limit=limit, severity="warning"))
    if fs is not None:
        checks += _stillness(accel, None if gyro is None else _triad("gyro", gyro), float(fs), field_name)
    return Levelling(float(np.rad2deg(roll)), float(np.rad2deg(pitch)), sd_roll, sd_pitch, f, g_meas, tuple(checks))


@dataclass(frozen=True)
class Heading:
    """An initial heading and where it came from.

    Attributes
    ----------
    yaw_deg : float
        Yaw (true heading), degrees in (-180, 180].
    method : str
        ``"given"``, ``"gyrocompass"``, ``"magnetometer"`` or ``"gps_course"``.
    sd_deg : float or None
        Predicted 1-sigma error, degrees, when the method can tell.
    t : float or None
        Time the heading refers to (``"gps_course"``: the first fix used), s.
    checks : tuple of Check
    """

    yaw_deg: float
    method: str
    sd_deg: float | None = None
    t: float | None = None
    checks: tuple = ()

    def to_dict(self) -> dict:
        return {
            "yaw_deg": float(self.yaw_deg),
            "method": self.method,
            "sd_deg": None if self.sd_deg is None else float(self.sd_deg),
            "t": None if self.t is None else float(self.t),
            "checks": [c.to_dict() for c in self.checks],
        }


def gyrocompass_check(gyro, fs, roll_deg, pitch_deg, *, lat_deg, gyro_bias_sd=None, max_error_deg=5.0):
    """Can gyrocompassing (eq. [30]) give a heading from this static gyro record?

    The heading error of eq. [30] is ``delta_psi ~ e_h / (omega_ie cos L)`` for a
    horizontal rate error e_h. Two sources are compared with Earth's horizontal rate:

    * noise left in the mean: ``N / sqrt(T)``, with the white-noise density N
      estimated from the record (the sample sigma over sqrt(fs));
    * bias: ``gyro_bias_sd`` when given (the residual after calibration, rad/s);
      otherwise estimated from the record itself, as the mismatch of the levelled
      mean against the known Earth-rate vector: the vertical component must be
      ``-omega_ie sin L`` and the horizontal magnitude ``omega_ie cos L``.

    Returns
    -------
    check : Check
        ``passed`` when the predicted 1-sigma heading error is at most
        ``max_error_deg``; ``value`` is that prediction in degrees.
    sd_deg : float
        The predicted heading error, degrees.
    """
    gyro = _triad("gyro", gyro, min_n=2)
    fs = float(fs)
    n = gyro.shape[0]
    t_s = n / fs
    w_h = earth.RATE * np.cos(np.deg2rad(lat_deg))
    w_v = -earth.RATE * np.sin(np.deg2rad(lat_deg))
    wl = levelled(gyro.mean(axis=0), roll_deg, pitch_deg)
    density = float(np.max(gyro.std(axis=0, ddof=1)) / np.sqrt(fs))
    noise = density / np.sqrt(t_s)
    if gyro_bias_sd is None:
        mismatch = max(abs(wl[2] - w_v), abs(np.hypot(wl[0], wl[1]) - w_h))
        bias = max(0.0, mismatch - 3.0 * noise)  # what noise cannot explain
        bias_src = f"bias seen in the record {np.rad2deg(bias) * 3600:.2f} deg/h (mean vs Earth rate)"
    else:
        bias = float(gyro_bias_sd)
        bias_src = f"bias {np.rad2deg(bias) * 3600:.2f} deg/h (given)"
    sd = float(np.rad2deg(np.hypot(bias, noise) / w_h)) if w_h > 0 else np.inf
    ok = bool(sd <= max_error_deg)
    detail = (f"gyrocompassing needs gyro errors << Earth's horizontal rate {np.rad2deg(w_h) * 3600:.2f} deg/h at "
              f"latitude {lat_deg:.2f}; {bias_src}, noise {np.rad2deg(noise) * 3600:.2f} deg/h over {t_s:.1f} s "
              + (f"-> predicted heading error {sd:.1f} deg (limit {max_error_deg} deg)" if sd < 180.0 else
                 "-> the gyros cannot sense Earth's rate: no heading can be found this way (a 1-sigma error "
                 "beyond 180 deg)"))
    if not ok:
        detail += ("; take the heading from a magnetometer, from the GPS course, or give it, or use a "
                   "FOG/navigation-grade gyro and a longer static period")
    return Check("gyrocompass_feasible", ok, detail, value=min(sd, 1e6), limit=max_error_deg), sd


def gyrocompass(gyro, fs, roll_deg, pitch_deg, *, lat_deg, gyro_bias_sd=None, max_error_deg=5.0,
                field_name="static") -> Heading:
    """Heading by gyrocompassing, eq. [30]: ``psi = atan2(-w_y', w_x')``.

    ``w'`` is the static gyro mean levelled with the given roll and pitch.

    Raises
    ------
    InputError
        When :func:`gyrocompass_check` predicts an error above ``max_error_deg``
        (the gyro's bias or noise swamps Earth rate), with the figures.
    """
    check, sd = gyrocompass_check(gyro, fs, roll_deg, pitch_deg, lat_deg=lat_deg, gyro_bias_sd=gyro_bias_sd,
                                  max_error_deg=max_error_deg)
    if not check.passed:
        raise InputError(field_name, check.detail)
    wl = levelled(np.asarray(gyro, dtype=float).mean(axis=0), roll_deg, pitch_deg)
    yaw = float(np.rad2deg(np.arctan2(-wl[1], wl[0])))  # eq. [30]
    return Heading(yaw, "gyrocompass", sd, None, (check,))


def heading_from_magnetometer(mag, roll_deg, pitch_deg, *, declination_deg=0.0, field_name="mag") -> Heading:
    """Tilt-compensated magnetic heading plus declination.

    ``m' = Ry(theta) Rx(phi) m``, ``psi_mag = atan2(-m_y', m_x')`` (the same
    levelling as eq. [30]), ``psi = psi_mag + declination`` (declination east
    positive). Any unit works (gauss, uT, counts) as long as the triad is
    calibrated for hard- and soft-iron.
    """
    mag = _triad(field_name, mag)
    ml = levelled(mag.mean(axis=0), roll_deg, pitch_deg)
    horiz = float(np.hypot(ml[0], ml[1]))
    total = float(np.linalg.norm(ml))
    if total == 0 or horiz / total < 0.05:
        raise InputError(field_name, f"the levelled field is almost vertical (horizontal share "
                         f"{horiz / max(total, 1e-300):.3f}); a magnetic heading is meaningless here "
                         "(near a magnetic pole, or the magnetometer is saturated)")
    yaw = transform.wrap_deg(np.rad2deg(np.arctan2(-ml[1], ml[0])) + declination_deg)
    return Heading(float(yaw), "magnetometer", None, None, ())


def course_run(fixes, *, speed_threshold=3.0, n_fixes=3):
    """The first ``n_fixes`` consecutive valid fixes faster than the threshold.

    Returns a list of ``(t, speed, course)``; shorter than ``n_fixes`` (possibly
    empty) when there is no such run.
    """
    use = []
    for fx in fixes:
        t, _, _, _, speed, course, valid = fx[:7]
        if valid and speed is not None and course is not None and speed >= speed_threshold:
            use.append((float(t), float(speed), float(course)))
            if len(use) == n_fixes:
                break
        else:
            use = []
    return use if len(use) == n_fixes else use[:0]


def heading_from_course(fixes, *, speed_threshold=3.0, n_fixes=3, yaw_turned_deg=None,
                        speed_sd=0.1) -> Heading:
    """Heading from the GPS course over ground once the speed passes a threshold.

    Parameters
    ----------
    fixes : sequence of (t, lat_deg, lon_deg, alt_m, speed_mps, course_deg, valid)
        Parsed GPS fixes in time order (:class:`imulab.core.fusion.Fix` fits).
    speed_threshold : float
        Speed above which the course is trusted, m/s (course error ~ sigma_v / speed).
    n_fixes : int
        Number of consecutive fixes above the threshold to average.
    yaw_turned_deg : callable, optional
        ``yaw_turned_deg(t)``: the yaw turned since an arbitrary origin (from the
        gyros). With it, the courses of fixes taken while turning are referred to
        the time of the first fix before averaging.
    speed_sd : float
        Receiver speed noise, m/s, for the predicted error.

    Returns
    -------
    Heading
        ``t`` is the time of the first fix used.

    Raises
    ------
    InputError
        ``nmea``: no run of ``n_fixes`` valid fixes above the threshold.
    """
    use = course_run(fixes, speed_threshold=speed_threshold, n_fixes=n_fixes)
    if len(use) < n_fixes:
        raise InputError("nmea", f"no {n_fixes} consecutive valid fixes faster than {speed_threshold} m/s, so the "
                         "heading cannot come from the GPS course; drive straight above that speed for a few "
                         "seconds, or enter the initial heading (initial.yaw_deg)")
    t0 = use[0][0]
    ang = []
    for t, _, course in use:
        turned = 0.0 if yaw_turned_deg is None else float(yaw_turned_deg(t) - yaw_turned_deg(t0))
        ang.append(np.deg2rad(course - turned))
    ang = np.asarray(ang)
    yaw = float(np.rad2deg(np.arctan2(np.sin(ang).mean(), np.cos(ang).mean())))
    speeds = np.array([u[1] for u in use])
    sd = float(np.rad2deg(speed_sd / speeds.mean()) / np.sqrt(len(use)))
    return Heading(transform.wrap_deg(yaw), "gps_course", sd, t0, ())


@dataclass(frozen=True)
class Alignment:
    """Initial attitude (and static gyro bias) from a static period.

    Attributes
    ----------
    roll_deg, pitch_deg, yaw_deg : float
    levelling : Levelling
    heading : Heading
    gyro_bias : (3,) ndarray
        Static gyro mean minus the Earth rate resolved in the body (rad/s): an
        estimate of the gyro bias for the run (zero when not estimated).
    checks : tuple of Check
    """

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    levelling: Levelling
    heading: Heading
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    checks: tuple = ()

    @property
    def rph_deg(self) -> np.ndarray:
        return np.array([self.roll_deg, self.pitch_deg, self.yaw_deg])

    def to_dict(self) -> dict:
        return {
            "roll_deg": float(self.roll_deg),
            "pitch_deg": float(self.pitch_deg),
            "yaw_deg": float(self.yaw_deg),
            "levelling": self.levelling.to_dict(),
            "heading": self.heading.to_dict(),
            "gyro_bias": np.asarray(self.gyro_bias).tolist(),
            "checks": [c.to_dict() for c in self.checks],
        }


def align(accel, gyro, fs, *, lat_deg, alt_m=0.0, heading="given", yaw_deg=None, mag=None, declination_deg=0.0,
          gyro_bias_sd=None, max_gyrocompass_error_deg=5.0, estimate_gyro_bias=True) -> Alignment:
    """Static alignment: levelling [28]-[29], then a heading by the chosen method.

    Parameters
    ----------
    accel, gyro : array_like, shape (n, 3)
        The static period, body axes (m/s^2, rad/s).
    fs : float
        Sampling rate, Hz.
    lat_deg, alt_m : float
        Position of the static period.
    heading : {"given", "gyrocompass", "magnetometer"}
        ``"given"`` uses ``yaw_deg``; ``"gyrocompass"`` eq. [30] (refused with an
        InputError when infeasible); ``"magnetometer"`` uses ``mag``. (The GPS
        course needs the drive: see :func:`heading_from_course`.)
    yaw_deg, mag, declination_deg : see ``heading``.
    estimate_gyro_bias : bool
        Take the static gyro mean minus the Earth rate in the body as the bias.

    Raises
    ------
    InputError
        ``static_s`` when the period is shorter than :data:`MIN_LEVEL_S`.
    """
    accel = _triad("accel", accel)
    gyro = _triad("gyro", gyro)
    fs = float(fs)
    t_s = accel.shape[0] / fs
    if t_s < MIN_LEVEL_S:
        raise InputError("static_s", f"the static period holds {t_s:.2f} s of samples; levelling needs at least "
                         f"{MIN_LEVEL_S} s at rest: start the record with the vehicle still for longer")
    lev = level(accel, fs, gyro=gyro, lat_deg=lat_deg, alt_m=alt_m)
    if heading == "given":
        if yaw_deg is None:
            raise InputError("initial.yaw_deg", "no heading to start from: with no GPS course and no magnetometer, "
                                                "enter the initial heading in degrees from true north (yaw_deg)")
        hd = Heading(transform.wrap_deg(float(yaw_deg)), "given")
    elif heading == "gyrocompass":
        hd = gyrocompass(gyro, fs, lev.roll_deg, lev.pitch_deg, lat_deg=lat_deg, gyro_bias_sd=gyro_bias_sd,
                         max_error_deg=max_gyrocompass_error_deg, field_name="static_s")
    elif heading == "magnetometer":
        if mag is None:
            raise InputError("mag", "heading 'magnetometer' needs magnetometer samples of the static period")
        hd = heading_from_magnetometer(mag, lev.roll_deg, lev.pitch_deg, declination_deg=declination_deg)
    else:
        raise InputError("heading", f"unknown heading method {heading!r}; use 'given', 'gyrocompass' or "
                         "'magnetometer' (or the GPS course through the replay)")
    bias = np.zeros(3)
    if estimate_gyro_bias:
        mat_bn = transform.mat_from_rph([lev.roll_deg, lev.pitch_deg, hd.yaw_deg]).T
        bias = gyro.mean(axis=0) - mat_bn @ earth.earth_rate_n(lat_deg)
    return Alignment(lev.roll_deg, lev.pitch_deg, hd.yaw_deg, lev, hd, bias, lev.checks + hd.checks)

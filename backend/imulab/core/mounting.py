"""Installation errors: mounting misalignment and lever arm (docs/method.md §3).

Mounting misalignment
    The sensor axes s are turned from the vehicle body axes b by small angles
    (d_phi, d_theta, d_psi). To first order, eq. [18],
    ``C_s^b = [[1, -d_psi, d_theta], [d_psi, 1, -d_phi], [-d_theta, d_phi, 1]]``,
    the small-angle form of ``Rz(d_psi) Ry(d_theta) Rx(d_phi)``, which is what we
    apply (exact for any angle); navigation then uses ``C_s^n = C_b^n C_s^b``,
    i.e. the sensor samples are rotated into the body first.

    Estimation on a level floor (eq. [23]-[25]):

    1. At rest on a level surface the sensor's own roll and pitch, by
       levelling (eq. [28]-[29]), are d_phi and d_theta [23], [24].
    2. Driving straight ahead, accelerating or braking, the body's lateral
       specific force is zero, so the direction of travel in the levelled
       sensor frame is ``alpha = atan(f_y / f_x)`` [25]. A sensor turned by
       +d_psi (clockwise seen from above) sees the travel direction at
       ``alpha = -d_psi``, so ``d_psi = -alpha``. We take alpha as the principal
       axis of all the horizontal samples above a threshold (least squares, so
       accelerating and braking samples both count).

Lever arm
    An IMU at ``r`` (body axes, from the vehicle's reference point / CG) senses
    ``f_imu = f_cg + dw/dt x r + w x (w x r)`` in turns; we remove that from the
    specific force before mechanization. An antenna at ``l`` from the IMU moves
    with ``v_ant = v_imu + C_b^n (w x l)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import transform
from .alignment import level, levelled
from .checks import Check
from .errors import InputError
from .lazy import lazy

sps = lazy("scipy.signal")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "Mounting",
    "mat_sb_small",
    "estimate_mounting",
    "remove_mounting",
    "angular_acceleration",
    "lever_arm_acceleration",
    "remove_lever_arm",
    "lever_arm_velocity_n",
]


def mat_sb_small(d_roll, d_pitch, d_yaw):
    """``C_s^b`` of eq. [18] for small angles in radians (first order)."""
    return np.array([[1.0, -d_yaw, d_pitch], [d_yaw, 1.0, -d_roll], [-d_pitch, d_roll, 1.0]])


@dataclass(frozen=True)
class Mounting:
    """Mounting misalignment of the sensor in the vehicle (angles of ``C_s^b``).

    Attributes
    ----------
    roll_deg, pitch_deg, yaw_deg : float
        The sensor frame is ``Rz(yaw) Ry(pitch) Rx(roll)`` from the body frame.
    roll_sd_deg, pitch_sd_deg, yaw_sd_deg : float or None
        1-sigma from the noise of the records used (None when given, not estimated).
    n_static, n_run : int
        Samples used.
    checks : tuple of Check
    """

    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    roll_sd_deg: float | None = None
    pitch_sd_deg: float | None = None
    yaw_sd_deg: float | None = None
    n_static: int = 0
    n_run: int = 0
    checks: tuple = ()

    @property
    def mat_bs(self) -> np.ndarray:
        """``C_s^b``: takes a sensor-frame vector into the body frame (exact rotation)."""
        return transform.mat_from_rph([self.roll_deg, self.pitch_deg, self.yaw_deg])

    @property
    def mat_bs_small(self) -> np.ndarray:
        """``C_s^b`` in the small-angle form of eq. [18]."""
        return mat_sb_small(*np.deg2rad([self.roll_deg, self.pitch_deg, self.yaw_deg]))

    def to_dict(self) -> dict:
        f = lambda v: None if v is None else float(v)  # noqa: E731
        return {
            "roll_deg": float(self.roll_deg), "pitch_deg": float(self.pitch_deg), "yaw_deg": float(self.yaw_deg),
            "roll_sd_deg": f(self.roll_sd_deg), "pitch_sd_deg": f(self.pitch_sd_deg), "yaw_sd_deg": f(self.yaw_sd_deg),
            "n_static": int(self.n_static), "n_run": int(self.n_run),
            "mat_bs": self.mat_bs.tolist(),
            "checks": [c.to_dict() for c in self.checks],
        }


def estimate_mounting(static_accel, run_accel, *, run_gyro=None, fs=None, smooth_s=0.5, min_accel=0.5,
                      max_yaw_rate_deg=3.0, min_samples=50) -> Mounting:
    """Mounting misalignment from a level static period and a straight run, eq. [23]-[25].

    Parameters
    ----------
    static_accel : array_like, shape (n, 3)
        Sensor specific force with the vehicle at rest on a level floor, m/s^2.
    run_accel : array_like, shape (m, 3)
        Sensor specific force while driving straight ahead on the level,
        accelerating and/or braking, m/s^2.
    run_gyro : array_like, shape (m, 3), optional
        Rates of the run; samples turning faster than ``max_yaw_rate_deg`` (deg/s)
        are left out (centripetal force would look like a lateral one).
    fs : float, optional
        Sampling rate, Hz. When given, the levelled run is averaged over
        ``smooth_s`` seconds first, so that sensor noise alone cannot pass the
        ``min_accel`` threshold (a MEMS triad has ~0.2 m/s^2 of noise per sample).
    smooth_s : float
        Averaging window, s.
    min_accel : float
        Only samples with a horizontal specific force above this (m/s^2) are used.
    min_samples : int
        Fewest run samples accepted.

    Returns
    -------
    Mounting

    Raises
    ------
    InputError
        ``mounting.run`` when too few samples accelerate straight.
    """
    lev = level(static_accel, field_name="mounting.static")
    run = np.asarray(run_accel, dtype=float)
    if run.ndim != 2 or run.shape[1] != 3:
        raise InputError("mounting.run", f"expected samples of shape (m, 3), got shape {run.shape}")
    fl = levelled(run, lev.roll_deg, lev.pitch_deg)
    if fs is not None and smooth_s and int(round(fs * smooth_s)) > 1 and run.shape[0] >= int(round(fs * smooth_s)):
        win = int(round(fs * smooth_s))
        kernel = np.ones(win) / win
        fl = np.column_stack([np.convolve(fl[:, i], kernel, mode="valid") for i in range(3)])
        if run_gyro is not None:
            run_gyro = np.column_stack([np.convolve(np.asarray(run_gyro, dtype=float)[:, i], kernel, mode="valid")
                                        for i in range(3)])
    fh = fl[:, :2]
    mag = np.hypot(fh[:, 0], fh[:, 1])
    use = mag >= min_accel
    if run_gyro is not None:
        wg = levelled(np.asarray(run_gyro, dtype=float), lev.roll_deg, lev.pitch_deg)
        use &= np.abs(np.rad2deg(wg[:, 2])) <= max_yaw_rate_deg
    n_use = int(use.sum())
    if n_use < min_samples:
        raise InputError("mounting.run", f"only {n_use} samples of the run accelerate or brake harder than "
                         f"{min_accel} m/s^2 while going straight (need {min_samples}); drive straight ahead and "
                         "accelerate firmly on a level road")
    x, y = fh[use, 0], fh[use, 1]
    sxx, syy, sxy = float(x @ x), float(y @ y), float(x @ y)
    alpha = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # eq. [25], least-squares over the run
    if abs(alpha) > np.pi / 2:
        alpha -= np.sign(alpha) * np.pi
    # Residual lateral scatter (after rotating by -alpha) gives the 1-sigma of alpha.
    ca, sa = np.cos(alpha), np.sin(alpha)
    lateral = -sa * x + ca * y
    along = ca * x + sa * y
    sd_alpha = float(np.std(lateral, ddof=1) / np.sqrt(np.sum(along**2))) if n_use > 2 else None
    checks = list(lev.checks)
    lateral_mean = float(np.mean(np.abs(lateral)))
    checks.append(Check("straight_run", lateral_mean < 0.3,
                        f"mean lateral specific force after alignment {lateral_mean:.3f} m/s^2 (limit 0.3); "
                        + ("a straight run" if lateral_mean < 0.3 else "the run was not straight: drive straight ahead"),
                        subject="mounting.run", value=lateral_mean, limit=0.3, severity="warning"))
    return Mounting(lev.roll_deg, lev.pitch_deg, float(np.rad2deg(-alpha)), lev.roll_sd_deg, lev.pitch_sd_deg,
                    None if sd_alpha is None else float(np.rad2deg(sd_alpha)), int(np.asarray(static_accel).shape[0]),
                    n_use, tuple(checks))


def remove_mounting(gyro, accel, mounting: Mounting):
    """Rotate sensor-frame samples into the vehicle body: ``x_b = C_s^b x_s`` (eq. [18]).

    Integrating the results gives the body attitude, which is what
    ``C_s^n = C_b^n C_s^b`` means for the sensor.
    """
    m = mounting.mat_bs
    return np.asarray(gyro, dtype=float) @ m.T, np.asarray(accel, dtype=float) @ m.T


def angular_acceleration(gyro, fs, smooth_s=0.05):
    """dw/dt from rate samples (rad/s^2).

    ``smooth_s`` > 0 differentiates a local quadratic fit over that window
    (Savitzky-Golay), which keeps the gyro noise from being amplified by fs;
    ``smooth_s`` = 0 takes second-order central differences.
    """
    gyro = np.asarray(gyro, dtype=float)
    n = gyro.shape[0]
    if n < 3:
        return np.zeros_like(gyro)
    win = int(round(smooth_s * fs)) | 1 if smooth_s else 0
    if win >= 5 and win <= n:
        return sps.savgol_filter(gyro, win, 2, deriv=1, delta=1.0 / fs, axis=0, mode="interp")
    return np.gradient(gyro, 1.0 / fs, axis=0)


def lever_arm_acceleration(gyro, fs, r_b, smooth_s=0.05):
    """``dw/dt x r + w x (w x r)`` (m/s^2), the extra specific force at offset r."""
    w = np.asarray(gyro, dtype=float)
    r = np.asarray(r_b, dtype=float)
    wdot = angular_acceleration(w, fs, smooth_s)
    return np.cross(wdot, r) + np.cross(w, np.cross(w, r))


def remove_lever_arm(gyro, accel, fs, r_b, smooth_s=0.05):
    """Specific force at the reference point from an IMU mounted at ``r_b`` from it.

    ``f_cg = f_imu - (dw/dt x r + w x (w x r))`` (docs/method.md §3.1), body axes.
    The rates are unchanged (a rigid body turns at one rate everywhere).
    """
    r = np.asarray(r_b, dtype=float)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise InputError("lever_arm", f"expected 3 finite numbers (x, y, z in metres, body axes), got {r.tolist()}")
    return np.asarray(accel, dtype=float) - lever_arm_acceleration(gyro, fs, r, smooth_s)


def lever_arm_velocity_n(gyro, mat_nb, l_b):
    """``C_b^n (w x l)``: velocity of a point at ``l_b`` relative to the IMU, NED (m/s)."""
    v_b = np.cross(np.asarray(gyro, dtype=float), np.asarray(l_b, dtype=float))
    return np.einsum("...ij,...j->...i", np.asarray(mat_nb, dtype=float), v_b)

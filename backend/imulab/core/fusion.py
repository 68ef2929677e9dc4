"""INS/GPS: a loosely coupled error-state EKF, GPS fixes, and the replay pipeline.

Filter (Groves, "Principles of GNSS, Inertial, and Multisensor Integrated
Navigation Systems", 2nd ed., ch. 14; Titterton & Weston ch. 12), feedback form:

* Nominal state: the strapdown solution of :mod:`imulab.core.nav` driven by the
  samples corrected with the estimated biases, ``w - b_g``, ``f - b_a``.
* Error state (15): position error (NED, m), velocity error (NED, m/s), attitude
  error ``phi`` (NED, rad, ``C_hat = (I - [phi x]) C``), gyro bias error (rad/s),
  accelerometer bias error (m/s^2); estimates minus truth.
* Dynamics: ``dr' = dv``; ``dv' = [f_n x] phi - C db_a - (2 w_ie + w_en) x dv
  + (2 g / R) dr_D e_D``; ``phi' = C db_g - w_in x phi + dw_in(dv, dr_N)``;
  biases random walks. Propagated every ``propagation_s`` with
  ``Phi = I + F dt + (F dt)^2 / 2``.
* Measurements, applied when they arrive on the IMU clock (the study's
  asynchronous approach: at the first IMU sample at or after the receive time):
  RMC position (antenna lever arm included), horizontal velocity from speed and
  course when the speed is above ``min_speed`` (below, the course is meaningless
  and ignored, and the speed alone bounds the velocity), GGA altitude when present, otherwise a ground-vehicle constraint
  (body-frame vertical velocity zero); zero velocity during the known static
  period. Each group is gated by its chi-square innovation test
  (``gate_probability``); a gate that rejects ``gate_reopen`` times in a row
  lets the next one through, so a filter that has drifted can recover.
* After each update the error estimate corrects the nominal state and is reset.

GPS input is numeric (:class:`Fix`): the core reads no NMEA. The service and
scripts parse receiver logs with :func:`imulab.devices.nmea.parse_log` (the one
NMEA parser) and pass the fixes; fixes that are not valid never reach the filter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numba
import numpy as np

from . import alignment, mounting as mounting_mod, nav, transform
from .drives import GRADES
from .checks import Check
from .errors import InputError
from .lazy import lazy
from .nav import Trajectory, _step

sps = lazy("scipy.signal")  # loaded at first use: a server's start never calls it (core/lazy.py)
special = lazy("scipy.special")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "Fix",
    "FilterSettings",
    "FusionResult",
    "run_filter",
    "ReplayResult",
    "replay",
    "STATE_NAMES",
]

#: Names of the 15 error states, in order.
STATE_NAMES = ("r_n", "r_e", "r_d", "v_n", "v_e", "v_d", "phi_n", "phi_e", "phi_d",
               "bg_x", "bg_y", "bg_z", "ba_x", "ba_y", "ba_z")


# ---------------------------------------------------------------------------
# GPS fixes (numbers; NMEA text is parsed outside the core)
# ---------------------------------------------------------------------------

class Fix(NamedTuple):
    """One GPS fix on the IMU clock.

    ``alt_m`` is the height above the WGS-84 ellipsoid (the navigation frame's
    height: GGA's MSL altitude plus its geoid separation) or None when unknown;
    ``speed_mps`` (m/s) and ``course_deg`` (degrees true) are the receiver's
    speed and course over ground, None when not sent; ``valid`` is False for a
    fix that must not aid the filter (status V, mode E/N).
    """

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float | None
    speed_mps: float | None
    course_deg: float | None
    valid: bool


# ---------------------------------------------------------------------------
# Filter settings and result
# ---------------------------------------------------------------------------

_D2R = np.pi / 180.0


@dataclass(frozen=True)
class FilterSettings:
    """Noise model and options of the INS/GPS filter (SI units).

    The defaults suit a low-cost MEMS unit (the 3DM-GX3-25 class: ARW
    0.03 deg/s/sqrt(Hz), VRW 80 ug/sqrt(Hz)) and a consumer receiver.

    Attributes
    ----------
    gyro_noise : float
        Angle random walk, rad/sqrt(s).
    accel_noise : float
        Velocity random walk, m/s/sqrt(s).
    gyro_bias_sd, accel_bias_sd : float
        Initial 1-sigma of the bias errors (rad/s, m/s^2).
    gyro_bias_walk, accel_bias_walk : float
        Bias random-walk densities (rad/s/sqrt(s), m/s^2/sqrt(s)).
    position_sd, altitude_sd : float
        GPS horizontal (per axis) and vertical noise, m.
    velocity_sd : float
        GPS horizontal velocity noise per axis, m/s.
    min_speed : float
        Below this speed (m/s) the RMC course is ignored; the speed alone then
        bounds the velocity (zero with variance ``speed^2 / 2 + velocity_sd^2``
        per axis).
    ground_vehicle : bool
        Apply the body-vertical-velocity constraint when a fix has no altitude.
    vertical_constraint_sd : float
        Its noise, m/s.
    lateral_constraint_sd : float or None
        Ground vehicles: non-holonomic lateral constraint (body y velocity zero),
        m/s; 0.5 m/s tolerates a few degrees of sideslip. None disables it (do so
        for vehicles that slide, or when the mounting yaw is not removed).
    zero_velocity_sd : float
        Noise of the zero-velocity update in the static period, m/s.
    gate_probability : float
        Chi-square gate: innovations beyond this quantile are rejected.
    gate_reopen : int
        After this many rejections in a row the next measurement is taken.
    init_position_sd, init_velocity_sd : float
        Initial 1-sigma (m, m/s).
    init_level_sd_deg, init_heading_sd_deg : float
        Initial attitude 1-sigma, degrees.
    propagation_s : float
        Covariance propagation step, s.
    antenna : (3,) tuple
        GPS antenna position from the IMU, body axes, m.
    gps_delay_s : float
        Known receiver latency (receive time minus the fix's epoch), s: the
        predicted antenna position and velocity are taken back by it
        (``r - v d``, ``v - a d``) before the comparison.
    output_every_s : float
        Spacing of the stored standard deviations, s.
    """

    gyro_noise: float = 0.03 * _D2R
    accel_noise: float = 80e-6 * 9.80665
    gyro_bias_sd: float = 0.05 * _D2R
    accel_bias_sd: float = 0.05
    gyro_bias_walk: float = 2e-5
    accel_bias_walk: float = 2e-4
    position_sd: float = 2.0
    altitude_sd: float = 4.0
    velocity_sd: float = 0.1
    min_speed: float = 1.0
    ground_vehicle: bool = True
    vertical_constraint_sd: float = 0.1
    lateral_constraint_sd: float | None = 0.5
    zero_velocity_sd: float = 0.02
    gate_probability: float = 0.9999
    gate_reopen: int = 5
    init_position_sd: float = 3.0
    init_velocity_sd: float = 0.1
    init_level_sd_deg: float = 1.0
    init_heading_sd_deg: float = 3.0
    propagation_s: float = 0.1
    antenna: tuple = (0.0, 0.0, 0.0)
    gps_delay_s: float = 0.0
    output_every_s: float = 1.0

    @classmethod
    def for_grade(cls, grade: str, **overrides) -> "FilterSettings":
        """Noise figures for an IMU grade of docs/method.md §2 (``"commercial"`` = MEMS)."""
        if grade == "gx3-25":
            return replace(cls(), **overrides)
        if grade not in GRADES:
            raise InputError("grade", f"unknown IMU grade {grade!r}; use one of {sorted(GRADES) + ['gx3-25']}")
        a_mg, vrw, g_dh, arw = GRADES[grade]
        base = dict(gyro_noise=arw * _D2R / 60.0, accel_noise=vrw / 60.0,
                    gyro_bias_sd=max(g_dh * _D2R / 3600.0, 1e-7), accel_bias_sd=max(a_mg * 1e-3 * 9.80665, 1e-5),
                    gyro_bias_walk=max(0.1 * g_dh * _D2R / 3600.0 * np.sqrt(2 / 100.0), 1e-9),
                    accel_bias_walk=max(0.1 * a_mg * 1e-3 * 9.80665 * np.sqrt(2 / 100.0), 1e-7))
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["antenna"] = list(map(float, self.antenna))
        return d


@dataclass(frozen=True)
class FusionResult:
    """INS/GPS solution with its covariance.

    Attributes
    ----------
    trajectory : Trajectory
        The corrected navigation state at every IMU sample.
    t_sd : (m,) ndarray
        Times of the stored uncertainty and bias estimates, s.
    sd : (m, 15) ndarray
        1-sigma of the error states (:data:`STATE_NAMES`: m, m/s, rad, rad/s, m/s^2).
    rph_sd_deg : (m, 3) ndarray
        1-sigma of roll, pitch, yaw, degrees (from ``phi``).
    gyro_bias, accel_bias : (m, 3) ndarray
        Bias estimates at ``t_sd`` (rad/s, m/s^2).
    covariance : (15, 15) ndarray
        The final covariance.
    fix_t : (k,) ndarray
        Times of the fixes handed to the filter.
    innovations : (k, 3) ndarray
        Normalised innovation (sqrt of the chi-square statistic per dof) of the
        position, velocity and altitude/constraint groups (NaN when not used).
    accepted : (k, 3) ndarray of int
        Per group: 1 accepted, 0 gated out, -1 not applicable.
    checks : tuple of Check
    """

    trajectory: Trajectory
    t_sd: np.ndarray
    sd: np.ndarray
    rph_sd_deg: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    covariance: np.ndarray
    fix_t: np.ndarray
    innovations: np.ndarray
    accepted: np.ndarray
    checks: tuple = ()

    def to_dict(self) -> dict:
        return {
            "trajectory": self.trajectory.to_dict(),
            "t_sd": self.t_sd.tolist(),
            "sd": self.sd.tolist(),
            "state_names": list(STATE_NAMES),
            "rph_sd_deg": self.rph_sd_deg.tolist(),
            "gyro_bias": self.gyro_bias.tolist(),
            "accel_bias": self.accel_bias.tolist(),
            "covariance": self.covariance.tolist(),
            "fix_t": self.fix_t.tolist(),
            "innovations": np.where(np.isfinite(self.innovations), self.innovations, None).tolist(),
            "accepted": self.accepted.tolist(),
            "checks": [c.to_dict() for c in self.checks],
        }


# ---------------------------------------------------------------------------
# Compiled filter
# ---------------------------------------------------------------------------

_NX = 15
# params layout
_P_GN, _P_AN, _P_GW, _P_AW, _P_POS, _P_ALT, _P_VEL, _P_MINV, _P_VC, _P_LC, _P_ZV, _P_GATE1, _P_GATE2, \
    _P_GATE3, _P_REOPEN, _P_DELAY, _P_ZV_UNTIL, _P_GROUND = range(18)


@numba.njit(cache=True)
def _propagate(P, F, dtc, q_diag, tmp1, tmp2, phi):
    """P = Phi P Phi^T + Q dt with Phi = I + F dt + (F dt)^2 / 2.

    F has ~45 non-zeros of 225 and Phi ~120: the products run over non-zeros only.
    """
    n = _NX
    for i in range(n):
        for j in range(n):
            phi[i, j] = F[i, j] * dtc
    h = 0.5 * dtc * dtc
    for i in range(n):
        for k in range(n):
            fik = F[i, k]
            if fik != 0.0:
                for j in range(n):
                    phi[i, j] += h * fik * F[k, j]
        phi[i, i] += 1.0
    # row lists of Phi's non-zeros
    nz = np.empty((n, n), dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for k in range(n):
            if phi[i, k] != 0.0:
                nz[i, c] = k
                c += 1
        cnt[i] = c
    for i in range(n):
        for j in range(n):
            s = 0.0
            for a in range(cnt[i]):
                k = nz[i, a]
                s += phi[i, k] * P[k, j]
            tmp1[i, j] = s
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for a in range(cnt[j]):
                k = nz[j, a]
                s += tmp1[i, k] * phi[j, k]
            tmp2[i, j] = s
            tmp2[j, i] = s
    for i in range(n):
        for j in range(n):
            P[i, j] = tmp2[i, j]
        P[i, i] += q_diag[i] * dtc


@numba.njit(cache=True)
def _system_matrix(F, pos, vel, c, fb, gyro_tau, accel_tau):
    for i in range(_NX):
        for j in range(_NX):
            F[i, j] = 0.0
    lat, h = pos[0], pos[2]
    sl, cl = np.sin(lat), np.cos(lat)
    x = 1.0 - nav._E2 * sl * sl
    re = nav._A / np.sqrt(x) + h
    rn = nav._A * (1.0 - nav._E2) / (x * np.sqrt(x)) + h
    tl = sl / cl
    vn, ve, vd = vel[0], vel[1], vel[2]
    om1, om3 = nav._RATE * cl, -nav._RATE * sl
    r1, r2, r3 = ve / re, -vn / rn, -ve * tl / re
    w1, w2, w3 = om1 + r1, r2, om3 + r3  # w_in
    a1, a2, a3 = om1 + w1, w2, om3 + w3  # 2 w_ie + w_en
    fn0 = c[0, 0] * fb[0] + c[0, 1] * fb[1] + c[0, 2] * fb[2]
    fn1 = c[1, 0] * fb[0] + c[1, 1] * fb[1] + c[1, 2] * fb[2]
    fn2 = c[2, 0] * fb[0] + c[2, 1] * fb[1] + c[2, 2] * fb[2]
    # dr' = dv
    F[0, 3] = 1.0
    F[1, 4] = 1.0
    F[2, 5] = 1.0
    # dv' = -[a x] dv + [f x] phi - C dba + 2 g / R dr_D
    F[3, 4], F[3, 5] = a3, -a2
    F[4, 3], F[4, 5] = -a3, a1
    F[5, 3], F[5, 4] = a2, -a1
    F[3, 7], F[3, 8] = -fn2, fn1
    F[4, 6], F[4, 8] = fn2, -fn0
    F[5, 6], F[5, 7] = -fn1, fn0
    g = nav._gravity(sl * sl, h)
    F[5, 2] = 2.0 * g / np.sqrt(re * rn)
    for i in range(3):
        for j in range(3):
            F[3 + i, 12 + j] = -c[i, j]
            F[6 + i, 9 + j] = c[i, j]
    # phi' = -[w_in x] phi + C dbg + d(w_en)/dv dv + d(w_ie)/dlat dlat
    F[6, 7], F[6, 8] = w3, -w2
    F[7, 6], F[7, 8] = -w3, w1
    F[8, 6], F[8, 7] = w2, -w1
    F[6, 4] = 1.0 / re
    F[7, 3] = -1.0 / rn
    F[8, 4] = -tl / re
    F[6, 0] = -nav._RATE * sl / rn
    F[8, 0] = -nav._RATE * cl / rn
    if gyro_tau > 0:
        for i in range(9, 12):
            F[i, i] = -1.0 / gyro_tau
    if accel_tau > 0:
        for i in range(12, 15):
            F[i, i] = -1.0 / accel_tau


@numba.njit(cache=True)
def _inv_small(S, m, Si):
    """Inverse of the leading m x m (m <= 3) block of S into Si; False if singular."""
    if m == 1:
        if S[0, 0] <= 0.0:
            return False
        Si[0, 0] = 1.0 / S[0, 0]
        return True
    if m == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        if det <= 0.0:
            return False
        Si[0, 0] = S[1, 1] / det
        Si[1, 1] = S[0, 0] / det
        Si[0, 1] = -S[0, 1] / det
        Si[1, 0] = -S[1, 0] / det
        return True
    c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
    c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
    det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
    if det <= 0.0:
        return False
    Si[0, 0] = c00 / det
    Si[1, 0] = c01 / det
    Si[2, 0] = c02 / det
    Si[0, 1] = (S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]) / det
    Si[1, 1] = (S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]) / det
    Si[2, 1] = (S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]) / det
    Si[0, 2] = (S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]) / det
    Si[1, 2] = (S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]) / det
    Si[2, 2] = (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]) / det
    return True


@numba.njit(cache=True)
def _update(P, x, H, z, r_diag, m, gate, force, K, S, PHt, Si, T):
    """Kalman update of x and P with the first m rows of H.

    Returns (d2, accepted) with d2 the chi-square statistic of the innovation.
    P is updated in Joseph form, (I - K H) P (I - K H)^T + K R K^T.
    """
    n = _NX
    y = np.empty(3)
    for a in range(m):
        v = z[a]
        for j in range(n):
            v -= H[a, j] * x[j]
        y[a] = v
    for i in range(n):
        for a in range(m):
            v = 0.0
            for j in range(n):
                v += P[i, j] * H[a, j]
            PHt[i, a] = v
    for a in range(m):
        for b in range(m):
            v = 0.0
            for j in range(n):
                v += H[a, j] * PHt[j, b]
            S[a, b] = v
        S[a, a] += r_diag[a]
    if not _inv_small(S, m, Si):
        return np.inf, False
    d2 = 0.0
    for a in range(m):
        for b in range(m):
            d2 += y[a] * Si[a, b] * y[b]
    if d2 > gate and not force:
        return d2, False
    for i in range(n):
        for a in range(m):
            v = 0.0
            for b in range(m):
                v += PHt[i, b] * Si[b, a]
            K[i, a] = v
    for i in range(n):
        v = 0.0
        for a in range(m):
            v += K[i, a] * y[a]
        x[i] += v
    # T = (I - K H) P, then P = T (I - K H)^T + K R K^T
    for i in range(n):
        for j in range(n):
            v = P[i, j]
            for a in range(m):
                v -= K[i, a] * PHt[j, a]  # (K H P)_ij = K_i. (P H^T)_j.
            T[i, j] = v
    for i in range(n):
        for j in range(i, n):
            v = T[i, j]
            for a in range(m):
                hk = 0.0
                for l in range(n):
                    hk += H[a, l] * T[i, l]
                v -= hk * K[j, a]
                v += K[i, a] * r_diag[a] * K[j, a]
            P[i, j] = v
            P[j, i] = v
    return d2, True


@numba.njit(cache=True)
def _feedback(x, pos, vel, c, bg, ba, tmp_a, tmp_b):
    lat, h = pos[0], pos[2]
    sl = np.sin(lat)
    xx = 1.0 - nav._E2 * sl * sl
    re = nav._A / np.sqrt(xx) + h
    rn = nav._A * (1.0 - nav._E2) / (xx * np.sqrt(xx)) + h
    pos[0] = lat - x[0] / rn
    pos[1] = pos[1] - x[1] / (re * np.cos(lat))
    pos[2] = h + x[2]
    for i in range(3):
        vel[i] -= x[3 + i]
        bg[i] -= x[9 + i]
        ba[i] -= x[12 + i]
    # C = exp([phi x]) C_hat  (C_hat = (I - [phi x]) C)
    nav._rotvec_mat(x[6], x[7], x[8], tmp_a)
    for i in range(3):
        for j in range(3):
            tmp_b[i, j] = tmp_a[i, 0] * c[0, j] + tmp_a[i, 1] * c[1, j] + tmp_a[i, 2] * c[2, j]
    for i in range(3):
        for j in range(3):
            c[i, j] = tmp_b[i, j]
    for i in range(_NX):
        x[i] = 0.0


@numba.njit(cache=True)
def _apply_fix(j, fd, zero_vel, pos, vel, c, bg, ba, P, x, wlast, acc_n, params, antenna, reject_run, innov,
               accepted, H, z, rd, K, S, PHt, Si, T, tmp_a, tmp_b):
    """All measurement updates of fix j, in turn: group 0 position (+ GGA altitude),
    group 1 velocity (RMC vector, low-speed bound, or zero velocity at rest),
    group 2 ground-vehicle constraints. Each group is gated on its own and fed
    back into the nominal state before the next is formed."""
    for group in range(3):
        lat, h = pos[0], pos[2]
        sl = np.sin(lat)
        xx = 1.0 - nav._E2 * sl * sl
        re = nav._A / np.sqrt(xx) + h
        rn = nav._A * (1.0 - nav._E2) / (xx * np.sqrt(xx)) + h
        # antenna offset C l and velocity v + C (w x l), with the corrected rate
        cl0 = c[0, 0] * antenna[0] + c[0, 1] * antenna[1] + c[0, 2] * antenna[2]
        cl1 = c[1, 0] * antenna[0] + c[1, 1] * antenna[1] + c[1, 2] * antenna[2]
        cl2 = c[2, 0] * antenna[0] + c[2, 1] * antenna[1] + c[2, 2] * antenna[2]
        wl0 = wlast[1] * antenna[2] - wlast[2] * antenna[1]
        wl1 = wlast[2] * antenna[0] - wlast[0] * antenna[2]
        wl2 = wlast[0] * antenna[1] - wlast[1] * antenna[0]
        va0 = vel[0] + c[0, 0] * wl0 + c[0, 1] * wl1 + c[0, 2] * wl2
        va1 = vel[1] + c[1, 0] * wl0 + c[1, 1] * wl1 + c[1, 2] * wl2
        # the fix describes t - delay: take position and velocity back by it
        delay = params[_P_DELAY]
        for i in range(3):
            for jj in range(_NX):
                H[i, jj] = 0.0
        m = 0
        force = False
        gate = 0.0
        if group == 0:
            H[0, 0] = 1.0
            H[1, 1] = 1.0
            H[0, 7], H[0, 8] = -cl2, cl1  # [(C l) x] rows N, E
            H[1, 6], H[1, 8] = cl2, -cl0
            z[0] = (lat - fd[0]) * rn + cl0 - va0 * delay
            z[1] = (pos[1] - fd[1]) * re * np.cos(lat) + cl1 - va1 * delay
            rd[0] = params[_P_POS] ** 2
            rd[1] = rd[0]
            m = 2
            if fd[3] > 0.5:  # GGA altitude
                H[2, 2] = 1.0
                H[2, 6], H[2, 7] = -cl1, cl0
                z[2] = -(h - fd[2]) + cl2 - vel[2] * delay
                rd[2] = params[_P_ALT] ** 2
                m = 3
        elif group == 1:
            if zero_vel:
                for i in range(3):
                    H[i, 3 + i] = 1.0
                    z[i] = vel[i]
                    rd[i] = params[_P_ZV] ** 2
                m = 3
                force = True
            elif fd[8] > 0.5:
                H[0, 3] = 1.0
                H[1, 4] = 1.0
                if fd[6] > 0.5 and fd[7] >= params[_P_MINV]:
                    # speed and course: the horizontal velocity vector
                    z[0] = va0 - acc_n[0] * delay - fd[4]
                    z[1] = va1 - acc_n[1] * delay - fd[5]
                    rd[0] = params[_P_VEL] ** 2
                else:
                    # low speed: the course is meaningless and is not used; the speed s
                    # alone bounds the velocity: a vector of length s in an unknown
                    # direction has variance s^2 / 2 per component.
                    z[0] = va0
                    z[1] = va1
                    rd[0] = 0.5 * fd[7] ** 2 + params[_P_VEL] ** 2
                rd[1] = rd[0]
                m = 2
        elif params[_P_GROUND] > 0.5 and not zero_vel:
            # body-frame velocity constraints: z (when no altitude), then y (optional)
            for ai in range(2):
                axis = 2 - ai
                if axis == 2 and fd[3] > 0.5:
                    continue
                if axis == 1 and params[_P_LC] <= 0.0:
                    continue
                ca0, ca1, ca2 = c[0, axis], c[1, axis], c[2, axis]
                H[m, 3] = ca0
                H[m, 4] = ca1
                H[m, 5] = ca2
                # C_hat^T v_hat = v_b + C^T dv - C^T [v x] phi: the phi row is v x c_col
                H[m, 6] = vel[1] * ca2 - vel[2] * ca1
                H[m, 7] = vel[2] * ca0 - vel[0] * ca2
                H[m, 8] = vel[0] * ca1 - vel[1] * ca0
                z[m] = ca0 * vel[0] + ca1 * vel[1] + ca2 * vel[2]
                rd[m] = (params[_P_VC] if axis == 2 else params[_P_LC]) ** 2
                m += 1
        if m == 0:
            continue
        gate = params[_P_GATE1] if m == 1 else (params[_P_GATE2] if m == 2 else params[_P_GATE3])
        if not force:
            force = reject_run[group] >= params[_P_REOPEN]
        d2, ok = _update(P, x, H, z, rd, m, gate, force, K, S, PHt, Si, T)
        innov[j, group] = np.sqrt(d2 / m)
        accepted[j, group] = 1 if ok else 0
        reject_run[group] = 0 if ok else reject_run[group] + 1
        if ok:
            _feedback(x, pos, vel, c, bg, ba, tmp_a, tmp_b)


@numba.njit(cache=True, nogil=True)  # the study's free INS runs meanwhile on another thread
def _filter_kernel(t, gyro, accel, pos, vel, c, bg, ba, P, fix_k, fix_data, params, antenna, prop_n, sd_stride,
                   gyro_tau, accel_tau, out_lla, out_v, out_rph, sd_t, sd_out, bias_out, innov, accepted):
    n = gyro.shape[0]
    nfix = fix_k.shape[0]
    tmp_a = np.empty((3, 3))
    tmp_b = np.empty((3, 3))
    tmp_c = np.empty((3, 3))
    F = np.zeros((_NX, _NX))
    tmp1 = np.empty((_NX, _NX))
    tmp2 = np.empty((_NX, _NX))
    phi = np.empty((_NX, _NX))
    H = np.zeros((3, _NX))
    z = np.zeros(3)
    rd = np.zeros(3)
    K = np.zeros((_NX, 3))
    S = np.zeros((3, 3))
    PHt = np.zeros((_NX, 3))
    Si = np.zeros((3, 3))
    x = np.zeros(_NX)
    q = np.zeros(_NX)
    for i in range(3):
        q[3 + i] = params[_P_AN] ** 2
        q[6 + i] = params[_P_GN] ** 2
        q[9 + i] = params[_P_GW] ** 2
        q[12 + i] = params[_P_AW] ** 2
    w0 = np.empty(3)
    w1 = np.empty(3)
    f0 = np.empty(3)
    f1 = np.empty(3)
    fsum = np.zeros(3)
    wlast = np.zeros(3)
    acc_n = np.zeros(3)
    t_acc = 0.0
    n_acc = 0
    n_sd = 0
    n_since_sd = 0
    reject_run = np.zeros(3, dtype=np.int64)
    j = 0  # next fix
    for k in range(n):
        for i in range(3):
            wlast[i] = gyro[k, i] - bg[i]
        # --- covariance propagation: every prop_n samples, and up to each fix -------
        fix_now = j < nfix and fix_k[j] <= k
        if t_acc > 0.0 and (n_acc >= prop_n or fix_now):
            regular = n_acc >= prop_n
            for i in range(3):
                fsum[i] /= n_acc
            _system_matrix(F, pos, vel, c, fsum, gyro_tau, accel_tau)
            _propagate(P, F, t_acc, q, tmp1, tmp2, phi)
            t_acc = 0.0
            n_acc = 0
            fsum[:] = 0.0
            if regular:
                n_since_sd += 1
                if n_since_sd >= sd_stride and n_sd < sd_t.shape[0]:
                    n_since_sd = 0
                    sd_t[n_sd] = t[k]
                    for i in range(_NX):
                        sd_out[n_sd, i] = np.sqrt(max(P[i, i], 0.0))
                    for i in range(3):
                        bias_out[n_sd, i] = bg[i]
                        bias_out[n_sd, 3 + i] = ba[i]
                    n_sd += 1
        # --- measurements that arrived by this sample (on the IMU clock) ------------
        while j < nfix and fix_k[j] <= k:
            _apply_fix(j, fix_data[j], t[k] <= params[_P_ZV_UNTIL], pos, vel, c, bg, ba, P, x, wlast, acc_n, params,
                       antenna, reject_run, innov, accepted, H, z, rd, K, S, PHt, Si, tmp1, tmp_a, tmp_b)
            j += 1
        # --- store ---------------------------------------------------------------
        nav._store(k, pos, vel, c, out_lla, out_v, out_rph)
        if k == n - 1:
            break
        # --- propagate nominal ---------------------------------------------------
        for i in range(3):
            w0[i] = gyro[k, i] - bg[i]
            w1[i] = gyro[k + 1, i] - bg[i]
            f0[i] = accel[k, i] - ba[i]
            f1[i] = accel[k + 1, i] - ba[i]
            fsum[i] += 0.5 * (f0[i] + f1[i])
        dt = t[k + 1] - t[k]
        for i in range(3):
            acc_n[i] = vel[i]
        _step(pos, vel, c, w0, w1, f0, f1, dt, tmp_a, tmp_b, tmp_c)
        for i in range(3):
            acc_n[i] = (vel[i] - acc_n[i]) / dt
        t_acc += dt
        n_acc += 1
    return n_sd


def _phi_to_rph_sd(sd_phi, rph_deg):
    """1-sigma of roll, pitch, yaw from that of phi (diagonal terms only).

    With ``C_hat = (I - [phi x]) C`` the Euler-angle errors are ``d(rph) = T phi``,
    T from differentiating roll = atan2(C32, C33), pitch = -asin(C31),
    yaw = atan2(C21, C11) (level: d(roll, pitch, yaw) = -(phi_N, phi_E, phi_D)
    rotated by yaw).
    """
    r, p, y = np.deg2rad(rph_deg).T
    cy, sy, cp, tp = np.cos(y), np.sin(y), np.cos(p), np.tan(p)
    # d(rph) = T phi with T rows: [-cy/cp, -sy/cp, 0], [sy, -cy, 0], [-cy tp, -sy tp, -1]
    a, b, cc = sd_phi[:, 0], sd_phi[:, 1], sd_phi[:, 2]
    roll = np.hypot(cy / cp * a, sy / cp * b)
    pitch = np.hypot(sy * a, cy * b)
    yaw = np.sqrt((cy * tp * a) ** 2 + (sy * tp * b) ** 2 + cc**2)
    return np.rad2deg(np.stack([roll, pitch, yaw], axis=1))


def warm_up():
    """Compile (or load from the on-disk cache) the filter's kernels (``make setup`` runs it).

    Two seconds at rest with two fixes: enough to reach the propagation, the update
    and the feedback kernels, so no replay of a server's life pays the compilation.
    """
    n = 200
    t = np.arange(n) * 0.01
    accel = np.tile([0.0, 0.0, -9.8], (n, 1))
    fixes = [Fix(k, 45.0, 7.0, 100.0, 0.0, 0.0, True) for k in (0.5, 1.5)]
    run_filter(t, np.zeros((n, 3)), accel, fixes, lat_deg=45.0, lon_deg=7.0, alt_m=100.0, rph_deg=(0.0, 0.0, 0.0))


def run_filter(t, gyro, accel, fixes, *, lat_deg, lon_deg, alt_m, velocity_ned=(0.0, 0.0, 0.0), rph_deg=None,
               mat_nb=None, gyro_bias=(0.0, 0.0, 0.0), accel_bias=(0.0, 0.0, 0.0), settings=None,
               zero_velocity_until=-np.inf, gyro_bias_tau=0.0, accel_bias_tau=0.0) -> FusionResult:
    """Run the INS/GPS EKF over body-frame samples and GPS fixes.

    Parameters
    ----------
    t : (n,) array
        IMU sample times, s (strictly increasing).
    gyro, accel : (n, 3) arrays
        Body-frame rate (rad/s) and specific force (m/s^2), already corrected for
        mounting and lever arm if needed.
    fixes : sequence of Fix (or 7-tuples)
        Receive times on the IMU clock; invalid fixes are skipped, fixes outside
        ``[t[0], t[-1]]`` are ignored.
    lat_deg, lon_deg, alt_m, velocity_ned : initial state at ``t[0]``.
    rph_deg or mat_nb : initial attitude.
    gyro_bias, accel_bias : initial bias estimates.
    settings : FilterSettings
    zero_velocity_until : float
        Fixes received up to this time also carry a zero-velocity update.
    gyro_bias_tau, accel_bias_tau : float
        Gauss-Markov correlation times of the biases (0 = random walk).

    Returns
    -------
    FusionResult
    """
    s = settings or FilterSettings()
    t = np.ascontiguousarray(t, dtype=float)
    gyro = np.ascontiguousarray(gyro, dtype=float)
    accel = np.ascontiguousarray(accel, dtype=float)
    n = t.shape[0]
    if mat_nb is None:
        lat, lon, alt, v, rph = nav.initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned,
                                                         (0, 0, 0) if rph_deg is None else rph_deg)
        mat_nb = transform.mat_from_rph(rph)
    else:
        lat, lon, alt, v, _ = nav.initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned)
    use = [f for f in fixes if f[6] and t[0] <= f[0] <= t[-1]]
    nfix = len(use)
    fix_t = np.array([f[0] for f in use], dtype=float)
    fix_k = np.searchsorted(t, fix_t, side="left").astype(np.int64)
    fix_data = np.zeros((nfix, 9))
    for i, f in enumerate(use):
        _, la, lo, al, spd, crs, _ = f[:7]
        fix_data[i, 0] = np.deg2rad(la)
        fix_data[i, 1] = np.deg2rad(lo)
        if al is not None:
            fix_data[i, 2] = al
            fix_data[i, 3] = 1.0
        if spd is not None:
            fix_data[i, 7] = spd
            fix_data[i, 8] = 1.0
            if crs is not None:
                fix_data[i, 4] = spd * np.cos(np.deg2rad(crs))
                fix_data[i, 5] = spd * np.sin(np.deg2rad(crs))
                fix_data[i, 6] = 1.0
    params = np.zeros(18)
    params[_P_GN], params[_P_AN] = s.gyro_noise, s.accel_noise
    params[_P_GW], params[_P_AW] = s.gyro_bias_walk, s.accel_bias_walk
    params[_P_POS], params[_P_ALT], params[_P_VEL] = s.position_sd, s.altitude_sd, s.velocity_sd
    params[_P_MINV] = s.min_speed
    params[_P_VC] = s.vertical_constraint_sd
    params[_P_LC] = s.lateral_constraint_sd or 0.0
    params[_P_ZV] = s.zero_velocity_sd
    # chi-square quantiles for 1, 2, 3 degrees of freedom (chdtri is the inverse survival)
    params[_P_GATE1] = special.chdtri(1, 1.0 - s.gate_probability)
    params[_P_GATE2] = special.chdtri(2, 1.0 - s.gate_probability)
    params[_P_GATE3] = special.chdtri(3, 1.0 - s.gate_probability)
    params[_P_REOPEN] = s.gate_reopen
    params[_P_DELAY] = s.gps_delay_s
    params[_P_ZV_UNTIL] = zero_velocity_until
    params[_P_GROUND] = 1.0 if s.ground_vehicle else 0.0

    P = np.zeros((_NX, _NX))
    lev = np.deg2rad(s.init_level_sd_deg) ** 2
    for i in range(3):
        P[i, i] = s.init_position_sd**2
        P[3 + i, 3 + i] = s.init_velocity_sd**2
        P[9 + i, 9 + i] = s.gyro_bias_sd**2
        P[12 + i, 12 + i] = s.accel_bias_sd**2
    P[6, 6] = P[7, 7] = lev
    P[8, 8] = np.deg2rad(s.init_heading_sd_deg) ** 2

    median_dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    prop_n = max(1, int(round(s.propagation_s / median_dt)))
    sd_stride = max(1, int(round(s.output_every_s / (prop_n * median_dt))))
    m_sd = n // (prop_n * sd_stride) + 2
    out_lla = np.empty((n, 3))
    out_v = np.empty((n, 3))
    out_rph = np.empty((n, 3))
    sd_t = np.empty(m_sd)
    sd_out = np.empty((m_sd, _NX))
    bias_out = np.empty((m_sd, 6))
    innov = np.full((nfix, 3), np.nan)
    accepted = np.full((nfix, 3), -1, dtype=np.int64)
    pos = np.array([np.deg2rad(lat), np.deg2rad(lon), alt])
    vel = np.array(v, dtype=float)
    c = np.array(mat_nb, dtype=float)
    bg = np.array(gyro_bias, dtype=float)
    ba = np.array(accel_bias, dtype=float)
    n_sd = _filter_kernel(t, gyro, accel, pos, vel, c, bg, ba, P, fix_k, fix_data, params,
                          np.asarray(s.antenna, dtype=float), prop_n, sd_stride, float(gyro_bias_tau),
                          float(accel_bias_tau), out_lla, out_v, out_rph, sd_t, sd_out, bias_out, innov, accepted)
    traj = Trajectory(t, out_lla[:, 0], out_lla[:, 1], out_lla[:, 2], out_v, out_rph)
    sd_t, sd_out, bias_out = sd_t[:n_sd], sd_out[:n_sd], bias_out[:n_sd]
    idx = np.clip(np.searchsorted(t, sd_t), 0, n - 1)
    rph_sd = _phi_to_rph_sd(sd_out[:, 6:9], out_rph[idx]) if n_sd else np.zeros((0, 3))
    pos_acc = accepted[:, 0]
    n_rej = int(np.sum(pos_acc == 0))
    checks = (Check("gps_gating", n_rej <= max(1, nfix // 20),
                    f"{nfix} fixes used; {n_rej} position updates failed the chi-square gate "
                    f"(p = {s.gate_probability})", subject="nmea", value=float(n_rej),
                    limit=float(max(1, nfix // 20)), severity="warning"),)
    return FusionResult(traj, sd_t, sd_out, rph_sd, bias_out[:, :3], bias_out[:, 3:], P.copy(), fix_t, innov,
                        accepted, checks)


# ---------------------------------------------------------------------------
# Replay orchestration
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ReplayResult:
    """What a navigation replay produces (the REST response's ``solutions`` and more).

    Attributes
    ----------
    ins : Trajectory
        Free inertial solution after alignment.
    ins_gps : Trajectory or None
        INS/GPS filter solution (None with ``fuse=False``).
    fusion : FusionResult or None
        The filter's covariance, biases and innovations.
    alignment : Alignment
    fixes : tuple of Fix
        The GPS fixes that reached the filter (for plotting).
    mounting : Mounting or None
    checks : tuple of Check
    """

    ins: Trajectory
    ins_gps: Trajectory | None
    fusion: FusionResult | None
    alignment: alignment.Alignment
    fixes: tuple
    mounting: mounting_mod.Mounting | None = None
    checks: tuple = ()

    @property
    def solutions(self) -> dict:
        return {"ins": self.ins, "ins_gps": self.ins_gps}

    def to_dict(self, step=1, *, arrays=False) -> dict:
        """JSON-ready; ``step`` > 1 keeps every step-th sample of the trajectories. ``arrays``: the solutions'
        columns as the (read-only) arrays themselves, for a caller that encodes them in one pass."""
        sl = slice(None, None, max(1, int(step)))
        fu = self.fusion

        def traj(tr):
            if tr is None:
                return None
            tr = tr.take(sl)
            return {k: getattr(tr, k) for k in ("t", "lat_deg", "lon_deg", "alt_m", "velocity_ned", "rph_deg")} \
                if arrays else tr.to_dict()

        return {
            "solutions": {"ins": traj(self.ins), "ins_gps": traj(self.ins_gps)},
            "uncertainty": None if fu is None else {
                "t": fu.t_sd.tolist(), "sd": fu.sd.tolist(), "state_names": list(STATE_NAMES),
                "rph_sd_deg": fu.rph_sd_deg.tolist(), "gyro_bias": fu.gyro_bias.tolist(),
                "accel_bias": fu.accel_bias.tolist()},
            "alignment": self.alignment.to_dict(),
            "gps": [list(f) for f in self.fixes],
            "mounting": None if self.mounting is None else self.mounting.to_dict(),
            "checks": [c.to_dict() for c in self.checks],
        }


def _butterworth(spec, fs):
    order = int(spec.get("order", 2))
    cutoff = float(spec.get("cutoff_hz", 10.0))
    if not 0 < cutoff < fs / 2:
        raise InputError("denoise.cutoff_hz", f"cut-off {cutoff} Hz must lie between 0 and Nyquist {fs / 2} Hz")
    b, a = sps.butter(order, cutoff, fs=fs)
    if spec.get("zero_phase", False):
        return lambda x: sps.filtfilt(b, a, x, axis=0)
    return lambda x: sps.lfilter(b, a, x, axis=0)


def _validate_imu(imu_t, gyro, accel, rate_hz):
    t = np.asarray(imu_t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("imu.samples", f"need at least 2 IMU samples, got {t.size}")
    if not np.all(np.isfinite(t)):
        k = int(np.argmax(~np.isfinite(t)))
        raise InputError("imu.samples", f"row {k}: time is not a finite number")
    dt = np.diff(t)
    if np.any(dt == 0):
        k = int(np.argmax(dt == 0)) + 1
        raise InputError("imu.samples", f"row {k} repeats time t = {t[k]} s (duplicated sample); remove duplicates")
    if np.any(dt < 0):
        k = int(np.argmax(dt < 0)) + 1
        raise InputError("imu.samples", f"time goes backwards at row {k} (t = {t[k]} s after {t[k - 1]} s); "
                         "sort the samples by time or unwrap the device timer")
    for name, a in (("gyro", gyro), ("accel", accel)):
        a = np.asarray(a, dtype=float)
        if a.shape != (t.size, 3):
            raise InputError("imu.samples", f"{name} must have shape ({t.size}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            k = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise InputError("imu.samples", f"row {k}: {name} value is not a finite number")
    median_dt = float(np.median(dt))
    fs_times = 1.0 / median_dt
    if rate_hz is not None:
        rate_hz = float(rate_hz)
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise InputError("imu.rate_hz", f"rate must be positive, got {rate_hz}")
        if abs(fs_times - rate_hz) > 0.02 * rate_hz:
            raise InputError("imu.rate_hz", f"rate_hz = {rate_hz:g} Hz does not match the sample times (median "
                             f"interval {median_dt:.6g} s = {fs_times:.4g} Hz); give the true rate or fix the times")
    gap = float(dt.max())
    checks = [Check("imu_gaps", gap <= 5 * median_dt,
                    f"largest interval between IMU samples {gap:.4g} s ({gap / median_dt:.1f} x the median)",
                    subject="imu.samples", value=gap, limit=5 * median_dt, severity="warning")]
    return t, fs_times, checks


def _checked_initial(initial):
    """``lat0, lon0, alt0, yaw_given`` (yaw None when not given) of a replay's start; InputErrors name the key."""
    if not isinstance(initial, dict):
        raise InputError("initial", "give the start position: latitude, longitude, altitude and, if known, the initial heading "
                                      "({lat_deg, lon_deg, alt_m, yaw_deg})")
    for key in ("lat_deg", "lon_deg", "alt_m"):
        if key not in initial or initial[key] is None:
            raise InputError(f"initial.{key}", "missing: give the start position (WGS-84, height above the ellipsoid)")
    lat0, lon0, alt0, _, _ = nav.initial_state_checks(initial["lat_deg"], initial["lon_deg"], initial["alt_m"],
                                                      prefix="initial.")
    yaw_given = initial.get("yaw_deg")
    if yaw_given is not None:
        try:
            yaw_given = float(yaw_given)
        except (TypeError, ValueError):
            raise InputError("initial.yaw_deg", "must be a number of degrees from true north") from None
        if not np.isfinite(yaw_given):
            raise InputError("initial.yaw_deg", "must be a finite number of degrees from true north")
    return lat0, lon0, alt0, yaw_given


def _checked_fixes(fixes, t):
    """The valid fixes as :class:`Fix`, each inside the IMU record ``t`` (InputErrors name ``nmea[i]``)."""
    fixes = list(fixes or [])
    if fixes and isinstance(fixes[0], (list, tuple)) and len(fixes[0]) == 2 and isinstance(fixes[0][1], str):
        raise InputError("nmea", "the core takes parsed fixes, not NMEA text: parse the log with "
                         "imulab.devices.nmea.parse_log first (or POST it to the replay service)")
    try:
        fixes = [f if isinstance(f, Fix) else Fix(*f[:7]) for f in fixes]
    except TypeError:
        raise InputError("nmea", "each fix must be (t, lat_deg, lon_deg, alt_m, speed_mps, course_deg, valid)") from None
    for i, f in enumerate(fixes):
        if not (t[0] <= f.t <= t[-1]):
            raise InputError(f"nmea[{i}]", f"fix at t = {f.t:g} s lies outside the IMU record "
                             f"[{t[0]:g}, {t[-1]:g}] s; NMEA receive times must be on the IMU clock")
    fixes = [f for f in fixes if f.valid]
    return fixes


def _checked_static(static_s, t) -> float:
    """The rest period at the start, s: positive, inside the record and long enough to level."""
    try:
        static_s = float(static_s)
    except (TypeError, ValueError):
        raise InputError("static_s", "give the length of the rest period at the start, in seconds") from None
    if not np.isfinite(static_s) or static_s <= 0:
        raise InputError("static_s", f"must be a positive number of seconds, got {static_s}")
    if static_s > t[-1] - t[0]:
        raise InputError("static_s", f"{static_s:g} s is longer than the IMU record ({t[-1] - t[0]:g} s)")
    if static_s < alignment.MIN_LEVEL_S:
        raise InputError("static_s", f"{static_s:g} s is too short: levelling needs at least "
                         f"{alignment.MIN_LEVEL_S:g} s at rest at the start of the record")
    return static_s


def _corrected(gyro, accel, t, st, fs, *, denoise, mounting, lever_arm, checks):
    """The sensor corrections in order: denoise, then mounting (given or estimated from a run), then lever arm.

    Returns the corrected ``gyro``, ``accel`` and the :class:`~imulab.core.mounting.Mounting` removed (or None);
    the mounting's checks are appended to ``checks``.
    """
    if denoise is not None:
        fn = _butterworth(denoise, fs) if isinstance(denoise, dict) else (lambda x: denoise(x, fs))
        if isinstance(denoise, dict) and denoise.get("method", "butterworth") != "butterworth":
            raise InputError("denoise.method", f"unknown method {denoise.get('method')!r} here; pass 'butterworth' "
                             "or a callable f(x, fs) from imulab.core.denoise")
        gyro, accel = np.asarray(fn(gyro), dtype=float), np.asarray(fn(accel), dtype=float)
    mnt = None
    if mounting is not None:
        if isinstance(mounting, mounting_mod.Mounting):
            mnt = mounting
        elif isinstance(mounting, dict) and ("run_start_s" in mounting or "run_end_s" in mounting):
            try:
                t_run = float(mounting["run_start_s"]), float(mounting["run_end_s"])
            except (KeyError, TypeError, ValueError):
                raise InputError("mounting", "to estimate the mounting give the start and end, in s, of a straight "
                                 "accelerating run (run_start_s, run_end_s)") from None
            run = (t >= t_run[0]) & (t <= t_run[1])
            mnt = mounting_mod.estimate_mounting(accel[st], accel[run], run_gyro=gyro[run], fs=fs)
        elif isinstance(mounting, dict):
            mnt = mounting_mod.Mounting(float(mounting.get("roll_deg", 0.0)), float(mounting.get("pitch_deg", 0.0)),
                                        float(mounting.get("yaw_deg", 0.0)))
        else:
            raise InputError("mounting", "give a Mounting, {roll_deg, pitch_deg, yaw_deg} or "
                             "{run_start_s, run_end_s} to estimate it")
        gyro, accel = mounting_mod.remove_mounting(gyro, accel, mnt)
        checks += list(mnt.checks)
    if lever_arm is not None:
        accel = mounting_mod.remove_lever_arm(gyro, accel, fs, lever_arm)
    return gyro, accel, mnt


def _course_alignment(t, gyro, accel, st, fs, fixes, *, lat0, lon0, alt0, speed_threshold, speed_sd,
                      remove_static_gyro_bias):
    """Alignment with the heading from the GPS course: level with yaw 0, integrate the
    attitude until the first fixes above ``speed_threshold``, and set the start heading so that the heading then
    matches their course."""
    al = alignment.align(accel[st], gyro[st], fs, lat_deg=lat0, alt_m=alt0, heading="given", yaw_deg=0.0,
                         estimate_gyro_bias=remove_static_gyro_bias)
    # Provisional attitude run with yaw 0 gives the yaw turned since t0; the course
    # of the first fixes above the threshold then fixes the heading at t0.
    bg = al.gyro_bias if remove_static_gyro_bias else np.zeros(3)
    run = alignment.course_run(fixes, speed_threshold=speed_threshold)
    k_end = int(np.searchsorted(t, run[-1][0] + 1.0)) + 1 if run else t.size
    tp = t[:k_end]
    prov = nav.integrate_at(tp, gyro[:k_end] - bg, accel[:k_end], lat_deg=lat0, lon_deg=lon0, alt_m=alt0,
                            velocity_ned=[0, 0, 0], rph_deg=[al.roll_deg, al.pitch_deg, 0.0])
    yaw_unwrapped = np.rad2deg(np.unwrap(np.deg2rad(prov.rph_deg[:, 2])))
    turned = lambda s: float(np.interp(s, tp, yaw_unwrapped))  # noqa: E731
    hd = alignment.heading_from_course(fixes, speed_threshold=speed_threshold, yaw_turned_deg=turned,
                                       speed_sd=speed_sd)
    yaw0 = transform.wrap_deg(hd.yaw_deg - (turned(hd.t) - turned(t[0])))
    hd = replace(hd, yaw_deg=float(yaw0))
    al = alignment.align(accel[st], gyro[st], fs, lat_deg=lat0, alt_m=alt0, heading="given", yaw_deg=yaw0,
                         estimate_gyro_bias=remove_static_gyro_bias)
    return replace(al, heading=hd)


def replay(imu_t, gyro, accel, fixes, *, initial, static_s, rate_hz=None, denoise=None, mounting=None,
           lever_arm=None, heading="auto", mag=None, declination_deg=0.0, settings=None, gyro_bias_sd=None,
           speed_threshold=3.0, remove_static_gyro_bias=True, fuse=True) -> ReplayResult:
    """Replay a recorded drive: alignment, free INS and INS/GPS on the IMU clock.

    Parameters
    ----------
    imu_t : (n,) array
        IMU sample times, s (the device timer, unwrapped).
    gyro, accel : (n, 3) arrays
        Sensor-frame rate (rad/s) and specific force (m/s^2), calibrated.
    fixes : sequence of Fix (or 7-tuples in its field order)
        GPS input on the IMU clock. NMEA text is parsed first with
        :func:`imulab.devices.nmea.parse_log` (the service does it).
    initial : dict
        ``lat_deg``, ``lon_deg``, ``alt_m`` (height above the ellipsoid) of the
        start, and optionally ``yaw_deg``.
    static_s : float
        Length of the rest period at the start of the record, s.
    rate_hz : float, optional
        Declared IMU rate, checked against the times.
    denoise : callable or dict, optional
        ``f(x (n, 3), fs) -> (n, 3)`` applied to both triads, or
        ``{"method": "butterworth", "order", "cutoff_hz", "zero_phase"}``
        (the study's: order 2, 10 Hz).
    mounting : Mounting, dict or None
        Misalignment to remove: a :class:`~imulab.core.mounting.Mounting`, angles
        ``{"roll_deg", "pitch_deg", "yaw_deg"}``, or
        ``{"run_start_s", "run_end_s"}`` to estimate it (eq. [23]-[25]) from the
        static period and that straight accelerating run.
    lever_arm : (3,) array, optional
        IMU position from the vehicle reference point, body axes, m.
    heading : {"auto", "given", "magnetometer", "gyrocompass", "gps_course"}
        ``"auto"``: ``initial.yaw_deg`` if given, else the magnetometer if
        ``mag`` is given, else gyrocompassing if feasible, else the GPS course.
    mag : (n, 3) array, optional
        Magnetometer samples (sensor frame) aligned with ``imu_t``.
    settings : FilterSettings, optional
    gyro_bias_sd : float, optional
        Residual gyro bias (rad/s) for the gyrocompassing feasibility check.
    speed_threshold : float
        Speed above which the GPS course gives the heading, m/s.
    remove_static_gyro_bias : bool
        Subtract the static period's gyro mean (less Earth rate) from the gyros.
    fuse : bool
        Run the INS/GPS filter; False gives the free INS only (``ins_gps`` and
        ``fusion`` are None), e.g. for the study's raw/denoised variants.

    Returns
    -------
    ReplayResult

    Raises
    ------
    InputError
        Naming the field: ``imu.samples`` (non-monotonic or duplicated times),
        ``imu.rate_hz`` (does not match the times), ``nmea[i]`` (receive time
        outside the IMU span), ``initial.lat_deg`` / ``lon_deg`` / ``alt_m`` (off
        the globe), ``static_s`` (too short for the alignment asked for), ...
    """
    settings = settings or FilterSettings()
    t, fs, checks = _validate_imu(imu_t, gyro, accel, rate_hz)
    gyro = np.array(gyro, dtype=float)
    accel = np.array(accel, dtype=float)
    lat0, lon0, alt0, yaw_given = _checked_initial(initial)

    # GPS input ----------------------------------------------------------------
    fixes = _checked_fixes(fixes, t)

    # Static period -------------------------------------------------------------
    static_s = _checked_static(static_s, t)
    st = t < t[0] + static_s

    # Sensor corrections: denoise -> mounting -> lever arm ------------------------
    gyro, accel, mnt = _corrected(gyro, accel, t, st, fs, denoise=denoise, mounting=mounting,
                                  lever_arm=lever_arm, checks=checks)

    # Alignment -----------------------------------------------------------------
    if heading == "auto":
        if yaw_given is not None:
            heading = "given"
        elif mag is not None:
            heading = "magnetometer"
        else:
            lev = alignment.level(accel[st])
            ok, _ = alignment.gyrocompass_check(gyro[st], fs, lev.roll_deg, lev.pitch_deg, lat_deg=lat0,
                                                gyro_bias_sd=gyro_bias_sd)
            heading = "gyrocompass" if ok.passed else "gps_course"
            checks.append(replace(ok, severity="warning"))
    if heading == "gps_course":
        al = _course_alignment(t, gyro, accel, st, fs, fixes, lat0=lat0, lon0=lon0, alt0=alt0,
                               speed_threshold=speed_threshold, speed_sd=settings.velocity_sd,
                               remove_static_gyro_bias=remove_static_gyro_bias)
    elif heading == "magnetometer":
        if mag is None:
            raise InputError("mag", "heading 'magnetometer' needs magnetometer samples")
        m = np.asarray(mag, dtype=float)
        if mnt is not None:
            m = m @ mnt.mat_bs.T
        al = alignment.align(accel[st], gyro[st], fs, lat_deg=lat0, alt_m=alt0, heading="magnetometer",
                             mag=m[st], declination_deg=declination_deg, estimate_gyro_bias=remove_static_gyro_bias)
    elif heading in ("given", "gyrocompass"):
        al = alignment.align(accel[st], gyro[st], fs, lat_deg=lat0, alt_m=alt0, heading=heading, yaw_deg=yaw_given,
                             gyro_bias_sd=gyro_bias_sd, estimate_gyro_bias=remove_static_gyro_bias)
    else:
        raise InputError("heading", f"unknown heading method {heading!r}; use auto, given, magnetometer, "
                         "gyrocompass or gps_course")
    checks += list(al.checks)
    bg = al.gyro_bias if remove_static_gyro_bias else np.zeros(3)
    rph0 = al.rph_deg

    ins = nav.integrate_at(t, gyro - bg, accel, lat_deg=lat0, lon_deg=lon0, alt_m=alt0, velocity_ned=[0, 0, 0],
                           rph_deg=rph0)
    hsd = al.heading.sd_deg if al.heading.sd_deg is not None else settings.init_heading_sd_deg
    fs_settings = replace(settings, init_heading_sd_deg=float(max(hsd, 0.5)),
                          init_level_sd_deg=float(max(al.levelling.roll_sd_deg, al.levelling.pitch_sd_deg,
                                                      settings.init_level_sd_deg)))
    if remove_static_gyro_bias:
        # The static mean leaves the noise of the mean (its standard error) as the
        # initial bias uncertainty; the in-run drift is the filter's bias walk.
        se = float(np.max(gyro[st].std(axis=0, ddof=1)) / np.sqrt(max(int(st.sum()), 2)))
        fs_settings = replace(fs_settings, gyro_bias_sd=min(fs_settings.gyro_bias_sd, max(se, 1e-8)))
    if not fuse:
        return ReplayResult(ins, None, None, al, tuple(fixes), mnt, tuple(checks))
    fused = run_filter(t, gyro, accel, fixes, lat_deg=lat0, lon_deg=lon0, alt_m=alt0, rph_deg=rph0,
                       gyro_bias=bg, settings=fs_settings, zero_velocity_until=t[0] + static_s)
    checks += list(fused.checks)
    return ReplayResult(ins, fused.trajectory, fused, al, tuple(fixes), mnt, tuple(checks))

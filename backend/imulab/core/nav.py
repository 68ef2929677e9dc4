"""Strapdown inertial navigation on the WGS-84 ellipsoid in local NED.

The mechanization follows Savage's two-speed structure as python-ins does
(P. G. Savage, "Strapdown Inertial Navigation Integration Algorithm Design",
Parts 1-2, JGCD 21(1-2), 1998; Groves, "Principles of GNSS, Inertial, and
Multisensor Integrated Navigation Systems", 2nd ed., ch. 5):

* Rate samples are turned into attitude and velocity increments over each
  sample interval from the cubic through the samples k-1, k, k+1, k+2 (see
  :func:`_increments`): the plain integrals, the coning term
  ``1/2 int alpha x w dt`` and the rotation/sculling term ``int alpha x f dt``
  done exactly for that cubic. For a linear rate (``w = a + b t / dt``) they
  reduce to Savage's two-sample forms that python-ins uses,
  ``theta = (a + b/2) dt + (a x b) dt^2 / 12`` and
  ``dv = (f + df/2) dt + (a x df + f x b) dt^2 / 12 + (theta x dv) / 2``;
  the cubic's truncation is O(dt^4) where the line's is O(dt^2).

* Velocity: ``v+ = v + C dv - 0.5 (w_in x C dv) dt - (2 w_ie + w_en) x v dt + g dt``
  with the Coriolis and transport terms at the mid-step velocity (predictor-corrector),
  normal gravity (Somigliana + free-air, :func:`imulab.core.earth.gravity`)
  at the mid-step height.
* Position: trapezoidal rule on the mid-step velocity, radii of curvature
  (:func:`imulab.core.earth.principal_radii`) at the mid-step latitude.
* Attitude: ``C+ = exp(-(w_ie + w_en) dt) C exp(theta)`` (Rodrigues), the Earth
  and transport rates taken at the mid-step.

The loop is compiled with numba (``cache=True``) and sits behind plain Python
functions. Per batch of 256 steps (:func:`_integrate_kernel`): the increments
of every step (independent of the state) vectorized over steps
(:func:`_increments_block`), then the serial navigation update on scalars
(:func:`_nav_block`, the state in registers), then the attitude angles
vectorized (:func:`_rph_block`). The increments use no fastmath (it would let
LLVM reassociate their sums); the navigation update (:func:`_nav_block`,
:func:`_mechanize`) only ``fastmath={"contract"}``: a product and a sum may be
fused into one multiply-add, rounded once (each such result within an ulp of
the two rounded operations; no reassociation, no other flag); against the
separate operations it moved the 300 s drive of ``bench/nav.py`` by 1e-7 m in
height (the vertical channel amplifies any rounding), 1e-9 m/s and 2e-12 deg,
the horizontal error unchanged to 1e-6 mm, for ~4 % fewer CPU seconds. Position
and velocity are bit for bit those of the step-by-step loop, the angles within a few ulp. The
mid-step radii come from Taylor series off the step's chain of dependent
operations (:func:`_mid_earth`, exact to the closed forms' rounding). Output convention: row k of every array is the state at
``t = k / fs`` for k = 0..n-1; row 0 is the initial state and row k+1 is
reached by integrating samples k and k+1. So n samples give n states, and the
last sample is used only through the interval that ends on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import earth, transform
from .errors import InputError

__all__ = ["Trajectory", "integrate", "integrate_at", "initial_state_checks", "warm_up"]

_A = earth.A
_E2 = earth.E2
_RATE = earth.RATE
_GE = earth.GE
_K = earth.SOMIGLIANA_K
_FREE_AIR = 2.0 * (1.0 + earth.F + earth.GRAVITY_M) / earth.A
_FREE_AIR_LAT = 4.0 * earth.F / earth.A
_H2 = 3.0 / earth.A**2


@dataclass(frozen=True)
class Trajectory:
    """A navigation solution sampled at times ``t``.

    Attributes
    ----------
    t : (n,) ndarray
        Time, s.
    lat_deg, lon_deg : (n,) ndarray
        Geodetic WGS-84 latitude and longitude, degrees.
    alt_m : (n,) ndarray
        Height above the WGS-84 ellipsoid, m.
    velocity_ned : (n, 3) ndarray
        Velocity over the Earth in NED, m/s.
    rph_deg : (n, 3) ndarray
        Roll, pitch, yaw (Z-Y-X), degrees; yaw in (-180, 180].
    """

    t: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    velocity_ned: np.ndarray
    rph_deg: np.ndarray

    def __post_init__(self):
        for name in ("t", "lat_deg", "lon_deg", "alt_m", "velocity_ned", "rph_deg"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def _own(cls, t, lat_deg, lon_deg, alt_m, velocity_ned, rph_deg) -> "Trajectory":
        """Wrap freshly computed float arrays without the defensive copies (made read-only)."""
        obj = object.__new__(cls)
        for name, a in zip(("t", "lat_deg", "lon_deg", "alt_m", "velocity_ned", "rph_deg"),
                           (t, lat_deg, lon_deg, alt_m, velocity_ned, rph_deg)):
            a.setflags(write=False)
            object.__setattr__(obj, name, a)
        return obj

    def __len__(self) -> int:
        return len(self.t)

    def take(self, index) -> "Trajectory":
        """The trajectory at the given indices or slice (e.g. for decimation)."""
        return Trajectory(self.t[index], self.lat_deg[index], self.lon_deg[index], self.alt_m[index],
                          self.velocity_ned[index], self.rph_deg[index])

    def to_dict(self) -> dict:
        """JSON-ready plain lists."""
        return {
            "t": self.t.tolist(),
            "lat_deg": self.lat_deg.tolist(),
            "lon_deg": self.lon_deg.tolist(),
            "alt_m": self.alt_m.tolist(),
            "velocity_ned": self.velocity_ned.tolist(),
            "rph_deg": self.rph_deg.tolist(),
        }


# ---------------------------------------------------------------------------
# Compiled kernel
# ---------------------------------------------------------------------------

@numba.njit(cache=True)
def _gravity(sin2, h):
    g0 = _GE * (1.0 + _K * sin2) / np.sqrt(1.0 - _E2 * sin2)
    return g0 * (1.0 - (_FREE_AIR - _FREE_AIR_LAT * sin2) * h + _H2 * h * h)


@numba.njit(cache=True)
def _rotvec_mat(x, y, z, m):
    """Rodrigues: m = exp([r x]) for r = (x, y, z)."""
    m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2] = _rotvec(x, y, z)


@numba.njit(cache=True, nogil=True, inline="always")
def _rotvec(x, y, z):
    """Rodrigues: the elements (row by row) of exp([r x]) for r = (x, y, z)."""
    n2 = x * x + y * y + z * z
    # Below |r| = 0.01 rad the series' first omitted terms are n2^3 / 720 < 2e-15.
    if n2 > 1e-4:
        n = np.sqrt(n2)
        c = np.cos(n)
        k1 = np.sin(n) / n
        k2 = (1.0 - c) / n2
    else:
        # Products by the reciprocals, not divisions: without fastmath LLVM keeps
        # each division (~15x a product; the two rotations of a step had eight).
        # They differ from the quotients by at most an ulp of a term below 1e-4.
        n4 = n2 * n2
        c = 1.0 - 0.5 * n2 + (1.0 / 24.0) * n4
        k1 = 1.0 - (1.0 / 6.0) * n2 + (1.0 / 120.0) * n4
        k2 = 0.5 - (1.0 / 24.0) * n2 + (1.0 / 720.0) * n4
    return (k2 * x * x + c, k2 * x * y - k1 * z, k2 * x * z + k1 * y,
            k2 * y * x + k1 * z, k2 * y * y + c, k2 * y * z - k1 * x,
            k2 * z * x - k1 * y, k2 * z * y + k1 * x, k2 * z * z + c)


# Coning weights (j - i) / ((i+1)(j+1)(i+j+2)) of P_i x P_j, row i, columns j = 1, 2, 3.
_CON = np.array([[1.0 / 6.0, 1.0 / 6.0, 3.0 / 20.0], [0.0, 1.0 / 30.0, 1.0 / 24.0], [0.0, 0.0, 1.0 / 84.0]])
# Rotation/sculling weights 1 / ((i+1)(i+j+2)) of P_i x Q_j.
_SCU = np.array([[1.0 / ((i + 1.0) * (i + j + 2.0)) for j in range(4)] for i in range(4)])


@numba.njit(cache=True, nogil=True, inline="always")
def _cubic(ya, y0, y1, yb, ua, ub, i1a, iab, i1b, iua, iub):
    """Monomial coefficients (p0, p1, p2, p3) of the cubic through
    (ua, ya), (0, y0), (1, y1), (ub, yb) (Newton divided differences);
    i1a = 1/(ua-1), iab = 1/(ub-ua), i1b = 1/(ub-1), iua = 1/ua, iub = 1/ub."""
    d1 = y1 - y0
    f12 = (ya - y1) * i1a
    d2 = (f12 - d1) * iua
    f23 = (yb - ya) * iab
    f123 = (f23 - f12) * i1b
    d3 = (f123 - d2) * iub
    return y0, d1 - d2 + ua * d3, d2 - (1.0 + ua) * d3, d3


@numba.njit(cache=True, nogil=True, inline="always")
def _theta_dv(p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z, p3x, p3y, p3z,
              q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z, h):
    """(theta, dv) of one step from the cubics ``w(s) = sum_i p_i s^i``, ``f(s) = sum_j q_j s^j``.

    The closed forms of :func:`_increments`, written out on scalars so that
    they stay in registers and the loop over steps of :func:`_increments_block`
    vectorizes (weights ``_CON`` and ``_SCU``; the zero weights are left out).
    """
    h2 = h * h
    # Multiplications by the constants' reciprocals: without fastmath LLVM keeps
    # every division (~15x the cost of a product).
    third = 1.0 / 3.0
    # alpha, upsilon
    ax = h * (p0x + 0.5 * p1x + third * p2x + 0.25 * p3x)
    ay = h * (p0y + 0.5 * p1y + third * p2y + 0.25 * p3y)
    az = h * (p0z + 0.5 * p1z + third * p2z + 0.25 * p3z)
    ux = h * (q0x + 0.5 * q1x + third * q2x + 0.25 * q3x)
    uy = h * (q0y + 0.5 * q1y + third * q2y + 0.25 * q3y)
    uz = h * (q0z + 0.5 * q1z + third * q2z + 0.25 * q3z)
    # coning: P0 x (P1/6 + P2/6 + 3 P3/20) + P1 x (P2/30 + P3/24) + P2 x P3/84
    vx = (1.0 / 6.0) * p1x + (1.0 / 6.0) * p2x + (3.0 / 20.0) * p3x
    vy = (1.0 / 6.0) * p1y + (1.0 / 6.0) * p2y + (3.0 / 20.0) * p3y
    vz = (1.0 / 6.0) * p1z + (1.0 / 6.0) * p2z + (3.0 / 20.0) * p3z
    cx = p0y * vz - p0z * vy
    cy = p0z * vx - p0x * vz
    cz = p0x * vy - p0y * vx
    vx = (1.0 / 30.0) * p2x + (1.0 / 24.0) * p3x
    vy = (1.0 / 30.0) * p2y + (1.0 / 24.0) * p3y
    vz = (1.0 / 30.0) * p2z + (1.0 / 24.0) * p3z
    cx += p1y * vz - p1z * vy
    cy += p1z * vx - p1x * vz
    cz += p1x * vy - p1y * vx
    vx = (1.0 / 84.0) * p3x
    vy = (1.0 / 84.0) * p3y
    vz = (1.0 / 84.0) * p3z
    cx += p2y * vz - p2z * vy
    cy += p2z * vx - p2x * vz
    cz += p2x * vy - p2y * vx
    thx = ax + 0.5 * h2 * cx
    thy = ay + 0.5 * h2 * cy
    thz = az + 0.5 * h2 * cz
    # rotation + sculling: sum_i P_i x R_i, R_i = sum_j Q_j / ((i+1)(i+j+2))
    sx, sy, sz = _cross_r(p0x, p0y, p0z, q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z,
                          1.0 / 2.0, 1.0 / 3.0, 1.0 / 4.0, 1.0 / 5.0)
    tx, ty, tz = _cross_r(p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z,
                          1.0 / 6.0, 1.0 / 8.0, 1.0 / 10.0, 1.0 / 12.0)
    sx, sy, sz = sx + tx, sy + ty, sz + tz
    tx, ty, tz = _cross_r(p2x, p2y, p2z, q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z,
                          1.0 / 12.0, 1.0 / 15.0, 1.0 / 18.0, 1.0 / 21.0)
    sx, sy, sz = sx + tx, sy + ty, sz + tz
    tx, ty, tz = _cross_r(p3x, p3y, p3z, q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z,
                          1.0 / 20.0, 1.0 / 24.0, 1.0 / 28.0, 1.0 / 32.0)
    sx, sy, sz = sx + tx, sy + ty, sz + tz
    # second-order rotation: theta x (theta x upsilon) / 6
    tx = thy * uz - thz * uy
    ty = thz * ux - thx * uz
    tz = thx * uy - thy * ux
    s6 = 1.0 / 6.0
    return (thx, thy, thz,
            ux + h2 * sx + (thy * tz - thz * ty) * s6,
            uy + h2 * sy + (thz * tx - thx * tz) * s6,
            uz + h2 * sz + (thx * ty - thy * tx) * s6)


@numba.njit(cache=True, nogil=True, inline="always")
def _cross_r(px, py, pz, q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z, w0, w1, w2, w3):
    """p x (w0 q0 + w1 q1 + w2 q2 + w3 q3): one row of the sculling sum."""
    rx = w0 * q0x + w1 * q1x + w2 * q2x + w3 * q3x
    ry = w0 * q0y + w1 * q1y + w2 * q2y + w3 * q3y
    rz = w0 * q0z + w1 * q1z + w2 * q2z + w3 * q3z
    return py * rz - pz * ry, pz * rx - px * rz, px * ry - py * rx


@numba.njit(cache=True, nogil=True, inline="always")
def _cubic_row(w, r, j, ua, ub, i1a, iab, i1b, iua, iub):
    """:func:`_cubic` through the samples j, j+1, j+2, j+3 of row r of the work buffer
    (nodes ua, 0, 1, ub)."""
    o = r * _ROW + j
    return _cubic(w[o], w[o + 1], w[o + 2], w[o + 3], ua, ub, i1a, iab, i1b, iua, iub)


@numba.njit(cache=True, nogil=True, inline="always")
def _window_row(w, j, h, ua, ub, i1a, iab, i1b, iua, iub):
    """(theta, dv) of the step between samples j+1 and j+2 of the work buffer's rows 0-5."""
    p0x, p1x, p2x, p3x = _cubic_row(w, 0, j, ua, ub, i1a, iab, i1b, iua, iub)
    p0y, p1y, p2y, p3y = _cubic_row(w, 1, j, ua, ub, i1a, iab, i1b, iua, iub)
    p0z, p1z, p2z, p3z = _cubic_row(w, 2, j, ua, ub, i1a, iab, i1b, iua, iub)
    q0x, q1x, q2x, q3x = _cubic_row(w, 3, j, ua, ub, i1a, iab, i1b, iua, iub)
    q0y, q1y, q2y, q3y = _cubic_row(w, 4, j, ua, ub, i1a, iab, i1b, iua, iub)
    q0z, q1z, q2z, q3z = _cubic_row(w, 5, j, ua, ub, i1a, iab, i1b, iua, iub)
    return _theta_dv(p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z, p3x, p3y, p3z,
                     q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z, h)


@numba.njit(cache=True, nogil=True, inline="always")
def _window(gx, gy, gz, fx, fy, fz, ja, k, kb, jb, h, ua, ub, i1a, iab, i1b, iua, iub):
    """(theta, dv) of one step from the cubics through the samples at indices ja, k, kb, jb
    of the six channels (node ratios and reciprocals as :func:`_cubic`)."""
    p0x, p1x, p2x, p3x = _cubic(gx[ja], gx[k], gx[kb], gx[jb], ua, ub, i1a, iab, i1b, iua, iub)
    p0y, p1y, p2y, p3y = _cubic(gy[ja], gy[k], gy[kb], gy[jb], ua, ub, i1a, iab, i1b, iua, iub)
    p0z, p1z, p2z, p3z = _cubic(gz[ja], gz[k], gz[kb], gz[jb], ua, ub, i1a, iab, i1b, iua, iub)
    q0x, q1x, q2x, q3x = _cubic(fx[ja], fx[k], fx[kb], fx[jb], ua, ub, i1a, iab, i1b, iua, iub)
    q0y, q1y, q2y, q3y = _cubic(fy[ja], fy[k], fy[kb], fy[jb], ua, ub, i1a, iab, i1b, iua, iub)
    q0z, q1z, q2z, q3z = _cubic(fz[ja], fz[k], fz[kb], fz[jb], ua, ub, i1a, iab, i1b, iua, iub)
    return _theta_dv(p0x, p0y, p0z, p1x, p1y, p1z, p2x, p2y, p2z, p3x, p3y, p3z,
                     q0x, q0y, q0z, q1x, q1y, q1z, q2x, q2y, q2z, q3x, q3y, q3z, h)


@numba.njit(cache=True, nogil=True)
def _increments(gyro, accel, dt, k, out):
    """Body increments of step k -> k+1 from rate samples; out = (theta, dv).

    The rate w and the specific force f are interpolated by the cubic through
    the samples k-1, k, k+1, k+2 (k, ..., k+3 on the first step and k-2, ...,
    k+1 on the last; the line through k, k+1 when there are fewer than four
    samples), ``w(s) = sum_i P_i s^i`` with ``s = (t - t_k) / h``. The cubic's
    local error is O(h^4 w''''), against O(h^2 w'') for the line. Then, in
    closed form for these polynomials (the attitude and velocity increment
    integrals of Savage 1998, Part 1, done exactly instead of by his
    two-sample approximation, to which they reduce for a linear rate; the
    coning term is Bortz's rotation-vector equation to second order):

    * ``alpha = int w dt``, ``upsilon = int f dt`` (the plain increments);
    * coning (Bortz, to second order): ``theta = alpha + 1/2 int alpha x w dt``
      ``= alpha + h^2/2 sum_{i<j} (P_i x P_j) (j-i) / ((i+1)(j+1)(i+j+2))``;
    * rotation and sculling: ``dv = upsilon + int alpha x f dt + 1/6 theta x (theta x upsilon)``,
      ``int alpha x f dt = h^2 sum_{i,j} (P_i x Q_j) / ((i+1)(i+j+2))``; the
      last term is the second-order rotation of the velocity increment (exact
      for constant rates to third order).

    For a linear rate these reduce to python-ins' and Savage's two-sample
    formulas: ``theta = (a + b/2) h + (a x b) h^2 / 12`` and
    ``dv = upsilon + (a x f/2 + a x df/3 + b x f/6 + b x df/8) h^2``.
    The interior steps of a run go through :func:`_increments_block` (the same
    arithmetic, vectorized over steps).
    """
    n = gyro.shape[0]
    h = dt[k]
    if n < 4:
        r = _theta_dv(gyro[k, 0], gyro[k, 1], gyro[k, 2], gyro[k + 1, 0] - gyro[k, 0],
                      gyro[k + 1, 1] - gyro[k, 1], gyro[k + 1, 2] - gyro[k, 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                      accel[k, 0], accel[k, 1], accel[k, 2], accel[k + 1, 0] - accel[k, 0],
                      accel[k + 1, 1] - accel[k, 1], accel[k + 1, 2] - accel[k, 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h)
    else:
        if k == 0:
            ja, jb = 2, 3
            ua = (dt[0] + dt[1]) / h
            ub = ua + dt[2] / h
        elif k == n - 2:
            ja, jb = k - 1, k - 2
            ua = -dt[k - 1] / h
            ub = ua - dt[k - 2] / h
        else:
            ja, jb = k - 1, k + 2
            ua = -dt[k - 1] / h
            ub = 1.0 + dt[k + 1] / h
        r = _window(gyro[:, 0], gyro[:, 1], gyro[:, 2], accel[:, 0], accel[:, 1], accel[:, 2], ja, k, k + 1, jb,
                    h, ua, ub, 1.0 / (ua - 1.0), 1.0 / (ub - ua), 1.0 / (ub - 1.0),
                    1.0 / ua, 1.0 / ub)
    for i in range(6):
        out[i] = r[i]


# Steps per batch of increments, and the layout of the batch's work buffer: one
# flat float64 array, row r at [r * _ROW, (r + 1) * _ROW), rows 0-5 the samples
# k0 - 1 ... of the six channels, row 6 the step lengths, rows 7-12 the
# increments (theta, dv) of steps k0 ..., rows 13-17 attitude elements (all in
# L1 with _BLOCK = 256).
_BLOCK = 256
_ROW = _BLOCK + 4
_W_DT = 6 * _ROW
_W_OUT = 7 * _ROW
_W_C = 13 * _ROW  # rows 13-17: c00, c10, c20, c21, c22 of the states reached (for _rph_block)
_W_RPH = 18 * _ROW  # rows 18-20: roll, pitch, yaw (deg)
_W_ROWS = 21


@numba.njit(cache=True, nogil=True, inline="always")
def _put6(w, o, r):
    """w[o + i * _ROW] = r[i], i = 0..5 (one column of the increments rows)."""
    w[o] = r[0]
    w[o + _ROW] = r[1]
    w[o + 2 * _ROW] = r[2]
    w[o + 3 * _ROW] = r[3]
    w[o + 4 * _ROW] = r[4]
    w[o + 5 * _ROW] = r[5]


# error_model='numpy': a float division has no zero test (which would stop the
# vectorizer); nothing here divides by zero.
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _increments_block(gyro, accel, dt, k0, uniform, w):
    """:func:`_increments` of the interior steps k0 ... k0 + _BLOCK - 1 into rows 7-12 of w.

    The samples are copied into the structure-of-arrays buffer ``w`` (see
    ``_ROW``); steps past the last interior one are computed on zero padding
    and ignored. One base pointer, constant row offsets and a constant trip
    count let LLVM prove that the stores do not overlap the loads, so the
    loop over steps vectorizes without runtime checks (AVX2: four steps per
    instruction) and without fastmath: the arithmetic and its rounding are
    those of :func:`_increments`. ``uniform``: every dt equal, and the cubic's
    node ratios are the constants ua = -1, ub = 2; otherwise
    ``ua = -dt[k-1] / h``, ``ub = 1 + dt[k+1] / h`` and their reciprocals,
    which for equal dt are exactly these constants (the same bits either way).
    """
    n = gyro.shape[0]
    m = min(_ROW, n - (k0 - 1))
    for j in range(m):
        for i in range(3):
            w[i * _ROW + j] = gyro[k0 - 1 + j, i]
            w[(i + 3) * _ROW + j] = accel[k0 - 1 + j, i]
    for j in range(m - 1):
        w[_W_DT + j] = dt[k0 - 1 + j]
    for j in range(m, _ROW):
        for i in range(6):
            w[i * _ROW + j] = 0.0
    for j in range(m - 1, _ROW):
        w[_W_DT + j] = 1.0
    if uniform:
        h = dt[0]
        for j in range(_BLOCK):
            r = _window_row(w, j, h, -1.0, 2.0, -0.5, 1.0 / 3.0, 1.0, -1.0, 0.5)
            _put6(w, _W_OUT + j, r)
    else:
        for j in range(_BLOCK):
            h = w[_W_DT + j + 1]
            ua = -w[_W_DT + j] / h
            ub = 1.0 + w[_W_DT + j + 2] / h
            r = _window_row(w, j, h, ua, ub, 1.0 / (ua - 1.0), 1.0 / (ub - ua), 1.0 / (ub - 1.0), 1.0 / ua, 1.0 / ub)
            _put6(w, _W_OUT + j, r)


@numba.njit(cache=True, nogil=True, inline="always")
def _mid_earth(sl, cl, s2, isx, i_re, i_rn, tl, icl, d, dh):
    """(1 / R_E, 1 / R_N, 1 / cos lat) at (lat + d, h + dh) from their values at (lat, h).

    ``R_E = a isx + h`` and ``R_N = a (1 - e2) isx^3 + h`` with
    ``isx = (1 - e2 sin^2 lat)^(-1/2)`` (Groves eqs. 2.105-2.106) have the
    derivatives ``R_E' = a e2 s c isx^3``,
    ``R_E'' = a e2 isx^3 ((c^2 - s^2) + 3 e2 s^2 c^2 isx^2)``,
    ``R_N' = 3 a (1 - e2) e2 s c isx^5``,
    ``R_N'' = 3 a (1 - e2) e2 isx^5 ((c^2 - s^2) + 5 e2 s^2 c^2 isx^2)``;
    with ``z = (R' d + R'' d^2 / 2 + dh) / R``, ``1 / (R + dR) = (1 / R)(1 - z + z^2)``,
    and ``sec(lat + d) = sec lat (1 + t d + (1/2 + t^2) d^2 + t (5/6 + t^2) d^3)``,
    ``t = tan lat``. Half a step moves lat by |d| < 1e-6 rad and h by < 0.1 m
    (|z| < 1e-8): the terms left out (the third derivative of R times d^3 / 6R,
    z^3, and t^4 d^4 up to 89.5 deg) are below 1e-20, far under the rounding
    of the exact formulas (2^-53).
    """
    isx2 = isx * isx
    isx3 = isx2 * isx
    e2sc = _E2 * sl * cl
    c2s2 = cl * cl - s2
    q = 3.0 * _E2 * s2 * cl * cl * isx2
    re1 = _A * e2sc * isx3
    re2 = _A * _E2 * isx3 * (c2s2 + q)
    rn1 = 3.0 * _A * (1.0 - _E2) * e2sc * isx3 * isx2
    rn2 = 3.0 * _A * (1.0 - _E2) * _E2 * isx3 * isx2 * (c2s2 + (5.0 / 3.0) * q)
    ze = (d * (re1 + 0.5 * re2 * d) + dh) * i_re
    zn = (d * (rn1 + 0.5 * rn2 * d) + dh) * i_rn
    t2 = tl * tl
    sec = d * (tl + d * ((0.5 + t2) + d * tl * ((5.0 / 6.0) + t2)))
    return i_re - i_re * (ze * (1.0 - ze)), i_rn - i_rn * (zn * (1.0 - zn)), icl + icl * sec


# contract only: see the module docstring (the same flag as _nav_block, so the two agree bit for bit)
@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _mechanize(pos, vel, c, thx, thy, thz, dvx, dvy, dvz, dt, sc, tmp_a, tmp_b, tmp_c):
    """Navigation update from the body increments of one step, in place.

    pos = (lat rad, lon rad, h m), vel = NED (m/s), c = mat_nb (3, 3);
    (thx, thy, thz) the rotation vector and (dvx, dvy, dvz) the velocity
    increment of the step in the body frame at its start. ``sc`` holds
    (sin lat, cos lat) of pos on entry and is advanced with it (no sin/cos
    per step). tmp_a/b/c: unused (kept for the callers' signature). The
    arithmetic is :func:`_nav_update`'s.
    """
    r = _nav_update(pos[0], pos[1], pos[2], sc[0], sc[1], vel[0], vel[1], vel[2],
                    c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2],
                    thx, thy, thz, dvx, dvy, dvz, dt)
    pos[0], pos[1], pos[2], sc[0], sc[1], vel[0], vel[1], vel[2] = r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]
    c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2] = r[8:17]


@numba.njit(cache=True, nogil=True, inline="always")
def _mat3(a00, a01, a02, a10, a11, a12, a20, a21, a22, b00, b01, b02, b10, b11, b12, b20, b21, b22):
    """The elements (row by row) of the product A B of two 3 x 3 matrices given row by row."""
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


@numba.njit(cache=True, nogil=True, inline="always")
def _nav_update(lat, lon, h, sl, cl, vn, ve, vd, c00, c01, c02, c10, c11, c12, c20, c21, c22,
                thx, thy, thz, dvx, dvy, dvz, dt):
    """Navigation update from the body increments of one step, on scalars.

    (lat rad, lon rad, h m), (sin lat, cos lat), NED velocity (m/s) and
    mat_nb (row by row) in; the same 17 values of the state after the step
    out. (thx, thy, thz) is the rotation vector and (dvx, dvy, dvz) the
    velocity increment of the step in the body frame at its start. The state
    travels in registers: written to arrays, every store had to be reloaded
    (the arrays might alias).

    Velocity: predictor-corrector, the Coriolis, transport and gravity terms
    taken at the mid-step state (second order in dt, where a start-of-step
    evaluation is first order).
    """
    s2 = sl * sl
    # One square root and a few reciprocals per evaluation point: divisions
    # dominate the cost of this update otherwise.
    isx = 1.0 / np.sqrt(1.0 - _E2 * s2)
    i_re = 1.0 / (_A * isx + h)
    i_rn = 1.0 / (_A * (1.0 - _E2) * isx * isx * isx + h)
    icl = 1.0 / cl
    tl = sl * icl
    knorm = 1.5 - 0.5 * (sl * sl + cl * cl)  # pulls (sin, cos) back onto the unit circle, first order
    om1 = _RATE * cl
    om3 = -_RATE * sl

    dn0 = c00 * dvx + c01 * dvy + c02 * dvz
    dn1 = c10 * dvx + c11 * dvy + c12 * dvz
    dn2 = c20 * dvx + c21 * dvy + c22 * dvz
    # normal gravity (Somigliana + free air, as _gravity) at the mid-step height
    hg = h - 0.5 * vd * dt
    g = _GE * (1.0 + _K * s2) * isx * (1.0 - (_FREE_AIR - _FREE_AIR_LAT * s2) * hg + _H2 * hg * hg)
    # predictor: start-of-step rates
    r1 = ve * i_re
    r2 = -vn * i_rn
    r3 = -r1 * tl
    chi1, chi2, chi3 = om1 + r1, r2, om3 + r3
    a1, a2, a3 = chi1 + om1, chi2, chi3 + om3  # 2 w_ie + w_en
    vn1 = vn + dn0 + (-(a2 * vd - a3 * ve) - 0.5 * (chi2 * dn2 - chi3 * dn1)) * dt
    ve1 = ve + dn1 + (-(a3 * vn - a1 * vd) - 0.5 * (chi3 * dn0 - chi1 * dn2)) * dt
    vd1 = vd + dn2 + (-(a1 * ve - a2 * vn) - 0.5 * (chi1 * dn1 - chi2 * dn0) + g) * dt
    # corrector: the same terms at the predicted mid-step velocity
    vnm = 0.5 * (vn + vn1)
    vem = 0.5 * (ve + ve1)
    vdm = 0.5 * (vd + vd1)
    r1 = vem * i_re
    r2 = -vnm * i_rn
    r3 = -r1 * tl
    chi1, chi2, chi3 = om1 + r1, r2, om3 + r3
    a1, a2, a3 = chi1 + om1, chi2, chi3 + om3
    vn1 = vn + dn0 + (-(a2 * vdm - a3 * vem) - 0.5 * (chi2 * dn2 - chi3 * dn1)) * dt
    ve1 = ve + dn1 + (-(a3 * vnm - a1 * vdm) - 0.5 * (chi3 * dn0 - chi1 * dn2)) * dt
    vd1 = vd + dn2 + (-(a1 * vem - a2 * vnm) - 0.5 * (chi1 * dn1 - chi2 * dn0) + g) * dt

    # Position: trapezoid, radii and transport rate at the mid-step.
    vnm = 0.5 * (vn + vn1)
    vem = 0.5 * (ve + ve1)
    vdm = 0.5 * (vd + vd1)
    h_m = h - 0.5 * vdm * dt
    # sin/cos of the mid-step latitude from the step's (< 1e-5 rad) change, to
    # second order: the omitted d^3 / 6 is below 1e-16.
    d = 0.5 * vnm * i_rn * dt
    hd2 = 0.5 * d * d
    slm = sl * (1.0 - hd2) + cl * d
    clm = cl * (1.0 - hd2) - sl * d
    # The mid-step radii and secant by Taylor series in d from the start of the
    # step instead of a square root and three divisions on the step's critical
    # path (see _mid_earth: what the series leave out is below 1e-20).
    i_rem, i_rnm, iclm = _mid_earth(sl, cl, s2, isx, i_re, i_rn, tl, icl, d, h_m - h)
    dlat = vnm * i_rnm * dt
    # sin/cos of the new latitude by the same rotation (|dlat| < 1e-5 rad), then
    # pulled back onto the unit circle to first order so round-off cannot build up.
    # The factor is taken from the step's input (the rotation keeps the norm to
    # dlat^4 / 8): it is ready early, off the step's chain of dependent operations.
    hd2 = 0.5 * dlat * dlat
    s_new = sl * (1.0 - hd2) + cl * dlat
    c_new = cl * (1.0 - hd2) - sl * dlat

    # Attitude: body rotation then navigation-frame rotation at the mid-step.
    c1 = _RATE * clm + vem * i_rem
    c2 = -vnm * i_rnm
    c3 = -_RATE * slm - vem * slm * iclm * i_rem
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = _rotvec(thx, thy, thz)
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = _rotvec(-c1 * dt, -c2 * dt, -c3 * dt)
    t00, t01, t02, t10, t11, t12, t20, t21, t22 = _mat3(c00, c01, c02, c10, c11, c12, c20, c21, c22,
                                                        a00, a01, a02, a10, a11, a12, a20, a21, a22)
    return ((lat + dlat, lon + vem * i_rem * iclm * dt, h - vdm * dt, s_new * knorm, c_new * knorm, vn1, ve1, vd1)
            + _mat3(b00, b01, b02, b10, b11, b12, b20, b21, b22, t00, t01, t02, t10, t11, t12, t20, t21, t22))
@numba.njit(cache=True, nogil=True)
def _step(pos, vel, c, w0, w1, f0, f1, dt, tmp_a, tmp_b, tmp_c):
    """One strapdown step from sample k to k+1, in place (the two-sample form).

    pos = (lat rad, lon rad, h m), vel = NED (m/s), c = mat_nb (3, 3).
    w0, w1 / f0, f1: rate (rad/s) and specific force (m/s^2) at both ends of
    the interval (a linear model between them: Savage's two-sample coning and
    sculling, the dt^2 / 12 terms). tmp_a/b/c: (3, 3) scratch arrays. Used by
    the filter, which corrects the state between steps; :func:`integrate`
    uses the cubic increments of :func:`_increments`.
    """
    ax, ay, az = w0[0], w0[1], w0[2]
    bx, by, bz = w1[0] - ax, w1[1] - ay, w1[2] - az
    fx, fy, fz = f0[0], f0[1], f0[2]
    dfx, dfy, dfz = f1[0] - fx, f1[1] - fy, f1[2] - fz
    d12 = dt * dt / 12.0
    gx, gy, gz = (ax + 0.5 * bx) * dt, (ay + 0.5 * by) * dt, (az + 0.5 * bz) * dt
    ux, uy, uz = (fx + 0.5 * dfx) * dt, (fy + 0.5 * dfy) * dt, (fz + 0.5 * dfz) * dt
    thx = gx + (ay * bz - az * by) * d12
    thy = gy + (az * bx - ax * bz) * d12
    thz = gz + (ax * by - ay * bx) * d12
    dvx = ux + ((ay * dfz - az * dfy) + (fy * bz - fz * by)) * d12 + 0.5 * (gy * uz - gz * uy)
    dvy = uy + ((az * dfx - ax * dfz) + (fz * bx - fx * bz)) * d12 + 0.5 * (gz * ux - gx * uz)
    dvz = uz + ((ax * dfy - ay * dfx) + (fx * by - fy * bx)) * d12 + 0.5 * (gx * uy - gy * ux)
    sc = np.empty(2)
    sc[0] = np.sin(pos[0])
    sc[1] = np.cos(pos[0])
    _mechanize(pos, vel, c, thx, thy, thz, dvx, dvy, dvz, dt, sc, tmp_a, tmp_b, tmp_c)


# Cephes atan's rational approximation of (atan(u) - u) / u^3 on |u| <= 0.66 (S. L. Moshier).
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_PI = 3.141592653589793
_PIO2 = 1.5707963267948966
_PIO4 = 0.7853981633974483
_PIO2_LO = 6.123233995736766e-17  # pi/2 - _PIO2
_TAN_PIO8 = 0.41421356237309503


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _atan2(y, x):
    """atan2(y, x) in (-pi, pi] without branches, so that a loop over it vectorizes.

    ``t = min(|x|, |y|) / max(|x|, |y|)`` in [0, 1]; above tan(pi/8),
    ``atan t = pi/4 + atan((t - 1) / (t + 1))``; on the reduced |u| <= tan(pi/8)
    Cephes' rational form ``atan u = u + u^3 P(u^2) / Q(u^2)`` (relative error
    ~1e-16 up to |u| = 0.66); then the octant: ``pi/2 - a`` when |y| > |x|,
    ``pi - a`` when x < 0, the sign of y. Measured against libm over random
    and edge arguments in the tests (within 2 ulp). atan2(0, 0) = 0.
    """
    # Every candidate is computed and the choices are plain selects of ready
    # values (no division inside a condition), which LLVM turns into blends.
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    num = ax if swap else ay
    den = ay if swap else ax
    den = den if den > 0.0 else 1.0  # atan2(0, 0): t = 0
    t = num / den
    big = t > _TAN_PIO8
    ur = (t - 1.0) / (t + 1.0)
    u = ur if big else t
    z = u * u
    p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    a = u + u * (z * p / q)
    a1 = _PIO4 + (a + 0.5 * _PIO2_LO)
    a = a1 if big else a
    a1 = (_PIO2 - a) + _PIO2_LO
    a = a1 if swap else a
    a1 = (_PI - a) + 2.0 * _PIO2_LO
    a = a1 if x < 0.0 else a
    a1 = -a
    return a1 if y < 0.0 else a


# error_model='numpy': a float division has no zero test (which would stop the
# vectorizer); nothing here divides by zero.
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _rph_block(w, k0, m, out_rph):
    """Roll, pitch, yaw (deg) of states k0 ... k0 + m - 1 from the attitude elements in w's rows 13-17
    (through rows 18-20).

    ``roll = atan2(c21, c22)``, ``pitch = atan2(-c20, hypot(c21, c22))`` (the
    arcsine's value, better conditioned near +-90 deg), ``yaw = atan2(c10, c00)``,
    by :func:`_atan2`: no library call, so the loop vectorizes; the
    transcendental functions were a quarter of the step's cost one at a time.
    """
    # On the buffer alone (one base pointer, constant offsets and trip count)
    # the loop vectorizes; then the copy into the (n, 3) output.
    for j in range(_BLOCK):
        c00 = w[_W_C + j]
        c10 = w[_W_C + _ROW + j]
        c20 = w[_W_C + 2 * _ROW + j]
        c21 = w[_W_C + 3 * _ROW + j]
        c22 = w[_W_C + 4 * _ROW + j]
        w[_W_RPH + j] = _atan2(c21, c22) * 57.29577951308232
        w[_W_RPH + _ROW + j] = _atan2(-c20, np.sqrt(c21 * c21 + c22 * c22)) * 57.29577951308232
        w[_W_RPH + 2 * _ROW + j] = _atan2(c10, c00) * 57.29577951308232
    for j in range(m):
        out_rph[k0 + j, 0] = w[_W_RPH + j]
        out_rph[k0 + j, 1] = w[_W_RPH + _ROW + j]
        out_rph[k0 + j, 2] = w[_W_RPH + 2 * _ROW + j]


@numba.njit(cache=True, nogil=True, inline="always")
def _store_nav(k, pos, vel, out_lla, out_v):
    """Row k of the position (deg, deg, m) and velocity outputs."""
    out_lla[k, 0] = pos[0] * 57.29577951308232
    out_lla[k, 1] = pos[1] * 57.29577951308232
    out_lla[k, 2] = pos[2]
    out_v[k, 0] = vel[0]
    out_v[k, 1] = vel[1]
    out_v[k, 2] = vel[2]


@numba.njit(cache=True)
def _store(k, pos, vel, c, out_lla, out_v, out_rph):
    """Row k of every output (attitude by the library's atan2 and arcsin)."""
    _store_nav(k, pos, vel, out_lla, out_v)
    s = -c[2, 0]
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    out_rph[k, 0] = np.arctan2(c[2, 1], c[2, 2]) * 57.29577951308232
    out_rph[k, 1] = np.arcsin(s) * 57.29577951308232
    out_rph[k, 2] = np.arctan2(c[1, 0], c[0, 0]) * 57.29577951308232


@numba.njit(cache=True, nogil=True)
def _integrate_kernel(dt, gyro, accel, pos, vel, c, out_lla, out_v, out_rph):
    """Integrate every step, in place; row k of the outputs is the state at sample k.

    The increments of the interior steps are computed a batch at a time
    (:func:`_increments_block`, vectorized), then the serial navigation update
    runs over the batch; the first and the last step (other cubic nodes) go
    one at a time through :func:`_increments`.
    """
    tmp_a = np.empty((3, 3))
    tmp_b = np.empty((3, 3))
    tmp_c = np.empty((3, 3))
    w = np.zeros(_W_ROWS * _ROW)
    one = np.empty(6)
    sc = np.empty(2)
    sc[0] = np.sin(pos[0])
    sc[1] = np.cos(pos[0])
    n = gyro.shape[0]
    uniform = True
    for k in range(1, n - 1):
        if dt[k] != dt[0]:
            uniform = False
            break
    _store(0, pos, vel, c, out_lla, out_v, out_rph)
    k = 0
    while k < n - 1:
        if k == 0 or k == n - 2:
            _increments(gyro, accel, dt, k, one)
            _mechanize(pos, vel, c, one[0], one[1], one[2], one[3], one[4], one[5], dt[k], sc, tmp_a, tmp_b, tmp_c)
            _store(k + 1, pos, vel, c, out_lla, out_v, out_rph)
            k += 1
            continue
        k1 = min(k + _BLOCK, n - 2)
        _increments_block(gyro, accel, dt, k, uniform, w)
        _nav_block(w, dt, k, k1 - k, pos, vel, c, sc, out_lla, out_v)
        _rph_block(w, k + 1, k1 - k, out_rph)
        k = k1


# contract only (fused multiply-adds, no reassociation): see the module docstring
@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _nav_block(w, dt, k0, m, pos, vel, c, sc, out_lla, out_v):
    """The navigation updates of steps k0 ... k0 + m - 1 from the increments in w's rows 7-12.

    The state (pos, vel, c, sc as :func:`_mechanize`) is read into scalars
    once and written back at the end: in between it stays in registers
    (:func:`_nav_update`), the same arithmetic as :func:`_mechanize`, bit for
    bit. Rows k0 + 1 ... of the position and velocity outputs are written,
    and the attitude elements that :func:`_rph_block` needs go to w's rows 13-17.
    """
    lat, lon, h, sl, cl, vn, ve, vd = pos[0], pos[1], pos[2], sc[0], sc[1], vel[0], vel[1], vel[2]
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = (c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2],
                                                   c[2, 0], c[2, 1], c[2, 2])
    for j in range(m):
        o = _W_OUT + j
        (lat, lon, h, sl, cl, vn, ve, vd, c00, c01, c02, c10, c11, c12, c20, c21, c22) = _nav_update(
            lat, lon, h, sl, cl, vn, ve, vd, c00, c01, c02, c10, c11, c12, c20, c21, c22,
            w[o], w[o + _ROW], w[o + 2 * _ROW], w[o + 3 * _ROW], w[o + 4 * _ROW], w[o + 5 * _ROW], dt[k0 + j])
        k = k0 + j + 1
        out_lla[k, 0] = lat * 57.29577951308232
        out_lla[k, 1] = lon * 57.29577951308232
        out_lla[k, 2] = h
        out_v[k, 0] = vn
        out_v[k, 1] = ve
        out_v[k, 2] = vd
        w[_W_C + j] = c00
        w[_W_C + _ROW + j] = c10
        w[_W_C + 2 * _ROW + j] = c20
        w[_W_C + 3 * _ROW + j] = c21
        w[_W_C + 4 * _ROW + j] = c22
    pos[0], pos[1], pos[2], sc[0], sc[1], vel[0], vel[1], vel[2] = lat, lon, h, sl, cl, vn, ve, vd
    c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2] = (
        c00, c01, c02, c10, c11, c12, c20, c21, c22)


# ---------------------------------------------------------------------------
# Python front end
# ---------------------------------------------------------------------------

def _samples(name, x):
    a = np.ascontiguousarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise InputError(name, f"expected an array of shape (n, 3) with n >= 1, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise InputError(name, f"sample {bad} is not a finite number; remove or repair it")
    return a


def initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned=(0.0, 0.0, 0.0), rph_deg=(0.0, 0.0, 0.0),
                         prefix=""):
    """Validate an initial navigation state; return it as floats/arrays.

    Raises
    ------
    InputError
        For a position off the globe (|lat| > 90, |lon| > 360, height outside
        -1 km .. 100 km), a latitude within 0.5 deg of a pole (the NED
        mechanization is singular there), or non-finite values.
    """
    p = prefix
    try:
        lat, lon, alt = float(lat_deg), float(lon_deg), float(alt_m)
    except (TypeError, ValueError):
        raise InputError(f"{p}lat_deg", "latitude, longitude and altitude must be numbers") from None
    if not np.isfinite(lat) or abs(lat) > 90.0:
        raise InputError(f"{p}lat_deg", f"latitude {lat} deg is off the globe; it must lie in [-90, 90]")
    if abs(lat) > 89.5:
        raise InputError(f"{p}lat_deg", f"latitude {lat} deg is within 0.5 deg of a pole, where local-NED "
                         "navigation is singular; this workbench navigates between -89.5 and 89.5 deg")
    if not np.isfinite(lon) or abs(lon) > 360.0:
        raise InputError(f"{p}lon_deg", f"longitude {lon} deg is off the globe; it must lie in [-180, 360]")
    if not np.isfinite(alt) or not (-1000.0 <= alt <= 100000.0):
        raise InputError(f"{p}alt_m", f"height {alt} m is not near the Earth's surface; give the height above "
                         "the WGS-84 ellipsoid in metres (-1000 to 100000)")
    v = np.asarray(velocity_ned, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"{p}velocity_ned", f"expected 3 finite numbers (north, east, down m/s), got {v.tolist()}")
    rph = np.asarray(rph_deg, dtype=float)
    if rph.shape != (3,) or not np.all(np.isfinite(rph)):
        raise InputError(f"{p}rph_deg", f"expected 3 finite numbers (roll, pitch, yaw deg), got {rph.tolist()}")
    if abs(rph[1]) >= 90.0:
        raise InputError(f"{p}rph_deg", f"pitch {rph[1]} deg must lie strictly between -90 and 90")
    return lat, lon, alt, v, rph


def _run(t, dt, gyro, accel, lat, lon, alt, v, mat_nb):
    n = gyro.shape[0]
    pos = np.array([np.deg2rad(lat), np.deg2rad(lon), alt])
    vel = np.array(v, dtype=float)
    c = np.array(mat_nb, dtype=float)
    # One allocation for the three (n, 3) outputs (each a C-contiguous slice of
    # it): first-touch page faults cost as much as a tenth of the integration,
    # and from 4 MiB on numpy asks the kernel for huge pages, 512x fewer faults.
    out = np.empty((3, n, 3))
    out_lla, out_v, out_rph = out[0], out[1], out[2]
    _integrate_kernel(dt, gyro, accel, pos, vel, c, out_lla, out_v, out_rph)
    return Trajectory._own(t, out_lla[:, 0], out_lla[:, 1], out_lla[:, 2], out_v, out_rph)


def warm_up():
    """Compile (or load from the on-disk cache) the integration kernel (``make setup`` runs it)."""
    w = np.zeros((5, 3))
    f = np.tile([0.0, 0.0, -9.8], (5, 1))
    integrate(w, f, 100.0, lat_deg=0.0, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0], rph_deg=[0, 0, 0])
    integrate_at(np.arange(5) * 0.01, w, f, lat_deg=0.0, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0])


def integrate(gyro, accel, fs, *, lat_deg, lon_deg, alt_m, velocity_ned, rph_deg) -> Trajectory:
    """Strapdown integration of rate samples in local NED on WGS-84.

    Parameters
    ----------
    gyro : array_like, shape (n, 3)
        Angular rate of the body relative to inertial space, body axes, rad/s.
    accel : array_like, shape (n, 3)
        Specific force, body axes, m/s^2 (level at rest reads (0, 0, -g)).
    fs : float
        Sampling rate, Hz; sample k is at ``t = k / fs``.
    lat_deg, lon_deg, alt_m : float
        Initial position at t = 0 (WGS-84, height above the ellipsoid).
    velocity_ned : array_like, shape (3,)
        Initial velocity over the Earth, NED, m/s.
    rph_deg : array_like, shape (3,)
        Initial roll, pitch, yaw, degrees.

    Returns
    -------
    Trajectory
        n states; row k is the state at ``t = k / fs`` (row 0 = the initial state).

    Notes
    -----
    Earth rate, transport rate, Coriolis, normal gravity with height, coning and
    sculling for rate samples; see the module docstring for the equations.

    Examples
    --------
    >>> import numpy as np
    >>> from imulab.core import earth, nav
    >>> g = earth.gravity(45.0, 0.0)
    >>> w = np.tile(earth.earth_rate_n(45.0), (201, 1))   # level, facing north
    >>> f = np.tile([0.0, 0.0, -g], (201, 1))
    >>> tr = nav.integrate(w, f, 100.0, lat_deg=45.0, lon_deg=7.0, alt_m=0.0,
    ...                    velocity_ned=[0, 0, 0], rph_deg=[0, 0, 0])
    >>> bool(abs(tr.velocity_ned[-1]).max() < 1e-6)
    True
    """
    gyro = _samples("gyro", gyro)
    accel = _samples("accel", accel)
    if gyro.shape != accel.shape:
        raise InputError("accel", f"gyro has {gyro.shape[0]} samples but accel has {accel.shape[0]}; "
                         "give both triads for the same instants")
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise InputError("fs", "the sampling rate must be a number in Hz") from None
    if not np.isfinite(fs) or fs <= 0:
        raise InputError("fs", f"the sampling rate must be positive, got {fs} Hz")
    lat, lon, alt, v, rph = initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned, rph_deg)
    n = gyro.shape[0]
    t = np.arange(n, dtype=float)
    t /= fs
    dt = np.full(max(n - 1, 0), 1.0 / fs)
    return _run(t, dt, gyro, accel, lat, lon, alt, v, transform.mat_from_rph(rph))


def integrate_at(t, gyro, accel, *, lat_deg, lon_deg, alt_m, velocity_ned, rph_deg=None,
                 mat_nb=None) -> Trajectory:
    """Like :func:`integrate` but on explicit sample times ``t`` (s, increasing).

    Used for recorded data whose clock jitters. The initial state is at ``t[0]``.
    Attitude is given either as ``rph_deg`` or as a rotation matrix ``mat_nb``.
    """
    gyro = _samples("gyro", gyro)
    accel = _samples("accel", accel)
    t = np.array(t, dtype=float)  # a copy: the trajectory owns its times
    if t.shape != (gyro.shape[0],) or gyro.shape != accel.shape:
        raise InputError("t", f"t, gyro and accel must have the same number of samples "
                         f"(got {t.shape[0]}, {gyro.shape[0]}, {accel.shape[0]})")
    dt = np.diff(t)
    if np.any(~(dt > 0)):
        k = int(np.argmax(~(dt > 0)))
        raise InputError("t", f"times must increase strictly; t[{k + 1}] = {t[k + 1]} s follows t[{k}] = {t[k]} s")
    if mat_nb is None:
        lat, lon, alt, v, rph = initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned,
                                                     [0.0, 0.0, 0.0] if rph_deg is None else rph_deg)
        mat_nb = transform.mat_from_rph(rph)
    else:
        lat, lon, alt, v, _ = initial_state_checks(lat_deg, lon_deg, alt_m, velocity_ned)
    return _run(t, dt, gyro, accel, lat, lon, alt, v, mat_nb)

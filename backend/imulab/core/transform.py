"""Attitude and position transformations for navigation.

Frames and signs follow :mod:`imulab`: sensor/body frame x forward, y right,
z down; navigation frame local NED; attitude roll, pitch, yaw (aerospace Z-Y-X),
so ``mat_nb = Rz(yaw) Ry(pitch) Rx(roll)`` takes a body vector into NED.
Angles with a ``_deg`` suffix are degrees, everything else radians.
"""

from __future__ import annotations

import numpy as np

from . import earth

__all__ = [
    "skew",
    "mat_from_rph",
    "rph_from_mat",
    "mat_from_rotvec",
    "wrap_deg",
    "lla_to_ecef",
    "lla_difference_ned",
    "lla_to_ned",
    "ned_to_lla",
]


def skew(v):
    """Skew-symmetric matrix ``[v x]`` so that ``skew(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def mat_from_rph(rph_deg):
    """Rotation body -> NED from roll, pitch, yaw in degrees (Z-Y-X).

    Parameters
    ----------
    rph_deg : array_like, shape (3,) or (n, 3)

    Returns
    -------
    ndarray, shape (3, 3) or (n, 3, 3)
    """
    a = np.deg2rad(np.asarray(rph_deg, dtype=float))
    cr, sr = np.cos(a[..., 0]), np.sin(a[..., 0])
    cp, sp = np.cos(a[..., 1]), np.sin(a[..., 1])
    cy, sy = np.cos(a[..., 2]), np.sin(a[..., 2])
    m = np.empty(a.shape[:-1] + (3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


def rph_from_mat(mat):
    """Roll, pitch, yaw in degrees from a body -> NED rotation; yaw in (-180, 180]."""
    m = np.asarray(mat, dtype=float)
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    pitch = -np.arcsin(np.clip(m[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.rad2deg(np.stack([roll, pitch, yaw], axis=-1))


def mat_from_rotvec(rv):
    """Rotation matrix of a rotation vector (Rodrigues), shape (3,) -> (3, 3)."""
    rv = np.asarray(rv, dtype=float)
    ang = np.linalg.norm(rv)
    k = skew(rv)
    if ang < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + np.sin(ang) / ang * k + (1.0 - np.cos(ang)) / ang**2 * k @ k


def wrap_deg(angle_deg):
    """Wrap angles to (-180, 180] degrees."""
    a = np.asarray(angle_deg, dtype=float)
    out = -((-a + 180.0) % 360.0 - 180.0)
    return float(out) if out.ndim == 0 else out


def lla_to_ecef(lat_deg, lon_deg, alt_m):
    """Geodetic WGS-84 position to ECEF Cartesian coordinates (m), shape (..., 3)."""
    lat = np.deg2rad(np.asarray(lat_deg, dtype=float))
    lon = np.deg2rad(np.asarray(lon_deg, dtype=float))
    h = np.asarray(alt_m, dtype=float)
    _, r_e = earth.principal_radii(np.rad2deg(lat))
    x = (r_e + h) * np.cos(lat) * np.cos(lon)
    y = (r_e + h) * np.cos(lat) * np.sin(lon)
    z = ((1.0 - earth.E2) * r_e + h) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def _mat_ne(lat_deg, lon_deg):
    lat = np.deg2rad(lat_deg)
    lon = np.deg2rad(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    # Rows: north, east, down unit vectors in ECEF.
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def lla_to_ned(lat_deg, lon_deg, alt_m, origin):
    """Positions as NED offsets (m) from ``origin = (lat_deg, lon_deg, alt_m)``.

    Exact (through ECEF), so it holds for any distance; shape (..., 3).
    """
    r = lla_to_ecef(lat_deg, lon_deg, alt_m) - lla_to_ecef(*origin)
    return r @ _mat_ne(origin[0], origin[1]).T


def ned_to_lla(ned, origin):
    """Small NED offsets (m) from ``origin`` to latitude, longitude (deg), altitude (m).

    First order in offset / Earth radius (good to millimetres within a few km).
    """
    ned = np.asarray(ned, dtype=float)
    lat0, lon0, alt0 = origin
    r_n, r_e = earth.principal_radii(lat0)
    lat = lat0 + np.rad2deg(ned[..., 0] / (r_n + alt0))
    lon = lon0 + np.rad2deg(ned[..., 1] / ((r_e + alt0) * np.cos(np.deg2rad(lat0))))
    return lat, lon, alt0 - ned[..., 2]


def lla_difference_ned(lat1_deg, lon1_deg, alt1_m, lat2_deg, lon2_deg, alt2_m):
    """Position 1 minus position 2 resolved in NED metres (local, small differences).

    Uses the radii at the mean latitude; the error is second order in the
    difference over the Earth radius (micrometres for differences of metres).
    """
    lat1, lat2 = np.asarray(lat1_deg, dtype=float), np.asarray(lat2_deg, dtype=float)
    alt1, alt2 = np.asarray(alt1_m, dtype=float), np.asarray(alt2_m, dtype=float)
    lat_m = 0.5 * (lat1 + lat2)
    h_m = 0.5 * (alt1 + alt2)
    r_n, r_e = earth.principal_radii(lat_m)
    dlon = wrap_deg(np.asarray(lon1_deg, dtype=float) - np.asarray(lon2_deg, dtype=float))
    north = np.deg2rad(lat1 - lat2) * (r_n + h_m)
    east = np.deg2rad(dlon) * (r_e + h_m) * np.cos(np.deg2rad(lat_m))
    down = -(alt1 - alt2)
    return np.stack(np.broadcast_arrays(north, east, down), axis=-1)

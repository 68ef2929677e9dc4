"""Earth model: WGS-84 constants, local gravity and Earth rate.

All values SI. The vendor gravity model is the one the 3DM-GX3-25 manual
suggests (``reference/gx3-25-protocol.md``).
"""

from __future__ import annotations

import numpy as np

#: WGS-84 semi-major axis (m).
A = 6378137.0
#: WGS-84 flattening.
F = 1.0 / 298.257223563
#: WGS-84 first eccentricity squared.
E2 = F * (2.0 - F)
#: Earth rotation rate (rad/s), WGS-84.
RATE = 7.2921150e-5
#: Standard gravity (m/s^2), also 1 g of the GX3-25 output.
G0 = 9.80665


def gravity_vendor(lat_deg, alt_m=0.0):
    """Local gravity magnitude from the 3DM-GX3-25 manual's model.

    ``g_L = 9.780318 (1 + 0.0053024 sin^2 L - 0.0000058 sin^2 2L) - 3.086e-6 h``

    Parameters
    ----------
    lat_deg : float or array_like
        Geodetic latitude in degrees.
    alt_m : float or array_like, optional
        Height in metres.

    Returns
    -------
    float or ndarray
        Gravity in m/s^2.
    """
    lat = np.deg2rad(lat_deg)
    g = 9.780318 * (1.0 + 0.0053024 * np.sin(lat) ** 2 - 0.0000058 * np.sin(2 * lat) ** 2) - 3.086e-6 * np.asarray(alt_m)
    return float(g) if np.ndim(g) == 0 else g


def resolve_gravity(gravity=None, lat_deg=None, alt_m=None):
    """The gravity to use: given, else the vendor model at latitude/altitude, else G0.

    Returns
    -------
    value : float
        m/s^2.
    source : str
        ``"given"``, ``"model"`` or ``"standard"`` (for provenance).
    """
    if gravity is not None:
        return float(gravity), "given"
    if lat_deg is not None:
        return gravity_vendor(lat_deg, 0.0 if alt_m is None else alt_m), "model"
    return G0, "standard"


def up_vector(roll_deg=0.0, pitch_deg=0.0):
    """Unit vector pointing up, in the sensor frame, for a unit at roll/pitch.

    ``u = (sin(theta), -sin(phi) cos(theta), -cos(phi) cos(theta))`` (CONTRACT.md).
    """
    phi, theta = np.deg2rad(roll_deg), np.deg2rad(pitch_deg)
    return np.array([np.sin(theta), -np.sin(phi) * np.cos(theta), -np.cos(phi) * np.cos(theta)])


#: Sensor-frame up vector for each six-face label (the axis that points up).
FACE_UP = {
    "+x": np.array([1.0, 0.0, 0.0]),
    "-x": np.array([-1.0, 0.0, 0.0]),
    "+y": np.array([0.0, 1.0, 0.0]),
    "-y": np.array([0.0, -1.0, 0.0]),
    "+z": np.array([0.0, 0.0, 1.0]),
    "-z": np.array([0.0, 0.0, -1.0]),
}
FACES = tuple(FACE_UP)

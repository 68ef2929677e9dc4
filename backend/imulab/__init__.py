"""imulab: a calibration workbench for MEMS inertial measurement units.

Conventions (one set, used by the core, the API, the exports and the UI)
-------------------------------------------------------------------------
Frames
    Sensor frame ``s``: right-handed, x forward, y right, z down (the 3DM-GX3-25
    case markings). Navigation frame ``n``: local NED. Attitude: roll, pitch, yaw
    (aerospace Z-Y-X). Latitude/longitude in degrees, altitude in metres (WGS-84).
Naming
    ``mat_ab`` is the rotation that takes a vector from frame b to frame a
    (``vec_a = mat_ab @ vec_b``); ``vec_n`` is a vector resolved in frame n.
Specific force
    Accelerometers measure specific force: at rest the axis that points up reads
    +g. Level and at rest, a unit with z down reads (0, 0, -g).
Units
    SI everywhere inside (m/s^2, rad/s, s, m). A name that carries a suffix
    (``_deg``, ``_rpm``, ``_hz``, ``_mg``, ``_deg_h``) holds that unit instead.
    Other input units ("g", "deg/s", "counts") are converted once, at the edge.
Error models
    ``measured = bias + matrix @ true`` with ``matrix = diag(scale) @ misalignment``
    and a unit-diagonal misalignment (element (i, j): the share of axis j seen by
    sensor i). Correction: ``true = inv(matrix) @ (measured - bias)``. Gyroscopes
    may add ``G @ specific_force`` (g-sensitivity) to ``measured``.
Six-face labels
    ``+x -x +y -y +z -z`` name the sensor axis that points UP during the capture.
Rate table
    Up in the sensor frame for a unit at roll phi, pitch theta is
    ``u = (sin(theta), -sin(phi) cos(theta), -cos(phi) cos(theta))``; the table's
    rate is ``+Omega u`` counter-clockwise (seen from above), ``-Omega u`` clockwise.
"""

__version__ = "0.1.0"

"""Replays of raw data with the unit's stored calibration applied.

The approved (in force) accelerometer and gyroscope calibrations of the replay's unit are frozen
into the replay's parameters when it is created (ids, revisions and numbers), so the stored replay
can always be recomputed the same way; the raw capture stays as recorded. Correction
(docs/conventions.md, the error models):

* accelerometer: ``f = M_a^-1 (m_a - b_a)``;
* gyroscope: ``w = M_g^-1 (m_g - b_g - G f)``, with the g-sensitivity ``G`` when the calibration has
  one, fed the corrected specific force ``f``.
"""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...core.errors import InputError
from ..calibrations.models import Calibration

FIELD = "apply_calibration"


def stored_calibration(session: Session, unit_id: int | None, serial: str | None) -> dict:
    """``{"accel": {...}, "gyro": {...}}`` of the unit's approved calibrations (either may be missing)."""
    if unit_id is None:
        raise InputError(FIELD, "name the unit whose calibration to apply (unit), or replay the raw data")
    rows = session.scalars(sa.select(Calibration).where(Calibration.unit_id == unit_id,
                                                        Calibration.status == "approved",
                                                        Calibration.kind.in_(("accel", "gyro")))).all()
    out = {}
    for cal in rows:
        units = (cal.conditions or {}).get("units")
        if units == "counts":
            raise InputError(FIELD, f"the approved {cal.kind} calibration {cal.id} of unit {serial} is in raw counts; "
                                    "a replay needs one made from SI samples")
        entry = {"id": cal.id, "revision": cal.revision, "bias": cal.parameters["bias"],
                 "matrix": cal.parameters["matrix"]}
        if cal.kind == "gyro" and cal.parameters.get("g_sensitivity") is not None:
            entry["g_sensitivity"] = cal.parameters["g_sensitivity"]
        out[cal.kind] = entry
    if not out:
        raise InputError(FIELD, f"unit {serial} has no approved accelerometer or gyroscope calibration to apply; "
                                "approve one first, or replay the raw data")
    return out


def apply(samples: np.ndarray, calibration: dict | None) -> np.ndarray:
    """``samples`` [[t, ax, ay, az, gx, gy, gz], ...] corrected by ``calibration`` (a copy; the input is kept).

    Row-wise ``x_true = M^-1 (x - b)``, written ``(x - b) @ M^-T`` for all rows at once.
    """
    if not calibration:
        return samples
    out = np.array(samples, dtype=float, copy=True)
    a = calibration.get("accel")
    if a:
        out[:, 1:4] = np.linalg.solve(np.asarray(a["matrix"], float), (out[:, 1:4] - np.asarray(a["bias"], float)).T).T
    g = calibration.get("gyro")
    if g:
        m = out[:, 4:7] - np.asarray(g["bias"], float)
        if g.get("g_sensitivity") is not None:
            m = m - out[:, 1:4] @ np.asarray(g["g_sensitivity"], float).T
        out[:, 4:7] = np.linalg.solve(np.asarray(g["matrix"], float), m.T).T
    return out

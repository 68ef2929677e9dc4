"""The procedures' detection rules in the operator's words.

The rules are numerical and live in the core (:mod:`imulab.core.detect`,
pure numpy, under the purity test); this module hands them the words of the
procedure plans (what a face, a mounting and a direction are called), so the
messages read as the step's instruction does.
"""

from __future__ import annotations

from ...core import detect as _rules
from ...core.detect import LIMITS, Limits, Status, Wording, attitude_deg, passed
from . import plans

__all__ = ["LIMITS", "Limits", "Status", "WORDING", "attitude_deg", "passed", "status", "step_checks"]

#: The plans' names of faces, mountings and directions.
WORDING = Wording(faces={face: text[0].lower() for face, text in plans.FACE_TEXT.items()},
                  mounts={mount: text[0] for mount, text in plans.MOUNT_TEXT.items()},
                  directions=dict(plans.DIRECTION_TEXT))


def status(kind: str, step: dict, accel, gyro, limits: Limits = LIMITS) -> Status:
    """:func:`imulab.core.detect.status` in the plans' words."""
    return _rules.status(kind, step, accel, gyro, limits, wording=WORDING)


def step_checks(kind: str, step: dict, accel, gyro, **kw) -> tuple[list[dict], dict]:
    """:func:`imulab.core.detect.step_checks` in the plans' words."""
    return _rules.step_checks(kind, step, accel, gyro, wording=WORDING, **kw)

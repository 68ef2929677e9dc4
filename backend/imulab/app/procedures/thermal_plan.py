"""The steps of a thermal procedure, their words, and the estimated end.

Two plans (docs/method.md §7):

* ``setpoints`` (default): for each chamber setpoint in order, the chamber
  ramps there, the unit soaks (the chamber's air is stable and the unit's own
  temperature changes by less than ``soak_rate_c_min`` over ``soak_window_s``),
  then it is captured at rest on each face of ``faces``. One step per
  (setpoint, face); only the first face of a setpoint soaks, the next ones only
  wait for the unit to be still after the fixture turned it.
* ``ramp``: the unit soaks at the first turning point, then the chamber ramps
  through the next ones at ``ramp_c_min`` (<= 1 C/min, the fit's temperature
  rate limit) and a capture starts each time the unit's temperature crosses a
  multiple of ``ramp_step_c`` along a leg; the last point of each leg is
  soaked. Going up and back down shows the hysteresis.

Times: the chamber runs on its own (thermal) clock, ``speed`` times real time
for a simulated chamber (1 for hardware); captures are real time (the IMU's
samples). The estimated end (:func:`eta_s`) adds, per remaining step, the
ramp (|dT| / ramp rate), the soak (the median of the soaks measured so far in
this run, else :data:`DEFAULT_SOAK_S`) and the capture.
"""

from __future__ import annotations

import math

import numpy as np

from .plans import FACE_TEXT

DEFAULT_CAPTURE_S = 300.0
DEFAULT_RAMP_C_MIN = 1.0
#: The fit's own limit on the temperature rate (core.thermal ``max_rate_c_min``): a
#: ramp capture is taken while the chamber ramps, so no faster.
MAX_RAMP_CAPTURE_C_MIN = 1.0
DEFAULT_RAMP_STEP_C = 5.0
DEFAULT_SOAK_WINDOW_S = 600.0
DEFAULT_SOAK_RATE_C_MIN = 0.05
DEFAULT_MAX_SOAK_S = 3 * 3600.0
DEFAULT_END_C = 25.0
#: First guess of a soak after a setpoint change (chamber seconds) before one has been
#: measured in the run: a 3DM-GX3-25's case follows the chamber air with a time constant
#: of about 10 min, so reaching 0.05 C/min after a 15 C step takes 4-5 time constants.
DEFAULT_SOAK_S = 2700.0
#: Captures of one step retried automatically (a knock on the chamber, a lost cable)
#: before the run moves on without it: an overnight run must not wait for a person.
MAX_ATTEMPTS = 3


def _label(temp_c: float, face: str, many_faces: bool) -> str:
    t = f"{temp_c:g} C"
    return f"{t}, {face} up" if many_faces else t


def setpoint_plan(setpoints_c, faces, capture_s: float) -> list[dict]:
    steps = []
    many = len(faces) > 1
    for sp in setpoints_c:
        for j, face in enumerate(faces):
            title = FACE_TEXT[face][0]
            soak = j == 0
            instr = (f"The chamber goes to {sp:g} C and holds it; the unit soaks until its temperature is steady, "
                     f"then {capture_s:g} s are captured with the unit at rest ({title.lower()}).") if soak else (
                f"Still at {sp:g} C: the fixture turns the unit {face} up ({title.lower()}); once it is still, "
                f"{capture_s:g} s are captured.")
            steps.append({"index": len(steps), "label": _label(sp, face, many), "title": title,
                          "heading": f"{sp:g} C", "setpoint_c": float(sp), "chamber_c": float(sp), "face": face,
                          "soak": soak, "trigger_c": None, "capture_s": float(capture_s), "revolutions": None,
                          "instruction": instr})
    return steps


def ramp_plan(points_c, face: str, capture_s: float, step_c: float) -> list[dict]:
    """Soak at ``points_c[0]``, then captures every ``step_c`` along each leg (module docstring)."""
    title = FACE_TEXT[face][0]
    steps = [{"index": 0, "label": f"{points_c[0]:g} C (start)", "title": title, "heading": f"{points_c[0]:g} C",
              "setpoint_c": float(points_c[0]), "chamber_c": float(points_c[0]), "face": face, "soak": True,
              "trigger_c": None, "capture_s": float(capture_s), "revolutions": None,
              "instruction": f"The chamber goes to {points_c[0]:g} C and holds it until the unit is soaked; then the "
                             f"first {capture_s:g} s are captured."}]
    for a, b in zip(points_c[:-1], points_c[1:]):
        sign = 1.0 if b > a else -1.0
        n = int(math.floor((abs(b - a) - 0.5 * step_c) / step_c + 1e-9))
        for k in range(1, n + 1):
            t = a + sign * k * step_c
            steps.append({"index": len(steps), "label": f"{t:g} C ({'warming' if sign > 0 else 'cooling'})",
                          "title": title, "heading": f"{t:g} C", "setpoint_c": float(t), "chamber_c": float(b),
                          "face": face, "soak": False, "trigger_c": float(t), "direction": sign,
                          "capture_s": float(capture_s), "revolutions": None,
                          "instruction": f"The chamber ramps towards {b:g} C; the capture starts when the unit "
                                         f"reaches {t:g} C."})
        steps.append({"index": len(steps), "label": f"{b:g} C (end of the {'warming' if sign > 0 else 'cooling'})",
                      "title": title, "heading": f"{b:g} C", "setpoint_c": float(b), "chamber_c": float(b),
                      "face": face, "soak": True, "trigger_c": None, "capture_s": float(capture_s),
                      "revolutions": None,
                      "instruction": f"The chamber holds {b:g} C until the unit is soaked; then {capture_s:g} s are "
                                     "captured."})
    return steps


def soak_estimate_s(measured) -> float:
    """The median measured soak (chamber seconds), or :data:`DEFAULT_SOAK_S` when none yet."""
    vals = [float(v) for v in measured if v is not None and math.isfinite(float(v)) and v >= 0]
    return float(np.median(vals)) if vals else DEFAULT_SOAK_S


def eta_s(plan: list[dict], *, current: int, todo: set[int], state: str, start_c: float | None, ramp_c_min: float,
          speed: float, soak_s: float, elapsed_s: float = 0.0, captured_s: float = 0.0) -> float:
    """Real seconds left until the last capture ends (module docstring).

    ``todo`` are the steps still to capture (the current one included when it
    is); ``start_c`` the chamber's air now; ``elapsed_s`` chamber seconds the
    current step has soaked (since the air reached its setpoint); ``captured_s`` real seconds of the
    current capture already taken.
    """
    speed = max(float(speed), 1e-9)
    total_thermal, total_real = 0.0, 0.0
    here = start_c
    for s in plan:
        i = s["index"]
        if i not in todo:
            continue
        target = s["setpoint_c"] if s.get("trigger_c") is None else s["trigger_c"]
        ramp = abs(target - here) / ramp_c_min * 60.0 if here is not None else 0.0
        soak = soak_s if s.get("soak") else 0.0
        step_thermal = ramp + soak
        step_real = s["capture_s"]
        if i == current:
            if state == "positioning":
                step_thermal = ramp + max(soak - elapsed_s, 0.0)
            elif state == "capturing":
                step_thermal = 0.0
                step_real = max(step_real - captured_s, 0.0)
        total_thermal += step_thermal
        total_real += step_real
        here = s["chamber_c"] if s.get("soak") else target
    return total_thermal / speed + total_real

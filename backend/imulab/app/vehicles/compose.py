"""How a calibration written into a vehicle composes with the calibrations the vehicle holds already.

Both firmwares add a static offset and a thermal term before the scale (docs/vehicles.md §3.1):

* PX4: ``(raw - TC(T) - CAL_xOFF) * SCALE`` (``Accelerometer::Correct``), and PX4's own accel
  and gyro calibrations average ``raw - TC(T)``, so ``CAL_xOFF`` is what remains after the
  thermal term;
* ArduPilot: ``(v - [P(T) - P(CALTEMP)] - INS_xOFFS) * INS_xSCAL`` (``TCal::correct_sensor``,
  then ``_rotate_and_correct_accel``), and its accel calibration saves ``CALTEMP`` = the die
  temperature with the offsets.

So the constant must be in one of the two only. The rule: **the static offset owns the
constant, the bias at a reference temperature T_r; the thermal term is zero at T_r**. T_r
lives on the vehicle: ArduPilot's ``INS_ACCn_CALTEMP`` / ``INS_GYRn_CALTEMP``, PX4's
``TC_An_TREF`` / ``TC_Gn_TREF``. A one-face thermal run cannot tell a bias from the face's
scale and misalignment times g, a six-face calibration can: hence the six-face offsets keep
the constant when both are written, in either order.

* A six-face (accel) or gyro calibration measured at die temperature T_s: ArduPilot offsets =
  b(T_s) and CALTEMP = T_s (as its own calibration); PX4 with thermal compensation in force for
  the sensor offsets = b(T_s) - TC(T_s) (as its own calibration), without it offsets = b(T_s)
  and TREF = T_s (unused while ``TC_x_ENABLE`` is 0; a later thermal write refers its terms to it).
* A thermal calibration on a sensor whose static calibration is in force (offsets not all 0;
  ArduPilot also a recorded CALTEMP): those offsets and T_r stay; ArduPilot's ``P(T) - P(CALTEMP)``
  refers the new terms to them, PX4's are written about TREF = T_r with X0 making them 0
  there, and the offsets take up the thermal term the vehicle applied at T_r before (if any).
  Without one, the thermal calibration's own bias at its reference is the constant (the export).
"""

from __future__ import annotations

import numpy as np

from ...devices.fc_firmware import px4_thermal_offset
from ..exports import thermal as thermal_export
from .params import rename

__all__ = ["compose"]

_AXES = "XYZ"


def _names(autopilot: str, sensor: str, index: int) -> dict:
    """The instance's parameter names of one sensor ("accel" / "gyro"): offsets, reference, device id."""
    if autopilot == "px4":
        cal = f"CAL_ACC{index}" if sensor == "accel" else f"CAL_GYRO{index}"
        tc = "A" if sensor == "accel" else "G"
        return {"off": [f"{cal}_{a}OFF" for a in _AXES], "ref": f"TC_{tc}{index}_TREF", "id": f"{cal}_ID", "tc": tc}
    k = "" if index == 0 else str(index + 1)
    s = "ACC" if sensor == "accel" else "GYR"
    return {"off": [f"INS_{s}{k}OFFS_{a}" for a in _AXES], "ref": f"INS_{s}{index + 1}_CALTEMP"}


def _reference_in_force(autopilot: str, sensor: str, index: int, sensor_id, present: dict) -> float | None:
    """T_r of the sensor's static calibration in force on the vehicle; None when it holds none."""
    n = _names(autopilot, sensor, index)
    if all(float(present.get(o) or 0.0) == 0.0 for o in n["off"]):
        return None
    if autopilot == "px4":
        if sensor_id is None or int(present.get(n["id"]) or 0) != int(sensor_id):
            return None  # those offsets belong to another sensor (PX4 looks them up by device id)
        return float(present[n["ref"]])
    t = present.get(n["ref"])
    return None if t is None or float(t) < -273.0 else float(t)  # ArduPilot's -300: no temperature recorded


def _static(out: dict, autopilot: str, sensor: str, index: int, sensor_id, t_s: float, present: dict) -> None:
    n = _names(autopilot, sensor, index)
    if n["ref"] not in present:  # a firmware without temperature calibration: nothing to compose with
        out.pop(n["ref"], None)
        return
    if autopilot == "ardupilot":
        out[n["ref"]] = float(t_s)
        return
    tc = px4_thermal_offset(present, n["tc"], int(sensor_id), t_s)[0].astype(float)
    if np.any(tc != 0.0):
        for o, v in zip(n["off"], tc):
            out[o] = float(out[o]) - float(v)
    else:
        out[n["ref"]] = float(t_s)


def _thermal(out: dict, autopilot: str, th: dict, index: int, sensor_id, present: dict) -> None:
    for sensor in ("accel", "gyro"):
        t_r = _reference_in_force(autopilot, sensor, index, sensor_id, present)
        if t_r is None:
            continue
        n = _names(autopilot, sensor, index)
        if autopilot == "ardupilot":
            for name in (*n["off"], n["ref"]):
                out.pop(name, None)
            continue
        for name, v, _ in thermal_export.px4_params(th, tref=t_r, offsets=False):
            if name.startswith(f"TC_{n['tc']}0_") and not name.endswith("_ID"):  # the terms about T_r
                out[rename("px4", name, index)] = float(v)
        before = px4_thermal_offset(present, n["tc"], int(sensor_id), t_r)[0].astype(float)
        for o, v in zip(n["off"], before):
            out[o] = float(present[o]) + float(v)


def compose(wanted: list[tuple[str, float]], *, autopilot: str, kind: str, index: int, sensor_id,
            present: dict, thermal: dict | None = None, temperature_c: float | None = None) -> list[tuple[str, float]]:
    """The parameters to write so that calibration ``wanted`` composes with what the vehicle holds.

    Parameters
    ----------
    wanted : the calibration's parameters for the instance (:func:`.params.for_instance`).
    kind : "accel", "gyro" or "thermal".
    present : the vehicle's parameters now, ``{NAME: value}``.
    thermal : the thermal calibration's polynomials (``kind`` "thermal").
    temperature_c : the die temperature T_s a static calibration was measured at; None leaves
        ``wanted`` as it is (nothing to refer it to).

    Returns the (NAME, value) to write, in order (module docstring for the rule).
    """
    out = dict(wanted)
    if kind == "thermal":
        _thermal(out, autopilot, thermal, index, sensor_id, present)
    elif temperature_c is not None:
        _static(out, autopilot, kind, index, sensor_id, float(temperature_c), present)
    return list(out.items())

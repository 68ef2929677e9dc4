"""The parameters an approved calibration writes into a vehicle: its px4 / ardupilot export, renamed per instance.

The values come from the export writer itself (:func:`imulab.app.exports.formats.render_record`,
the file a technician would load by hand), parsed back from its parameter lines, so a write
and an export of the same calibration carry the same numbers in the firmware's conventions
(docs/formats.md §2: offsets = bias, scales = 1 / scale). The export names the first IMU;
:func:`for_instance` renames to instance ``i`` (PX4 ``CAL_ACC{i}_*``, ``TC_A{i}_*``;
ArduPilot ``INS_ACC{i+1}OFFS_*``, ``INS_TCAL{i+1}_*``) and adds PX4's device-id parameters,
which tie a calibration to one sensor.
"""

from __future__ import annotations

import re

from ...core.errors import InputError
from ..exports import formats
from ..exports.service import export_record
from ..records import readmodel

__all__ = ["export_parameters", "for_instance", "rename"]


def _parse(autopilot: str, text: str) -> list[tuple[str, float]]:
    out = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if autopilot == "px4":  # vehicle <TAB> component <TAB> NAME <TAB> value <TAB> type
            parts = line.split("\t")
            out.append((parts[2], float(parts[3])))
        else:  # NAME,value
            name, value = line.split(",", 1)
            out.append((name.strip(), float(value)))
    return out


def export_parameters(session, calibration_id: int, autopilot: str) -> list[tuple[str, float]]:
    """(NAME, value) of calibration ``calibration_id`` as its ``autopilot`` export writes them (first IMU).

    The one place the vehicle write asks the export writer for its parameter set.
    """
    rec = export_record(readmodel.load(session, calibration_id))
    content, _, _ = formats.render_record(autopilot, rec, None)
    return _parse(autopilot, content.decode())


def rename(autopilot: str, name: str, i: int) -> str:
    """Parameter ``name`` of the export (first IMU) for IMU instance ``i`` of an ``autopilot``."""
    if autopilot == "px4":
        for pre in ("CAL_ACC", "CAL_GYRO", "TC_A", "TC_G"):
            if name.startswith(f"{pre}0_"):
                return f"{pre}{i}_" + name[len(pre) + 2:]
        return name
    n = "" if i == 0 else str(i + 1)
    for pat, rep in ((r"^INS_ACCOFFS_", f"INS_ACC{n}OFFS_"), (r"^INS_ACCSCAL_", f"INS_ACC{n}SCAL_"),
                     (r"^INS_GYROFFS_", f"INS_GYR{n}OFFS_"), (r"^INS_TCAL1_", f"INS_TCAL{i + 1}_"),
                     (r"^INS_ACC1_CALTEMP$", f"INS_ACC{i + 1}_CALTEMP"),
                     (r"^INS_GYR1_CALTEMP$", f"INS_GYR{i + 1}_CALTEMP")):
        if re.match(pat, name):
            return re.sub(pat, rep, name)
    return name


def for_instance(params: list[tuple[str, float]], autopilot: str, kind: str, index: int,
                 sensor_id: int | None) -> list[tuple[str, float]]:
    """The export's parameters for IMU instance ``index`` of the vehicle (ordered, no duplicates).

    PX4 applies a calibration only to the sensor whose device id is in ``CAL_ACCn_ID`` /
    ``CAL_GYROn_ID`` / ``TC_An_ID`` / ``TC_Gn_ID``, so those are written with the sensor's id
    (ArduPilot keeps its ``INS_ACCn_ID`` itself). How the values compose with the calibrations
    the vehicle holds already is :mod:`.compose`'s.
    """
    out = {rename(autopilot, n, index): v for n, v in params}
    if autopilot == "px4":
        if sensor_id is None:
            raise InputError("device", f"IMU {index} of this vehicle reports no sensor device id; PX4 would not use "
                                       "a calibration without it")
        ids: dict[str, float] = {}
        if kind in ("accel", "thermal"):
            ids[f"CAL_ACC{index}_ID"] = sensor_id
        if kind in ("gyro", "thermal"):
            ids[f"CAL_GYRO{index}_ID"] = sensor_id
        if kind == "thermal":
            ids[f"TC_A{index}_ID"] = sensor_id
            ids[f"TC_G{index}_ID"] = sensor_id
        out = {**ids, **{k: v for k, v in out.items() if k not in ids}}
    return list(out.items())

"""What a stored calibration records of the procedure (and the slot) it came from.

Shared by the kinds' state machines (service.py, thermal_service.py): the
IMU, the batch and slot (docs/batches.md), the equipment named on the
certificate.
"""

from __future__ import annotations

TITLES = {"six-face": "six-face accelerometer calibration", "rate-table": "rate-table gyro calibration",
          "thermal": "thermal calibration (bias against temperature)"}


def slot_conditions(proc, row, n_slots: int) -> dict:
    """What a slot's stored calibration records of its procedure: the IMU, the batch and slot, the equipment."""
    index = 0 if row is None else row.slot_index
    imu, serial, sim = (proc.imu_device, proc.imu_serial, proc.simulated) if row is None else (
        row.imu_device, row.imu_serial, row.simulated)
    by_slot = proc.conditions.get("equipment_by_slot") or []
    used = by_slot[index] if index < len(by_slot) else proc.conditions.get("equipment")
    batch = f", slot {index} of {n_slots}" if n_slots > 1 else ""
    out = {"procedure_id": proc.id, "imu_device": imu, "imu_serial": serial, "simulated": sim,
           "capture_s": proc.capture_s,
           "procedure": f"guided {TITLES[proc.kind].lower()} procedure #{proc.id} (imulab){batch}, "
                        f"{len(proc.plan)} steps of {proc.capture_s:g} s, operator {proc.operator}",
           "equipment": list(used or [f"IMU: {proc.imu_model or 'unknown model'}, serial {serial or 'not reported'}, "
                                      f"device {imu}" + (" (SIMULATED)" if sim else "")])}
    if n_slots > 1:
        out["batch"] = {"procedure_id": proc.id, "slot": index, "slots": n_slots}
    return out

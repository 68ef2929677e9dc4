"""A guided six-face procedure on a vehicle's own IMU, then the approved result written into the vehicle.

``imulab serve --simulate`` connects a simulated PX4 flight controller (vehicle-1, three IMUs
over MAVLink 2 on UDP); each IMU instance is an ``imu`` of a procedure, held by the vehicle's
simulated fixture. The estimate is held against the instance's truth within its stated
uncertainty, and after the write the vehicle's corrected output (its truth after the
calibration parameters) has the residual bias of the estimate only.
"""

from __future__ import annotations

import time

import numpy as np

from .test_procedures import Api, SETTLE_S, api, bench  # noqa: F401  (fixtures)


def test_six_face_on_a_vehicle_imu_then_write_and_verify(api):  # noqa: F811
    t_start = time.monotonic()
    v = api.c.get("/api/devices/vehicle-1", headers=api.h()).json()
    assert v["kind"] == "vehicle" and v["autopilot"] == "px4" and len(v["imus"]) == 3
    imu_id = v["imus"][2]
    imu = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()
    r = api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]}, headers=api.h())
    assert r.status_code == 201, r.text
    r = api.c.post(f"/api/units/{imu['serial']}/procedures", headers=api.h(),
                   json={"kind": "six-face", "imu": imu_id, "capture_s": 1.0, "settle_s": SETTLE_S})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    assert r.json()["step"]["positioner"] == "simulated fixture"
    api.run_to_end(pid)
    done = api.act(pid, "ready")
    assert done["state"] == "done"
    cal = api.c.get(f"/api/calibrations/{done['calibration_id']}", headers=api.h()).json()
    truth = imu["truth"]["accel"]
    for key in ("bias", "matrix"):
        err = np.array(cal[key]) - np.array(truth[key])
        assert np.all(np.abs(err) <= 4 * np.array(cal["uncertainty"][key])), (key, err)
    assert api.c.post(f"/api/calibrations/{cal['id']}/approve", headers=api.h("supervisor")).status_code == 200
    r = api.c.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-1"}, headers=api.h("supervisor"))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["verified"] and out["imu"] == imu_id and "CAL_ACC2_XOFF" in out["written"]
    after = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()["truth"]["after_vehicle_calibration"]
    residual = np.abs(np.array(after["accel"]["bias"]))
    assert np.all(residual <= 4 * np.array(cal["uncertainty"]["bias"]) + 1e-6), residual
    print(f"vehicle six-face + write: {time.monotonic() - t_start:.1f} s end to end; residual bias "
          f"{residual.max() * 1e3:.2f} mm/s^2 (before {np.abs(truth['bias']).max() * 1e3:.0f} mm/s^2)")

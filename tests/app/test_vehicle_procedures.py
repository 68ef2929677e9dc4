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
import pytest

from .test_procedures import Api, SETTLE_S, api, bench  # noqa: F401  (fixtures)
from .test_thermal_procedure import WAIT_S as thermal_wait_s, _make_app as thermal_app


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


def test_rate_table_on_a_vehicle_imu_against_the_simulators_truth(api):  # noqa: F811
    """Issue 18: the 24-case rate table on a vehicle IMU, held against the simulator's truth.

    The procedure's ``simulator_truth`` compares like with like (the bias with 1 g along
    ``bias_up``, G being unobservable on the standard cases). Tolerance 4 sigma of the stated
    uncertainty on each of the 12 values (chance of any beyond: ~1e-3); the stated bias
    sigma holds the run-long bias wander (core.ratetable.rate_table's bias_instability),
    without which this came out at 3-4 sigma. The Monte Carlo over many units is
    tests/core/test_ratetable.py::test_monte_carlo_bias_sigma_holds_the_run_long_bias_wander.
    """
    imu_id = "vehicle-1-imu1"
    imu = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()
    assert api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]},
                      headers=api.h()).status_code == 201
    r = api.c.post(f"/api/units/{imu['serial']}/procedures", headers=api.h(),
                   json={"kind": "rate-table", "imu": imu_id, "table": "vehicle-1-table", "capture_s": 1.0,
                         "settle_s": SETTLE_S})
    assert r.status_code == 201, r.text
    p = api.run_to_end(r.json()["id"])
    cmp = p["result"]["simulator_truth"]
    assert cmp["sensor"] == "gyro"
    for key in ("bias", "matrix"):
        assert cmp[key]["max_abs_z"] <= 4.0, (key, cmp[key]["z"])
    sig = np.array(p["result"]["uncertainty"]["bias"])
    assert np.all(sig >= 0.9 * np.deg2rad(18.0 / 3600.0)), sig  # at least the data sheet's in-run stability


@pytest.fixture()
def fast_chamber(bench):  # noqa: F811
    """``serve --simulate`` with the chamber SPEED times faster than real time (the vehicle in it)."""
    from fastapi.testclient import TestClient

    url, tokens = bench
    with TestClient(thermal_app(url)) as c:
        yield Api(c, tokens)


def test_thermal_procedure_on_a_vehicle_imu_against_the_simulators_truth_then_written(fast_chamber):
    """Issue 18, thermal on a vehicle IMU: ``vehicle-1`` sits in ``chamber-1``; each IMU instance's die
    follows the air (15 C above it on instance 0, the board's heat) and its bias follows its truth's
    ``thermal`` polynomials. The run is held against that truth with the tolerance of the GX3-25's
    thermal test (6 of the fit's stated 1-sigma bands; tests/app/test_thermal_procedure.py says why),
    then the approved result is written into the PX4 (``TC_A0_*``, ``TC_G0_*``) and read back."""
    api = fast_chamber
    imu_id = "vehicle-1-imu0"
    imu = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()
    th_truth = imu["truth"]["thermal"]
    assert th_truth["reference_c"] == pytest.approx(40.0) and np.shape(th_truth["accel_bias_poly"]) == (3, 4)
    assert api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]},
                      headers=api.h()).status_code == 201
    r = api.c.post(f"/api/units/{imu['serial']}/procedures", headers=api.h(),
                   json={"kind": "thermal", "imu": imu_id, "chamber": "chamber-1",
                         "setpoints_c": [0, 10, 20, 30, 40, 50], "capture_s": 4, "settle_s": 0.5, "ramp_c_min": 10})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    api.act(pid, "ready")
    p = api.wait(pid, "done", "aborted", "awaiting_acceptance", timeout=thermal_wait_s)
    assert p["state"] == "done", p["message"]
    res = p["result"]
    names = {c["name"]: c for c in res["checks"]}
    for name in ("range", "stillness", "gravity", "temperature_rate", "setpoints"):
        assert names[name]["passed"], names[name]
    lo, hi = res["range_c"]
    assert 10.0 < lo < 20.0 and 60.0 < hi < 70.0, res["range_c"]  # the die: the air 0..50 C plus 15 C
    st = res["simulator_truth"]
    err = np.abs(np.asarray(st["error"]))
    sig = np.asarray(res["curve"]["sigma"])
    band = np.array([np.interp(st["temperature_c"], res["curve"]["temperature_c"], sig[:, i]) for i in range(6)]).T
    assert np.all(err <= 6.0 * band), (err / band).max(axis=0)
    var = np.asarray(st["true_variation"])
    print(f"vehicle thermal: die {lo:.1f}..{hi:.1f} C; max |error|/band {(err / band).max():.2f}; accel variation "
          f"{np.max(var[:3]) * 1e3:.2f}, max |error| {np.max(err[:, :3]) * 1e3:.3f} mm/s^2; gyro variation "
          f"{np.rad2deg(np.max(var[3:])) * 3600:.0f}, max |error| {np.rad2deg(np.max(err[:, 3:])) * 3600:.1f} deg/h")
    # the approved thermal calibration written into the PX4 and read back
    cid = p["calibration_id"]
    assert api.c.post(f"/api/calibrations/{cid}/approve", headers=api.h("supervisor")).status_code == 200
    r = api.c.post(f"/api/calibrations/{cid}/apply", json={"device": "vehicle-1"}, headers=api.h("supervisor"))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["verified"] and out["imu"] == imu_id, out
    assert {"TC_A_ENABLE", "TC_A0_ID", "TC_A0_X1_0", "TC_G0_X1_2", "TC_A0_TREF"} <= set(out["written"])
    ch = api.c.get("/api/devices/chamber-1", headers=api.h()).json()
    assert ch["state"]["setpoint_c"] == pytest.approx(25.0)


@pytest.fixture()
def vehicle_outside(monkeypatch):
    monkeypatch.setenv("IMULAB_SIMULATE_VEHICLE_IN_CHAMBER", "0")


def test_thermal_procedure_on_a_vehicle_imu_outside_the_chamber_is_refused_in_words(vehicle_outside, api):  # noqa: F811
    """IMULAB_SIMULATE_VEHICLE_IN_CHAMBER=0: the simulated chamber heats only the GX3-25 it holds, so a thermal
    run on the vehicle's IMU would stay at one temperature. The request is refused (422 naming ``chamber``
    and the unit it does hold), and nothing is stored: no unit's procedure is left behind."""
    imu_id = "vehicle-1-imu0"
    imu = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()
    assert api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]},
                      headers=api.h()).status_code == 201
    r = api.c.post(f"/api/units/{imu['serial']}/procedures", headers=api.h(),
                   json={"kind": "thermal", "imu": imu_id, "chamber": "chamber-1", "setpoints_c": [0, 20, 40],
                         "capture_s": 3, "settle_s": 0.5, "ramp_c_min": 10})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["field"] == "chamber" and "does not hold the IMU vehicle-1-imu0" in d["msg"] and "imu-1" in d["msg"]
    assert "vehicle-1-imu" not in d["msg"].split("heats only")[1].split(",")[0]
    assert api.c.get(f"/api/units/{imu['serial']}/procedures", headers=api.h()).json() == []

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

from imulab.app.exports import thermal as thermal_export
from imulab.core import thermal as core_thermal
from imulab.devices.mavproto import f32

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
    p = _thermal_run(api, imu_id, imu["serial"])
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
    out = _approve_and_apply(api, cid, imu_id)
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


@pytest.fixture()
def fast_chamber_ardupilot(monkeypatch, bench):  # noqa: F811
    """``fast_chamber`` with the simulated vehicle an ArduPilot (IMULAB_SIMULATE_AUTOPILOT)."""
    from fastapi.testclient import TestClient

    monkeypatch.setenv("IMULAB_SIMULATE_AUTOPILOT", "ardupilot")
    url, tokens = bench
    with TestClient(thermal_app(url)) as c:
        yield Api(c, tokens)


def _approve_and_apply(api, cid: int, imu_id: str) -> dict:
    """A supervisor approves calibration ``cid`` and writes it into vehicle-1; the verified answer."""
    assert api.c.post(f"/api/calibrations/{cid}/approve", headers=api.h("supervisor")).status_code == 200
    r = api.c.post(f"/api/calibrations/{cid}/apply", json={"device": "vehicle-1"}, headers=api.h("supervisor"))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["verified"] and out["imu"] == imu_id, out
    return out


def _thermal_run(api, imu_id: str, serial: str) -> dict:
    """The thermal procedure (0-50 C, 4 s captures) on ``imu_id``, run to its end; the procedure."""
    r = api.c.post(f"/api/units/{serial}/procedures", headers=api.h(),
                   json={"kind": "thermal", "imu": imu_id, "chamber": "chamber-1",
                         "setpoints_c": [0, 10, 20, 30, 40, 50], "capture_s": 4, "settle_s": 0.5, "ramp_c_min": 10})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    api.act(pid, "ready")
    p = api.wait(pid, "done", "aborted", "awaiting_acceptance", timeout=thermal_wait_s)
    assert p["state"] == "done", p["message"]
    return p


def _fit(res: dict, grid) -> tuple[np.ndarray, np.ndarray]:
    """A thermal result's bias(T) on ``grid`` (n, 6) and its stated 1-sigma band there."""
    c = np.vstack([res["accel"]["bias_poly"], res["gyro"]["bias_poly"]])
    b = core_thermal.poly_eval(c, np.asarray(grid) - res["reference_c"])
    sig = np.asarray(res["curve"]["sigma"])
    band = np.array([np.interp(grid, res["curve"]["temperature_c"], sig[:, i]) for i in range(6)]).T
    return b, band


@pytest.mark.slow  # two chamber runs (~90 s); its storage is the PX4 thermal test's, which both passes run
def test_thermal_on_an_ardupilot_imu_written_read_back_and_flat_after_the_write(fast_chamber_ardupilot):
    """Issue 18, ArduPilot: the thermal run on ``vehicle-1-imu0`` of an ArduPilot, held against the truth's
    ``thermal`` within 6 of the stated 1-sigma bands (as the PX4 test), approved and written as the
    ArduPilot export writes it: ``INS_TCAL1_ENABLE`` 1, ``TMIN``/``TMAX`` the calibrated range, the
    polynomial re-expanded about tmid = (TMIN + TMAX)/2 without its constant, times 1e6
    (``ACC1..3``, ``GYR1..3`` = 1st..3rd order), ``INS_ACC1_CALTEMP`` / ``INS_GYR1_CALTEMP`` with the
    offsets ``INS_ACCOFFS`` / ``INS_GYROFFS`` = bias there. Every value is read back from the vehicle
    and, evaluated with ArduPilot's arithmetic (TCal::correct_sensor), gives the fit's bias(T).

    Then the closed loop: the simulated vehicle corrects its published data with those parameters as
    ArduPilot does, so the same thermal run again sees what is left. Over the range both runs cover,
    that residual bias change is within 6 of the two runs' bands combined, against a raw change of
    many bands."""
    t_start = time.monotonic()
    api = fast_chamber_ardupilot
    imu_id = "vehicle-1-imu0"
    v = api.c.get("/api/devices/vehicle-1", headers=api.h()).json()
    assert v["autopilot"] == "ardupilot", v
    imu = api.c.get(f"/api/devices/{imu_id}", headers=api.h()).json()
    assert api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]},
                      headers=api.h()).status_code == 201
    p = _thermal_run(api, imu_id, imu["serial"])
    res, st = p["result"], p["result"]["simulator_truth"]
    err = np.abs(np.asarray(st["error"]))
    _, band = _fit(res, st["temperature_c"])
    assert np.all(err <= 6.0 * band), (err / band).max(axis=0)
    cid = p["calibration_id"]
    out = _approve_and_apply(api, cid, imu_id)
    # The names and values of the ArduPilot export, read back from the vehicle.
    text = api.c.get(f"/api/calibrations/{cid}/export", params={"format": "ardupilot"}, headers=api.h()).text
    exported = {n: float(x) for n, x in (ln.split(",") for ln in text.splitlines() if ln and not ln.startswith("#"))}
    names = {"INS_TCAL1_ENABLE", "INS_TCAL1_TMIN", "INS_TCAL1_TMAX", "INS_ACC1_CALTEMP", "INS_GYR1_CALTEMP"}
    names |= {f"INS_TCAL1_{s}{k}_{a}" for s in ("ACC", "GYR") for k in (1, 2, 3) for a in "XYZ"}
    names |= {f"INS_{s}OFFS_{a}" for s in ("ACC", "GYR") for a in "XYZ"}
    assert names <= set(exported) and names <= set(out["written"]), names - set(out["written"])
    held = api.c.get("/api/devices/vehicle-1/parameters", params={"refresh": "true"}, headers=api.h()).json()
    for name in names:
        assert held[name] == f32(exported[name]), (name, held[name], exported[name])
    assert held["INS_TCAL1_ENABLE"] == 1
    lo, hi = res["range_c"]
    assert held["INS_TCAL1_TMIN"] == f32(lo) and held["INS_TCAL1_TMAX"] == f32(hi)
    grid = np.linspace(lo, hi, 21)
    fitted, band1 = _fit(res, grid)
    for s, sl in (("accel", slice(0, 3)), ("gyro", slice(3, 6))):
        raw = np.zeros((len(grid), 3))  # ArduPilot's correction of a zero reading is -bias(T)
        back = thermal_export.ardupilot_apply(held, s, grid, raw)
        np.testing.assert_allclose(-back, fitted[:, sl], rtol=1e-5, atol=1e-6 * np.abs(fitted[:, sl]).max())
    # Flat after the write: the same run again measures the residual.
    p2 = _thermal_run(api, imu_id, imu["serial"])
    res2 = p2["result"]
    lo2, hi2 = max(lo, res2["range_c"][0]), min(hi, res2["range_c"][1])
    grid = np.linspace(lo2, hi2, 21)
    _, band1 = _fit(res, grid)
    resid, band2 = _fit(res2, grid)
    resid = resid - _fit(res2, [res2["reference_c"]])[0]
    bound = 6.0 * np.hypot(band1, band2)
    assert np.all(np.abs(resid) <= bound), (np.abs(resid) / bound).max(axis=0)
    raw_change = np.ptp(np.asarray(st["truth_change"]), axis=0)
    left = np.ptp(resid, axis=0)
    big = raw_change > 4 * bound.max(axis=0)
    assert big.any() and np.all(left[big] < raw_change[big] / 2), (left, raw_change)
    print(f"ardupilot thermal: die {lo:.1f}..{hi:.1f} C, max |error|/band {(err / band).max():.2f}; bias change "
          f"over the range raw accel {raw_change[:3].max() * 1e3:.2f} mm/s^2, gyro "
          f"{np.rad2deg(raw_change[3:].max()) * 3600:.0f} deg/h; after the write accel {left[:3].max() * 1e3:.3f} "
          f"mm/s^2, gyro {np.rad2deg(left[3:].max()) * 3600:.1f} deg/h (max |residual|/bound "
          f"{(np.abs(resid) / bound).max():.2f}); {time.monotonic() - t_start:.0f} s end to end")

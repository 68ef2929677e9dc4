"""A six-face, a rate-table and a thermal calibration of one vehicle IMU, written in either order, compose.

Both firmwares add the static offset and the thermal term (docs/vehicles.md §3.1); written over
REST into the simulated PX4 / ArduPilot (which applies them as the firmware does), the three
calibrations of the instance must leave its accel and gyro bias at zero at every temperature of
the thermal range, whichever was written first: the constant counted once (the six-face's and
the rate table's, measured at another die temperature than the thermal fit's reference).

The calibrations come from the instance's own error model (its truth): the static ones captured
at die temperature ``T_S``, the thermal one over a chamber run. The instance's scale change with
temperature is set to zero: neither firmware carries one, so what it leaves is not what this
test is about. What is left at T_S is each static calibration's own estimate error (the six-face's
within its stated sigma of the truth; the rate table's bias here also holds some of the unit's
g-sensitivity, which no firmware parameter carries); on top of it, at every temperature, the
thermal change must match within 5 x a bound of its sigma (sigma(T) + sigma(T_S), the fit's band).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imulab.core import sim as coresim
from imulab.devices import mavlink

SEED = 8
T_S = 30.0  # C: the die temperature of the static captures (the thermal fit's reference is the room die's)
SETPOINTS = [18.0, 30.0, 42.0, 54.0, 66.0]  # die temperatures of the chamber run


@pytest.fixture(params=["px4", "ardupilot"])
def vehicle(request, app, client):
    devs, fc = mavlink.connect_simulated(app.state.devices, seed=SEED, autopilot=request.param, imus=1,
                                         device_id="vehicle-c", table=False)
    x = fc.instances[0]
    zero = np.zeros((3, 4))
    x.thermal = dataclasses.replace(x.thermal, accel_scale_poly=zero, gyro_scale_poly=zero)
    yield fc
    app.state.devices.disconnect("vehicle-c")


def _post_approved(client, auth, path: str, body: dict) -> dict:
    r = client.post(path, json=body, headers=auth("fixture"))
    assert r.status_code == 201, r.text
    cal = r.json()
    r = client.post(f"/api/calibrations/{cal['id']}/approve", headers=auth("supervisor"))
    assert r.status_code == 200, r.text
    return cal


def _calibrations(client, auth, fc, serial: str) -> dict:
    """The instance's approved six-face (accel), rate-table (gyro) and thermal calibrations."""
    x = fc.instances[0]
    m, th = x.model, x.thermal
    rng = np.random.default_rng(SEED)
    da, dg = th.offsets([T_S])
    faces = coresim.six_face_captures(m, fs=100.0, seconds=2.0, rng=rng)
    accel = _post_approved(client, auth, f"/api/units/{serial}/accel-calibrations",
                           {"rate_hz": 100.0, "units": "m/s^2", "temperature_c": T_S,
                            "faces": {k: (v + da[0]).tolist() for k, v in faces.items()}})
    cases = []
    for roll, pitch in ((0.0, 0.0), (85.0, 0.0), (0.0, 85.0)):
        for rpm in (1, 6, 12, 18):
            for direction in ("cw", "ccw"):
                # whole revolutions (tests/app/test_gyro_api.py's cases): 60 s at 10 Hz
                _, g = coresim.rate_table_capture(m, roll, pitch, rpm, direction, fs=10.0, seconds=60.0, rng=rng)
                cases.append({"roll_deg": roll, "pitch_deg": pitch, "rpm": rpm, "direction": direction,
                              "samples": (g + dg[0]).tolist()})
    gyro = _post_approved(client, auth, f"/api/units/{serial}/gyro-calibrations",
                          {"rate_hz": 10.0, "units": "rad/s", "temperature_c": T_S, "cases": cases})
    runs = coresim.thermal_run(m, th, SETPOINTS, fs=1.0, capture_s=900.0, soak_s=2400.0, start_c=SETPOINTS[0],
                               rng=rng)
    thermal = _post_approved(client, auth, f"/api/units/{serial}/thermal-calibrations",
                             {"rate_hz": 1.0, "accel_units": "m/s^2", "gyro_units": "rad/s",
                              "segments": [{"face": r["face"], "temperature_c": r["die_c"].tolist(),
                                            "samples": r["samples"].tolist()} for r in runs]})
    return {"accel": accel, "gyro": gyro, "thermal": thermal}


def _change_sigma(thermal: dict, sensor: str, temps: np.ndarray) -> np.ndarray:
    """A bound on the 1-sigma of the fit's bias change from T_S to each of ``temps`` (n, 3):
    sigma(T) + sigma(T_S), from the fit's 1-sigma band (``details.curve``, full covariance)."""
    curve = thermal["details"]["curve"]
    grid, sig = np.asarray(curve["temperature_c"]), np.asarray(curve["sigma"])
    cols = slice(0, 3) if sensor == "accel" else slice(3, 6)
    at = np.column_stack([np.interp(np.append(temps, T_S), grid, sig[:, c]) for c in range(cols.start, cols.stop)])
    return at[:-1] + at[-1]


@pytest.mark.parametrize("order", [("accel", "gyro", "thermal"), ("thermal", "accel", "gyro")])
def test_static_and_thermal_written_in_either_order_compose(client, auth, vehicle, order):
    fc = vehicle
    imu = client.get("/api/devices/vehicle-c-imu0", headers=auth()).json()
    serial = imu["serial"]
    r = client.post("/api/units", json={"serial": serial, "model": imu["model"]}, headers=auth("fixture"))
    assert r.status_code == 201, r.text
    cals = _calibrations(client, auth, fc, serial)
    lo, hi = cals["thermal"]["range_c"]
    temps = np.linspace(lo + 1.0, hi - 1.0, 9)
    raw_a, raw_g = fc.residual_bias(0, temps)
    for kind in order:
        r = client.post(f"/api/calibrations/{cals[kind]['id']}/apply", json={"device": "vehicle-c"},
                        headers=auth("supervisor"))
        assert r.status_code == 200, r.text
        assert r.json()["verified"] is True
    res_a, res_g = fc.residual_bias(0, temps)
    x = fc.instances[0]
    da, dg = x.thermal.offsets([T_S])
    # What each static calibration left at T_S (its own estimate's error), then the thermal change on top.
    own_a = x.model.accel.bias + da[0] - np.asarray(cals["accel"]["bias"])
    own_g = x.model.gyro.bias + dg[0] - np.asarray(cals["gyro"]["bias"])
    scale_a = np.asarray([fc.value(n) for n in _accel_scale_names(fc.autopilot)])
    tol_a = 5 * _change_sigma(cals["thermal"], "accel", temps) + 1e-6
    tol_g = 5 * _change_sigma(cals["thermal"], "gyro", temps) + 1e-7
    # The errors written away are many times the tolerance (a constant counted twice would show).
    assert np.abs(raw_a).max() > 50 * tol_a.max() and np.abs(raw_g).max() > 10 * tol_g.max()
    assert np.all(np.abs(res_a - scale_a * own_a) <= tol_a), (order, temps, res_a - scale_a * own_a, tol_a)
    assert np.all(np.abs(res_g - own_g) <= tol_g), (order, temps, res_g - own_g, tol_g)
    # The six-face's own error is within its stated sigma: the accel is right against the truth itself.
    assert np.all(np.abs(own_a) <= 5 * np.asarray(cals["accel"]["uncertainty"]["bias"]) + 1e-6), own_a
    print(f"{fc.autopilot} {'-'.join(order)}: over {lo:.0f}..{hi:.0f} C the thermal part leaves accel "
          f"{np.abs(res_a - scale_a * own_a).max() * 1e3:.3f} mm/s^2 (tolerance {tol_a.min() * 1e3:.3f}.."
          f"{tol_a.max() * 1e3:.3f}), gyro {np.rad2deg(np.abs(res_g - own_g).max()) * 3600:.2f} deg/h (tolerance "
          f"{np.rad2deg(tol_g.min()) * 3600:.2f}..{np.rad2deg(tol_g.max()) * 3600:.2f}); the static estimates' own "
          f"error at {T_S:g} C: accel {np.abs(own_a).max() * 1e3:.3f} mm/s^2, gyro "
          f"{np.rad2deg(np.abs(own_g).max()) * 3600:.1f} deg/h; before the writes: accel "
          f"{np.abs(raw_a).max() * 1e3:.1f} mm/s^2, gyro {np.rad2deg(np.abs(raw_g).max()) * 3600:.0f} deg/h")


def _accel_scale_names(autopilot: str) -> list[str]:
    return [f"CAL_ACC0_{a}SCALE" if autopilot == "px4" else f"INS_ACCSCAL_{a}" for a in "XYZ"]


def test_compose_rules_on_parameter_sets():
    """compose.py's rules on plain parameter sets: PX4's offsets are what remains after the thermal term in
    force; without it TREF records T_s; an ArduPilot without INS_ACCn_CALTEMP (no temperature calibration)
    gets the offsets alone; a thermal write keeps a static calibration in force and is 0 at its T_r."""
    from imulab.app.vehicles.compose import compose

    off = [("CAL_ACC0_XOFF", 0.1), ("CAL_ACC0_YOFF", -0.2), ("CAL_ACC0_ZOFF", 0.3)]
    px4 = {"CAL_ACC0_ID": 7, "TC_A_ENABLE": 1, "TC_A0_ID": 7, "TC_A0_TREF": 40.0, "TC_A0_TMIN": 10.0,
           "TC_A0_TMAX": 70.0, **{f"TC_A0_X{k}_{i}": (0.01 if k == 1 else 0.0) for k in range(4) for i in range(3)}}
    got = dict(compose(off, autopilot="px4", kind="accel", index=0, sensor_id=7, present=px4, temperature_c=30.0))
    assert got["CAL_ACC0_XOFF"] == pytest.approx(0.1 - 0.01 * (30.0 - 40.0)) and "TC_A0_TREF" not in got
    got = dict(compose(off, autopilot="px4", kind="accel", index=0, sensor_id=7, present={**px4, "TC_A_ENABLE": 0},
                       temperature_c=30.0))
    assert got["CAL_ACC0_XOFF"] == 0.1 and got["TC_A0_TREF"] == 30.0
    ap = [("INS_ACCOFFS_X", 0.1), ("INS_ACCOFFS_Y", 0.0), ("INS_ACCOFFS_Z", 0.0), ("INS_ACC1_CALTEMP", 30.0)]
    assert dict(compose(ap, autopilot="ardupilot", kind="accel", index=0, sensor_id=None, present={},
                        temperature_c=30.0)) == dict(ap[:3])
    th = {"reference_c": 40.0, "range_c": [10.0, 70.0], "order": 1,
          "accel": {"bias_poly": [[0.5, 0.01], [0.0, 0.0], [0.0, 0.0]]}, "gyro": {"bias_poly": [[0.0, 0.0]] * 3}}
    held = {"INS_ACCOFFS_X": 0.2, "INS_ACCOFFS_Y": 0.0, "INS_ACCOFFS_Z": 0.0, "INS_ACC1_CALTEMP": 25.0}
    wanted = [("INS_TCAL1_ENABLE", 1), ("INS_ACC1_CALTEMP", 40.0), ("INS_ACCOFFS_X", 0.5), ("INS_GYROFFS_X", 0.0),
              ("INS_GYR1_CALTEMP", 40.0)]
    got = dict(compose(wanted, autopilot="ardupilot", kind="thermal", index=0, sensor_id=None, present=held,
                       thermal=th))
    assert got == {"INS_TCAL1_ENABLE": 1, "INS_GYROFFS_X": 0.0, "INS_GYR1_CALTEMP": 40.0}  # accel kept, gyro not held

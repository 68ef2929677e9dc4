"""Vehicles over REST: parameters, and an approved calibration written into a simulated PX4 / ArduPilot and verified.

The simulated flight controller speaks MAVLink 2 on UDP 127.0.0.1 and is read by the real
driver (imulab.devices.mavlink). The calibration comes from six-face captures of the
vehicle IMU's own error model (its truth), so the parameters written are that IMU's.
"""

from __future__ import annotations

import numpy as np
import pytest

from imulab.core import sim as coresim
from imulab.devices import mavlink
from imulab.devices.mavproto import f32

SEED = 5


@pytest.fixture(params=["px4", "ardupilot"])
def vehicle(request, app, client):
    """(vehicle device dict, simulator) connected into the app's device manager."""
    devs, fc = mavlink.connect_simulated(app.state.devices, seed=SEED, autopilot=request.param, imus=2,
                                         device_id="vehicle-9", table=False)
    yield devs, fc
    try:
        app.state.devices.disconnect("vehicle-9")
    except KeyError:
        pass


def _calibrate(client, auth, imu: dict, fc, instance: int, approve: bool = True) -> dict:
    """An accel calibration of the IMU instance (registered as a unit under its serial), approved."""
    serial = imu["serial"]
    r = client.post("/api/units", json={"serial": serial, "model": imu["model"]}, headers=auth("fixture"))
    assert r.status_code in (201, 409), r.text
    model = fc.instances[instance].model
    faces = coresim.six_face_captures(model, fs=100.0, seconds=2.0, rng=np.random.default_rng(1))
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": 100.0, "units": "m/s^2", "faces": {k: v.tolist() for k, v in faces.items()}},
                    headers=auth("fixture"))
    assert r.status_code == 201, r.text
    cal = r.json()
    if approve:
        r = client.post(f"/api/calibrations/{cal['id']}/approve", headers=auth("supervisor"))
        assert r.status_code == 200, r.text
    return cal


def _export_values(client, auth, cal_id: int, autopilot: str) -> dict:
    r = client.get(f"/api/calibrations/{cal_id}/export", params={"format": autopilot}, headers=auth())
    assert r.status_code == 200, r.text
    out = {}
    for line in r.text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        if autopilot == "px4":
            p = line.split("\t")
            out[p[2]] = float(p[3])
        else:
            n, v = line.split(",")
            out[n] = float(v)
    return out


def test_vehicle_listed_with_its_imus_and_parameters(client, auth, vehicle):
    devs, fc = vehicle
    v = devs[0]
    r = client.get("/api/devices/vehicle-9", headers=auth("fixture"))
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["kind"] == "vehicle" and d["autopilot"] == fc.autopilot and d["simulated"] is True
    assert d["imus"] == ["vehicle-9-imu0", "vehicle-9-imu1"]
    assert set(d["truth"]) == set(d["imus"])
    imu = client.get("/api/devices/vehicle-9-imu1", headers=auth()).json()
    assert imu["kind"] == "imu" and imu["status"] == "streaming" and imu["vehicle"] == "vehicle-9"
    np.testing.assert_allclose(imu["truth"]["accel"]["bias"], fc.instances[1].model.accel.bias)
    r = client.get("/api/devices/vehicle-9/parameters", headers=auth("technician"))
    assert r.status_code == 200
    p = r.json()
    assert len(p) == len(fc.params)
    for name, (value, _) in fc.params.items():
        assert p[name] == pytest.approx(value), name  # integers decoded from either encoding
    # The vehicle of an IMU instance answers for it; a non-vehicle is a 422 naming the device.
    assert client.get("/api/devices/vehicle-9-imu0/parameters", headers=auth()).json() == p
    assert client.get("/api/devices/no-such/parameters", headers=auth()).status_code == 404
    assert v["id"] == "vehicle-9"


def test_apply_writes_the_export_values_verifies_and_keeps_previous(client, auth, vehicle):
    devs, fc = vehicle
    imu = client.get("/api/devices/vehicle-9-imu1", headers=auth()).json()
    cal = _calibrate(client, auth, imu, fc, 1)
    before = {k: v for k, (v, _) in fc.params.items()}
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["verified"] is True and out["imu"] == "vehicle-9-imu1"
    exported = _export_values(client, auth, cal["id"], fc.autopilot)
    if fc.autopilot == "px4":  # the export names IMU 0; instance 1 is CAL_ACC1_*, with its device id
        renamed = {k.replace("CAL_ACC0_", "CAL_ACC1_"): v for k, v in exported.items()}
        assert out["written"][0] == "CAL_ACC1_ID"
        assert fc.value("CAL_ACC1_ID") == fc.instances[1].devid
    else:
        renamed = {k.replace("INS_ACCOFFS_", "INS_ACC2OFFS_").replace("INS_ACCSCAL_", "INS_ACC2SCAL_"): v
                   for k, v in exported.items()}
    for name, value in renamed.items():
        assert name in out["written"]
        assert fc.value(name) == f32(value), name  # the vehicle holds the export's value, to float32
        assert out["previous"][name] == pytest.approx(before[name])
    # The truth after the vehicle's calibration: accel bias gone to the estimate's accuracy (a few 1e-4 m/s^2).
    corrected = fc.corrected_truth(1)["accel"]
    assert np.max(np.abs(corrected["bias"])) < 5e-3
    # Audit: who wrote what to which vehicle.
    r = client.get("/api/audit", params={"unit": imu["serial"]}, headers=auth("supervisor"))
    entries = [e for e in r.json() if e["action"] == "calibration.apply"]
    assert len(entries) == 1
    assert entries[0]["detail"]["vehicle"] == "vehicle-9" and entries[0]["detail"]["outcome"] == "verified"
    assert entries[0]["detail"]["previous"] == out["previous"]


def test_apply_refuses_drafts_roles_and_the_wrong_vehicle(client, auth, vehicle):
    devs, fc = vehicle
    imu = client.get("/api/devices/vehicle-9-imu0", headers=auth()).json()
    draft = _calibrate(client, auth, imu, fc, 0, approve=False)
    before = dict(fc.stats)
    r = client.post(f"/api/calibrations/{draft['id']}/apply", json={"device": "vehicle-9"}, headers=auth("admin"))
    assert r.status_code == 409 and "draft" in r.json()["detail"]
    for role in ("technician", "fixture"):
        r = client.post(f"/api/calibrations/{draft['id']}/apply", json={"device": "vehicle-9"}, headers=auth(role))
        assert r.status_code == 403
    # A calibration of a unit that is not on this vehicle: 422 naming device.
    r = client.post("/api/units", json={"serial": "OTHER-1", "model": "x"}, headers=auth("fixture"))
    faces = coresim.six_face_captures(coresim.ImuModel.gx3_25(2), fs=100.0, seconds=1.0, rng=np.random.default_rng(2))
    cal = client.post("/api/units/OTHER-1/accel-calibrations", headers=auth("fixture"),
                      json={"rate_hz": 100.0, "units": "m/s^2", "faces": {k: v.tolist() for k, v in faces.items()}}).json()
    assert client.post(f"/api/calibrations/{cal['id']}/approve", headers=auth("supervisor")).status_code == 200
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "device"
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "nope"}, headers=auth("supervisor"))
    assert r.status_code == 404
    assert fc.stats["param_sets"] == before["param_sets"]  # nothing reached the vehicle


def test_a_refused_parameter_is_named_and_the_others_rolled_back(client, auth, vehicle):
    devs, fc = vehicle
    imu = client.get("/api/devices/vehicle-9-imu0", headers=auth()).json()
    cal = _calibrate(client, auth, imu, fc, 0)
    refused = "CAL_ACC0_YOFF" if fc.autopilot == "px4" else "INS_ACCOFFS_Y"
    rounded = "CAL_ACC0_ZSCALE" if fc.autopilot == "px4" else "INS_ACCSCAL_Z"
    fc.refuse.add(refused)
    fc.round_to[rounded] = 2
    before = {k: v for k, (v, _) in fc.params.items()}
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9-imu0"},
                    headers=auth("supervisor"))
    assert r.status_code == 409, r.text
    d = r.json()["detail"]
    assert {x["name"] for x in d["not_taken"]} == {refused, rounded}
    assert refused in d["msg"] and rounded in d["msg"]
    assert d["rolled_back"] is True
    # Everything as before (the rounded one holds its rounded value: the vehicle's own choice, reported).
    for name, value in before.items():
        if name != rounded:
            assert fc.value(name) == pytest.approx(value), name


def test_link_lost_mid_write_is_never_a_success(client, auth, vehicle):
    devs, fc = vehicle
    imu = client.get("/api/devices/vehicle-9-imu0", headers=auth()).json()
    cal = _calibrate(client, auth, imu, fc, 0)
    fc.silent_after_sets = fc.stats["param_sets"] + 2  # the radio drops out after two writes
    link = client.app.state.devices.stream("vehicle-9")
    link.heartbeat_timeout_s = 1.0
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 409, r.text
    d = r.json()["detail"]
    assert d["outcome"] == "link_lost" and "lost" in d["msg"]
    assert len(d["previous"]) == len(d["not_confirmed"]) >= 3
    fc.set_silent(False)
    assert link.wait_status(("streaming",), 10.0) == "streaming"
    # Undone when it answers again: what the write may have left is not known, so previous goes back as is.
    r = client.post(f"/api/vehicles/writes/{d['write_id']}/undo", headers=auth("supervisor"))
    assert r.status_code == 200 and r.json()["undoes"] == d["write_id"], r.text
    assert all(fc.value(n) == f32(v) for n, v in d["previous"].items())


def test_connect_a_vehicle_by_its_mavlink_link(app, client, auth):
    from imulab.devices.sim_fc import SimulatedFlightController

    with SimulatedFlightController(8, autopilot="ardupilot", imus=1) as fc:
        r = client.post("/api/devices", json={"kind": "vehicle", "port": fc.url}, headers=auth("technician"))
        assert r.status_code == 201, r.text
        d = r.json()
        assert d["kind"] == "vehicle" and d["autopilot"] == "ardupilot" and d["simulated"] is False
        assert len(d["imus"]) == 1 and client.get(f"/api/devices/{d['imus'][0]}", headers=auth()).status_code == 200
        assert client.post("/api/devices", json={"kind": "vehicle", "port": fc.url}, headers=auth("fixture")).status_code == 403
        client.delete(f"/api/devices/{d['id']}", headers=auth("technician"))
        assert client.get(f"/api/devices/{d['imus'][0]}", headers=auth()).status_code == 404  # it went with its vehicle
    for bad in ("http://example.com:80", "udp:1.2.3.4", "relative/path", "tcp:somewhere.example.com:5760"):
        r = client.post("/api/devices", json={"kind": "vehicle", "port": bad}, headers=auth("technician"))
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "port", (bad, r.text)


def test_the_record_of_a_write_undoes_it(client, auth, vehicle, session_factory):
    """Issue 18 bullet 4, "the previous values kept in the record so the write can be undone": the stored
    ``vehicle_writes`` row holds what was sent, read back and replaced; writing its ``previous`` back (as a
    ground station would) leaves the vehicle's parameters and its correction exactly as before the write."""
    from imulab.app.vehicles.models import VehicleWrite

    devs, fc = vehicle
    imu = client.get("/api/devices/vehicle-9-imu0", headers=auth()).json()
    cal = _calibrate(client, auth, imu, fc, 0)
    before = {k: v for k, (v, _) in fc.params.items()}
    bias_before = fc.residual_bias(0, [40.0])[0]
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 200, r.text
    out = r.json()
    with session_factory() as s:
        row = s.get(VehicleWrite, out["write_id"])
        assert row.calibration_id == cal["id"] and row.outcome == "verified" and row.actor
        assert row.device == "vehicle-9" and row.imu_device == "vehicle-9-imu0" and row.autopilot == fc.autopilot
        assert row.written == out["written"] and row.previous == out["previous"]
        previous = dict(row.previous)
    assert all(fc.value(n) == f32(out["values"][n]) for n in out["written"])
    assert np.abs(fc.residual_bias(0, [40.0])[0]).max() < 0.05 * np.abs(bias_before).max()  # the write took
    link = client.app.state.devices.stream("vehicle-9")
    for name, value in previous.items():
        assert link.set_param(name, value).ok, name
    assert link.status == "streaming"
    assert {k: v for k, (v, _) in fc.params.items()} == before
    np.testing.assert_array_equal(fc.residual_bias(0, [40.0])[0], bias_before)


def _params(client, auth) -> dict:
    r = client.get("/api/devices/vehicle-9/parameters", headers=auth("technician"))
    assert r.status_code == 200, r.text
    return r.json()


def _undo(client, auth, write_id: int, role: str = "supervisor", **body):
    return client.post(f"/api/vehicles/writes/{write_id}/undo", json=body or None, headers=auth(role))


def _applied(client, auth, fc) -> tuple[dict, dict, dict, dict]:
    """(IMU 0's device, its approved calibration, the parameters before, the verified write's answer)."""
    imu = client.get("/api/devices/vehicle-9-imu0", headers=auth()).json()
    cal = _calibrate(client, auth, imu, fc, 0)
    before = _params(client, auth)
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 200, r.text
    return imu, cal, before, r.json()


def test_undo_restores_the_previous_values_and_an_undo_of_the_undo_reapplies(client, auth, vehicle):
    devs, fc = vehicle
    imu, cal, before, first = _applied(client, auth, fc)
    applied = _params(client, auth)
    assert applied != before
    r = _undo(client, auth, first["write_id"])
    assert r.status_code == 200, r.text
    undo = r.json()
    assert undo["verified"] is True and undo["undoes"] == first["write_id"]
    assert _params(client, auth) == before  # exactly the values from before the write
    assert {k: v for k, (v, _) in fc.params.items()} == pytest.approx(before)
    assert undo["previous"] == {n: applied[n] for n in first["written"]}  # an undo keeps what it replaced
    # Twice: refused in words, nothing sent.
    sets = fc.stats["param_sets"]
    r = _undo(client, auth, first["write_id"])
    assert r.status_code == 409 and f"undone already (by write {undo['write_id']})" in r.json()["detail"]
    assert fc.stats["param_sets"] == sets
    # The lab record: newest first, who undid what.
    r = client.get("/api/devices/vehicle-9/writes", headers=auth("technician"))
    assert r.status_code == 200, r.text
    listed = r.json()
    assert [w["id"] for w in listed] == [undo["write_id"], first["write_id"]]
    assert listed[1]["undone_by"] == undo["write_id"] and listed[0]["undoes"] == first["write_id"]
    assert listed[1]["calibration_kind"] == "accel" and listed[0]["actor"] and listed[0]["outcome"] == "verified"
    assert client.get("/api/devices/vehicle-9-imu0/writes", headers=auth()).json() == listed
    # The undo of the undo writes the calibration's values again.
    r = _undo(client, auth, undo["write_id"], role="admin")
    assert r.status_code == 200, r.text
    assert _params(client, auth) == applied
    r = client.get("/api/audit", params={"unit": imu["serial"]}, headers=auth("supervisor"))
    undos = [e for e in r.json() if e["action"] == "calibration.undo"]
    assert sorted(e["detail"]["undoes"] for e in undos) == [first["write_id"], undo["write_id"]]
    assert all(e["detail"]["vehicle"] == "vehicle-9" and e["actor"] for e in undos)


def test_undo_refuses_a_vehicle_changed_since_unless_forced_and_checks_roles(client, auth, vehicle):
    devs, fc = vehicle
    _, cal, before, first = _applied(client, auth, fc)
    wid = first["write_id"]
    for role in ("technician", "fixture"):
        assert _undo(client, auth, wid, role=role).status_code == 403
    assert _undo(client, auth, 987654).status_code == 404
    # Someone changes one of the written parameters (a ground station): the undo is refused, naming it.
    changed = "CAL_ACC0_XOFF" if fc.autopilot == "px4" else "INS_ACCOFFS_X"
    assert client.app.state.devices.stream("vehicle-9").set_param(changed, 0.25).ok
    sets = fc.stats["param_sets"]
    r = _undo(client, auth, wid)
    assert r.status_code == 409, r.text
    d = r.json()["detail"]
    assert d["outcome"] == "changed_since" and changed in d["msg"] and [x["name"] for x in d["changed"]] == [changed]
    assert fc.stats["param_sets"] == sets and fc.value(changed) == f32(0.25)  # nothing written
    r = _undo(client, auth, wid, force=True)
    assert r.status_code == 200, r.text
    assert r.json()["previous"][changed] == pytest.approx(0.25)
    assert _params(client, auth) == before
    # A write that did not take has nothing to undo.
    fc.refuse.add(changed)
    r = client.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-9"}, headers=auth("supervisor"))
    assert r.status_code == 409 and r.json()["detail"]["outcome"] == "not_taken", r.text
    r = _undo(client, auth, r.json()["detail"]["write_id"])
    assert r.status_code == 409 and "cannot be undone" in r.json()["detail"]


def test_an_undo_the_vehicle_refuses_is_rolled_back_and_can_be_tried_again(client, auth, vehicle):
    devs, fc = vehicle
    _, _, before, first = _applied(client, auth, fc)
    applied = _params(client, auth)
    refused = "CAL_ACC0_YOFF" if fc.autopilot == "px4" else "INS_ACCOFFS_Y"
    fc.refuse.add(refused)
    r = _undo(client, auth, first["write_id"])
    assert r.status_code == 409, r.text
    d = r.json()["detail"]
    assert d["outcome"] == "not_taken" and [x["name"] for x in d["not_taken"]] == [refused] and d["rolled_back"] is True
    assert _params(client, auth) == applied  # the others written back: the vehicle as the write left it
    fc.refuse.discard(refused)
    r = _undo(client, auth, first["write_id"])  # a refused undo did not undo it
    assert r.status_code == 200, r.text
    assert _params(client, auth) == before

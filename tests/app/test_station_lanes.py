"""A station and an API server in relay mode: vehicles and the thermal procedure across processes.

Issue 13 part 2: each device belongs to one process (the station), and what a
browser asks of it through any API process reaches it there. Here, with one
``imulab station --simulate`` (GX3-25, rate table, GPS, chamber, and the
simulated PX4 flight controller, as ``serve --simulate``) and one
``imulab serve --relay``:

* a vehicle's parameters are read, and an approved calibration written into
  it and verified, by the station (the API process has no MAVLink link);
* a guided thermal procedure created through the API process runs in the
  station (its chamber is the station's), and its progress (stages, live
  temperatures) and result reach the API process.

PostgreSQL only. Both tests share one station and one API server (module
fixture) to keep the startup cost once. Every wait is a deadline of
``IMULAB_E2E_STARTUP_S``, never a timed assert.
"""

from __future__ import annotations

import contextlib
import os
import uuid

import httpx
import numpy as np
import pytest

from imulab.core import sim as coresim
from tests.app.test_multiprocess import Proc, _wait, pg_only
from tests.conftest import empty_database
from tests.e2e.conftest import STARTUP_S, _free_port

pytestmark = pg_only

CHAMBER_SPEED = 900.0  # thermal seconds per real second: a thermal run of three setpoints in well under a minute


def _tokens(url: str) -> dict[str, dict]:
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    upgrade(url)
    engine = make_engine(url)
    out = {}
    try:
        with make_sessionmaker(engine)() as s:
            for role in ("technician", "supervisor", "fixture"):
                _, token = create_token(s, role=role, name=f"lanes-{role}")
                out[role] = {"Authorization": f"Bearer {token}"}
            s.commit()
    finally:
        engine.dispose()
    return out


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """(API client base URL, tokens by role, processes): one station and one relay API on a new database."""
    stack = contextlib.ExitStack()
    url = stack.enter_context(empty_database(tmp_path_factory.mktemp("lanes-db")))
    workdir = tmp_path_factory.mktemp("lanes")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "IMULAB_DEMOS": "0", "IMULAB_SIMULATE_SEED": "7",
           "IMULAB_SIMULATE_CHAMBER_SPEED": str(CHAMBER_SPEED), "IMULAB_SIMULATE_AUTOPILOT": "px4"}
    env.pop("IMULAB_DATABASE_URL", None)
    procs: list[Proc] = []
    try:
        tokens = _tokens(url)
        procs.append(Proc("station", ["station", "--simulate", "--database", url, "--name", "lanes"], workdir, env))
        port = _free_port()
        procs.append(Proc("api", ["serve", "--relay", "--host", "127.0.0.1", "--port", str(port), "--database", url],
                          workdir, env))
        base = f"http://127.0.0.1:{port}"
        _wait("the API server", lambda: httpx.get(f"{base}/api/ready", timeout=5).status_code == 200, procs,
              timeout=2 * STARTUP_S)
        yield base, tokens, procs
    finally:
        for p in reversed(procs):
            p.stop()
        stack.close()


def _streaming(client, procs, device_id: str) -> dict:
    return _wait(f"{device_id} streaming", lambda: next(
        (d for d in client.get("/api/devices").json() if d["id"] == device_id and d["status"] == "streaming"), None),
        procs)


def test_vehicle_parameters_and_apply_through_the_station(bench):
    base, tokens, procs = bench
    c = httpx.Client(base_url=base, headers=tokens["technician"], timeout=120)
    vehicle = _streaming(c, procs, "vehicle-1")
    assert vehicle["kind"] == "vehicle" and vehicle["station"] == "lanes" and vehicle["autopilot"] == "px4"
    imu = _streaming(c, procs, "vehicle-1-imu1")
    # Parameters: as last heard, and read again from the vehicle (refresh), through the station.
    r = c.get("/api/devices/vehicle-1/parameters")
    assert r.status_code == 200, r.text
    params = r.json()
    assert len(params) == vehicle["parameter_count"] and "CAL_ACC1_XOFF" in params
    assert c.get("/api/devices/vehicle-1-imu1/parameters", params={"refresh": True}).json() == params
    # What is not a vehicle answers as in one process, without asking the station.
    assert c.get("/api/devices/no-such/parameters").status_code == 404
    r = c.get("/api/devices/imu-1/parameters")
    assert r.status_code == 422 and "not a vehicle" in r.text and "vehicle-1" in r.text
    # An approved accel calibration of the vehicle's IMU 1 written into it and verified by the station.
    serial = imu["serial"]
    assert c.post("/api/units", json={"serial": serial, "model": imu["model"]}).status_code == 201
    faces = coresim.six_face_captures(coresim.ImuModel.gx3_25(3), fs=100.0, seconds=2.0,
                                      rng=np.random.default_rng(1))
    r = c.post(f"/api/units/{serial}/accel-calibrations", headers=tokens["fixture"],
               json={"rate_hz": 100.0, "units": "m/s^2", "faces": {k: v.tolist() for k, v in faces.items()}})
    assert r.status_code == 201, r.text
    cal = r.json()
    r = c.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-1"}, headers=tokens["supervisor"])
    assert r.status_code == 409 and "draft" in r.json()["detail"], r.text  # the station's refusal, as in one process
    assert c.post(f"/api/calibrations/{cal['id']}/approve", headers=tokens["supervisor"]).status_code == 200
    assert c.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-1"}).status_code == 403
    r = c.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-1"}, headers=tokens["supervisor"])
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["verified"] is True and out["imu"] == "vehicle-1-imu1" and out["device"] == "vehicle-1"
    assert out["written"][0] == "CAL_ACC1_ID" and "CAL_ACC1_XOFF" in out["written"]
    now = c.get("/api/devices/vehicle-1/parameters", params={"refresh": True}).json()
    for n in out["written"]:
        assert now[n] == pytest.approx(out["values"][n], rel=1e-6), n  # what the vehicle holds now
        assert out["previous"][n] == pytest.approx(params[n]), n
    # The station kept the audit entry: who wrote what to which vehicle.
    r = c.get("/api/audit", params={"unit": serial}, headers=tokens["supervisor"])
    entries = [e for e in r.json() if e["action"] == "calibration.apply"]
    assert len(entries) == 1 and entries[0]["actor"] == "lanes-supervisor"
    assert entries[0]["detail"]["vehicle"] == "vehicle-1" and entries[0]["detail"]["outcome"] == "verified"
    # Undone through the station too: the values from before the write, and the undo in the record.
    r = c.post(f"/api/vehicles/writes/{out['write_id']}/undo", headers=tokens["supervisor"])
    assert r.status_code == 200 and r.json()["undoes"] == out["write_id"], r.text
    now = c.get("/api/devices/vehicle-1/parameters", params={"refresh": True}).json()
    assert all(now[n] == pytest.approx(params[n]) for n in out["written"])
    assert c.get("/api/devices/vehicle-1/writes").json()[1]["undone_by"] == r.json()["write_id"]


def test_thermal_procedure_runs_in_the_station(bench):
    base, tokens, procs = bench
    c = httpx.Client(base_url=base, headers=tokens["fixture"], timeout=60)
    _streaming(c, procs, "imu-1")
    serial = f"TH-{uuid.uuid4().hex[:8]}"
    assert c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201
    r = c.post(f"/api/units/{serial}/procedures",
               json={"kind": "thermal", "imu": "imu-1", "chamber": "chamber-1", "setpoints_c": [10, 30, 50],
                     "capture_s": 2, "settle_s": 0.5, "ramp_c_min": 10})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    assert r.json()["state"] == "awaiting_operator"
    assert c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}).status_code == 200
    seen = []

    def finished():
        p = c.get(f"/api/procedures/{pid}").json()
        seen.append(p)
        if p["state"] == "aborted":
            pytest.fail(f"procedure {pid} aborted: {p['message']}")
        return p if p["state"] == "done" else None

    p = _wait(f"thermal procedure {pid} to finish", finished, procs, timeout=2 * STARTUP_S, every=0.2)
    # The station's runner reported through the channel: stages, live chamber and unit temperatures.
    stages = {s["thermal"]["stage"] for s in seen if s["thermal"]["stage"]}
    assert "capturing" in stages, stages
    live = [s["live"] for s in seen if s.get("live") and s["live"].get("chamber")]
    assert live and all("imu_c" in lv and "setpoint_c" in lv["chamber"] for lv in live)
    assert [s["status"] for s in p["steps"]] == ["accepted"] * 3
    assert p["calibration_id"] and len(p["thermal"]["points"]) == 3
    cal = c.get(f"/api/calibrations/{p['calibration_id']}").json()
    assert cal["kind"] == "thermal" and cal["status"] == "draft"
    # The station's chamber went back to the end temperature.
    ch = _wait("the chamber at its end temperature", lambda: (lambda d: d if d["state"]["setpoint_c"] == 25.0 else None)(
        c.get("/api/devices/chamber-1").json()), procs)
    assert ch["station"] == "lanes"

"""The guided thermal procedure over REST against the simulated chamber and unit (docs/contract.md: thermal).

The simulated chamber runs ``SPEED`` times faster than real time (its air, and
the unit's case and sensor lags with it); the IMU still streams in real time,
so captures are a few seconds. Accuracy is judged against the simulator's
truth (``truth.thermal``) with the tolerance the fit itself states (its
1-sigma band) plus the noise of the short captures, never a fixed number.
"""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from imulab.app.procedures import thermal_plan as tp

SEED = 11
SPEED = 900.0
WAIT_S = 180.0  # a loaded machine: generous, the run itself takes ~30 s


def _make_app(url: str, speed: float = SPEED):
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    return create_app(Settings(database_url=url, simulate=True, simulate_seed=SEED, simulate_chamber_speed=speed))


@pytest.fixture()
def bench(fresh_database):
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    try:
        with make_sessionmaker(eng)() as s:
            _, token = create_token(s, role="fixture", name="rig-thermal")
            s.commit()
    finally:
        eng.dispose()
    return fresh_database, {"Authorization": f"Bearer {token}"}


class Api:
    def __init__(self, client, headers):
        self.c, self.h = client, headers

    def unit(self) -> str:
        serial = f"TH-{uuid.uuid4().hex[:8]}"
        r = self.c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=self.h)
        assert r.status_code == 201, r.text
        return serial

    def create(self, serial, **body):
        body = {"kind": "thermal", "imu": "imu-1", "chamber": "chamber-1", "capture_s": 3, "settle_s": 0.5,
                "ramp_c_min": 10, **body}
        return self.c.post(f"/api/units/{serial}/procedures", json=body, headers=self.h)

    def get(self, pid):
        r = self.c.get(f"/api/procedures/{pid}", headers=self.h)
        assert r.status_code == 200, r.text
        return r.json()

    def act(self, pid, action, expect=200):
        r = self.c.post(f"/api/procedures/{pid}/actions", json={"action": action}, headers=self.h)
        assert r.status_code == expect, r.text
        return r.json()

    def wait(self, pid, pred, what, timeout=WAIT_S):
        end = time.monotonic() + timeout
        seen = []
        while True:
            p = self.get(pid)
            seen.append(p)
            if pred(p):
                return p, seen
            if p["state"] in ("done", "aborted", "awaiting_acceptance") and not pred(p):
                pytest.fail(f"procedure {pid} ended ({p['state']}: {p['message']}) before {what}")
            if time.monotonic() > end:
                pytest.fail(f"procedure {pid}: no {what} in {timeout} s: {p['state']} step {p['step']['index']}: "
                            f"{p['message']} / live {p.get('live')}")
            time.sleep(0.1)


@pytest.fixture()
def api(bench):
    from fastapi.testclient import TestClient

    url, headers = bench
    with TestClient(_make_app(url)) as c:
        yield Api(c, headers)


# ---------------------------------------------------------------- plans (no devices)
def test_plans_and_the_estimated_end():
    steps = tp.setpoint_plan([-10, 25, 60], ["-z", "+z"], 60)
    assert [s["label"] for s in steps] == ["-10 C, -z up", "-10 C, +z up", "25 C, -z up", "25 C, +z up",
                                           "60 C, -z up", "60 C, +z up"]
    assert [s["soak"] for s in steps] == [True, False] * 3  # the second face at a setpoint does not soak again
    ramp = tp.ramp_plan([10, 30, 10], "-z", 60, 5)
    assert [s.get("trigger_c") for s in ramp] == [None, 15, 20, 25, None, 25, 20, 15, None]
    assert [s["soak"] for s in ramp] == [True, False, False, False, True, False, False, False, True]
    assert ramp[1]["chamber_c"] == 30 and ramp[5]["chamber_c"] == 10
    # ETA: ramp |dT| / rate + soak per soaked step, chamber time / speed, plus the real-time captures
    plan = tp.setpoint_plan([0, 20], ["-z"], 10)
    eta = tp.eta_s(plan, current=0, todo={0, 1}, state="positioning", start_c=20, ramp_c_min=2, speed=60,
                   soak_s=1200, elapsed_s=0)
    assert eta == pytest.approx((20 / 2 * 60 + 1200 + 20 / 2 * 60 + 1200) / 60 + 20)
    later = tp.eta_s(plan, current=1, todo={1}, state="capturing", start_c=20, ramp_c_min=2, speed=60,
                     soak_s=1200, captured_s=4)
    assert later == pytest.approx(6)
    assert tp.soak_estimate_s([]) == tp.DEFAULT_SOAK_S and tp.soak_estimate_s([100, 300, 200]) == 200


# ---------------------------------------------------------------- the run against the truth
def test_thermal_run_recovers_the_simulator_truth_and_stores_the_calibration(api):
    serial = api.unit()
    r = api.create(serial, setpoints_c=[0, 10, 20, 30, 40, 50], capture_s=4)
    assert r.status_code == 201, r.text
    p = r.json()
    pid = p["id"]
    assert p["kind"] == "thermal" and p["state"] == "awaiting_operator" and p["chamber"] == "chamber-1"
    assert p["step"]["total"] == 6 and p["plan"][0]["setpoint_c"] == 0
    assert "chamber" in p["message"] and "/api" not in p["message"]
    assert p["thermal"]["eta_s"] > 0 and p["thermal"]["estimated_end"]
    api.act(pid, "ready")
    p, seen = api.wait(pid, lambda p: p["state"] == "done", "finish")
    # progress was reported along the way: stages in words, a falling ETA, the live temperatures
    stages = {s["thermal"]["stage"] for s in seen if s["thermal"]["stage"]}
    assert "capturing" in stages and stages & {"ramping", "soaking"}, stages
    live = [s["live"] for s in seen if s.get("live") and s["live"].get("chamber")]
    assert live and all("imu_c" in lv and "setpoint_c" in lv["chamber"] for lv in live)
    assert any(len(lv["trace"]["t"]) > 2 for lv in live)
    etas = [s["thermal"]["eta_s"] for s in seen if s["thermal"]["eta_s"] is not None]
    assert etas[-1] < etas[0]
    assert all(s["status"] == "accepted" for s in p["steps"])
    assert len(p["thermal"]["points"]) == 6
    # the verdict of the morning: stored as a draft thermal calibration, every check shown
    cid = p["calibration_id"]
    assert cid and f"#{cid}" in p["message"]
    cal = api.c.get(f"/api/calibrations/{cid}", headers=api.h).json()
    assert cal["kind"] == "thermal" and cal["status"] == "draft"
    res = p["result"]
    names = {c["name"]: c for c in res["checks"]}
    for name in ("range", "stillness", "gravity", "temperature_rate", "setpoints"):
        assert names[name]["passed"], names[name]
    assert cal["accel"]["bias_poly"] == res["accel"]["bias_poly"] and cal["reference_c"] == res["reference_c"]
    # against the truth: the change of bias with temperature over the calibrated range
    st = res["simulator_truth"]
    assert st is not None
    err = np.abs(np.asarray(st["error"]))
    # tolerance: the fit's stated 1-sigma band, at 6 sigma: 21 correlated grid points on each of 6
    # channels, and a band estimated from six short captures, whose wander between setpoints it sees
    # only through 2 degrees of freedom of lack of fit (heavier tails than a normal; measured max
    # |error|/sigma 0.2-3.0 over 18 channel-runs of bench/thermal_procedure.py, once 5.5)
    sig = np.asarray(res["curve"]["sigma"])
    band = np.array([np.interp(st["temperature_c"], res["curve"]["temperature_c"], sig[:, i]) for i in range(6)]).T
    assert np.all(err <= 6.0 * band), (err / band).max(axis=0)
    # where the bias moves by more than 120 bands (usually the x accelerometer of this unit), the
    # errors allowed above leave < 10 % of the variation: the criterion. Whether a channel
    # qualifies depends on the noise of the run (4 s captures), so none may qualify.
    frac = np.asarray(st["residual_fraction"], dtype=float)
    true_var = np.asarray(st["true_variation"])
    big = true_var > 120 * band.max(axis=0)
    assert np.all(frac[big] <= 0.10), (frac, true_var, band.max(axis=0))
    # the chamber went back to the end temperature for the morning
    ch = api.c.get("/api/devices/chamber-1", headers=api.h).json()
    assert ch["state"]["setpoint_c"] == pytest.approx(25.0)


def test_create_is_validated_and_stores_nothing(api):
    serial = api.unit()
    cases = [
        ({"chamber": None}, "chamber"),
        ({"chamber": "imu-1"}, "chamber"),
        ({"setpoints_c": [20, 25]}, "setpoints_c"),
        ({"setpoints_c": [0, 0, 40]}, "setpoints_c"),
        ({"setpoints_c": [0, 500]}, "setpoints_c[1]"),
        ({"table": "rate-table-1"}, "table"),
        ({"mode": "ramp", "ramp_c_min": 5}, "ramp_c_min"),
        ({"mode": "ramp", "ramp_c_min": 0.5, "faces": ["-z", "+z"]}, "faces"),
        ({"ramp_step_c": 5}, "ramp_step_c"),
        ({"faces": ["-z", "-z"]}, "faces"),
    ]
    for extra, field in cases:
        body = {"setpoints_c": [0, 20, 40], **extra}
        body = {k: v for k, v in body.items() if v is not None}
        if extra.get("chamber", "x") is None:
            r = api.c.post(f"/api/units/{serial}/procedures",
                           json={"kind": "thermal", "imu": "imu-1", "setpoints_c": [0, 20, 40]}, headers=api.h)
        else:
            r = api.create(serial, **body)
        assert r.status_code == 422, (extra, r.text)
        assert any(d["field"] == field for d in r.json()["detail"]), (extra, r.json())
    # thermal fields on another kind
    r = api.c.post(f"/api/units/{serial}/procedures", json={"kind": "six-face", "imu": "imu-1",
                                                            "setpoints_c": [0, 40]}, headers=api.h)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "setpoints_c", r.text
    assert api.c.get(f"/api/units/{serial}/procedures", headers=api.h).json() == []


def test_abort_sends_the_chamber_home_and_frees_it(api):
    serial = api.unit()
    pid = api.create(serial, setpoints_c=[60, 0], end_c=22).json()["id"]
    api.act(pid, "ready")
    api.wait(pid, lambda p: p["state"] == "positioning" and (p.get("live") or {}).get("chamber"), "live chamber")
    busy = api.create(serial, setpoints_c=[0, 40])
    assert busy.status_code == 409, busy.text
    p = api.act(pid, "abort")
    assert p["state"] == "aborted"
    ch = api.c.get("/api/devices/chamber-1", headers=api.h).json()
    assert ch["state"]["setpoint_c"] == pytest.approx(22.0)
    assert api.create(serial, setpoints_c=[0, 40]).status_code == 201


def test_restart_resumes_at_the_current_setpoint(bench):
    """A power cut mid-run: the restarted server soaks the same setpoint again and finishes the run."""
    from fastapi.testclient import TestClient

    url, headers = bench
    with TestClient(_make_app(url)) as c:
        a = Api(c, headers)
        serial = a.unit()
        pid = a.create(serial, setpoints_c=[10, 25, 40], capture_s=2).json()["id"]
        a.act(pid, "ready")
        p, _ = a.wait(pid, lambda p: p["step"]["index"] == 1 and p["state"] == "positioning", "step 2")
        done_before = [s["status"] for s in p["steps"]]
    assert done_before[0] == "accepted"
    with TestClient(_make_app(url)) as c:
        a = Api(c, headers)
        p = a.get(pid)
        assert p["state"] == "positioning" and p["step"]["index"] == 1, (p["state"], p["step"])
        assert p["steps"][0]["status"] == "accepted"
        assert "restarted" in p["message"].lower()
        p, _ = a.wait(pid, lambda p: p["state"] == "done", "finish after the restart")
        assert [s["status"] for s in p["steps"]] == ["accepted"] * 3
        events = [e["action"] for e in c.get(f"/api/procedures/{pid}/events", headers=headers).json()]
        assert "resume" in events and events[-1] == "finish"

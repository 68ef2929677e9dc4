"""Guided procedures over REST (docs/contract.md §2.4), driven like a production fixture against the simulated bench.

The app runs with its own engine on a fresh database of the backend under test
(SQLite file or PostgreSQL), not the rolled-back connection of the other app
tests: the procedure runners are threads with their own sessions, as in the
service. The simulated 3DM-GX3-25 streams in real time at 200 Hz, so captures
are kept short (capture_s = 1 s, settle_s = 0.5 s).
"""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from imulab.app.procedures import detect, plans
from imulab.core import earth, ratetable

SEED = 11
CAPTURE_S = 1.0
SETTLE_S = 0.25
WAIT_S = 20.0


# ---------------------------------------------------------------- fixtures
def _make_app(url: str):
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    return create_app(Settings(database_url=url, simulate=True, simulate_seed=SEED))


@pytest.fixture()
def bench(fresh_database):
    """(url, tokens by role): a migrated fresh database."""
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    tokens = {}
    try:
        with make_sessionmaker(eng)() as s:
            for role in ("fixture", "technician", "supervisor"):
                _, tokens[role] = create_token(s, role=role, name=f"{role}-ann")
            s.commit()
    finally:
        eng.dispose()
    return fresh_database, tokens


@pytest.fixture()
def api(bench):
    from fastapi.testclient import TestClient

    url, tokens = bench
    with TestClient(_make_app(url)) as c:
        yield Api(c, tokens)


class Api:
    def __init__(self, client, tokens, role="fixture"):
        self.c, self.tokens, self.role = client, tokens, role

    def h(self, role=None):
        return {"Authorization": f"Bearer {self.tokens[role or self.role]}"}

    @property
    def app(self):
        return self.c.app

    def unit(self) -> str:
        serial = f"GX3-{uuid.uuid4().hex[:8]}"
        r = self.c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=self.h())
        assert r.status_code == 201, r.text
        return serial

    def create(self, serial, **body):
        body = {"kind": "six-face", "imu": "imu-1", "capture_s": CAPTURE_S, "settle_s": SETTLE_S, **body}
        return self.c.post(f"/api/units/{serial}/procedures", json=body, headers=self.h())

    def get(self, pid):
        r = self.c.get(f"/api/procedures/{pid}", headers=self.h())
        assert r.status_code == 200, r.text
        return r.json()

    def act(self, pid, action, expect=200, **extra):
        r = self.c.post(f"/api/procedures/{pid}/actions", json={"action": action, **extra}, headers=self.h())
        assert r.status_code == expect, r.text
        return r.json()

    def wait(self, pid, *states, timeout=WAIT_S, step=None):
        end = time.monotonic() + timeout
        while True:
            p = self.get(pid)
            if p["state"] in states and (step is None or p["step"]["index"] == step):
                return p
            assert p["state"] not in ("aborted",) or "aborted" in states, p["message"]
            if time.monotonic() > end:
                pytest.fail(f"procedure {pid} did not reach {states} (step {step}) in {timeout} s: {p['state']} "
                            f"step {p['step']['index']}: {p['message']} / live {p.get('live')}")
            time.sleep(0.05)

    def run_to_end(self, pid):
        """ready at every step until the result is shown; returns the procedure in awaiting_acceptance."""
        while True:
            p = self.wait(pid, "awaiting_operator", "reviewing", "awaiting_acceptance")
            if p["state"] == "awaiting_acceptance":
                return p
            if p["state"] == "reviewing":
                assert all(c["passed"] for c in p["checks"]), p["checks"]
            self.act(pid, "ready")


def _truth(api):
    return api.app.state.devices.get("imu-1")["truth"]


# ---------------------------------------------------------------- pure parts
def test_plans_order_and_revolutions():
    six = plans.six_face_plan(10.0)
    assert [s["face"] for s in six] == ["-z", "+z", "+y", "-y", "+x", "-x"]
    assert sorted(s["face"] for s in six) == sorted(earth.FACES)
    # Consecutive pairs are one turn-over apart (opposite faces).
    for a, b in zip(six[::2], six[1::2]):
        assert np.allclose(earth.FACE_UP[a["face"]], -earth.FACE_UP[b["face"]])

    rt = plans.rate_table_plan(60.0)
    cases = [(s["case"]["roll_deg"], s["case"]["pitch_deg"], s["case"]["rpm"], s["case"]["direction"]) for s in rt]
    std = [(c.roll_deg, c.pitch_deg, c.rpm, c.direction) for c in ratetable.standard_cases()]
    assert len(cases) == 24 and sorted(cases) == sorted(std)
    mounts = [(c[0], c[1]) for c in cases]
    assert sum(s["remount"] for s in rt) == 3  # the first mounting and two re-mounts
    assert sum(a != b for a, b in zip(mounts, mounts[1:])) == 2
    # The cw/ccw partners of each rate follow each other (the bias must not wander between them);
    # the sense reverses only inside a pair.
    for a, b in zip(rt[::2], rt[1::2]):
        assert a["case"]["rpm"] == b["case"]["rpm"] and a["case"]["direction"] != b["case"]["direction"]
        assert (a["case"]["roll_deg"], a["case"]["pitch_deg"]) == (b["case"]["roll_deg"], b["case"]["pitch_deg"])
    assert sum(s["reverse"] for s in rt) == 12 and all(s["reverse"] for s in rt[1::2])
    # 60 s is a whole number of turns at every standard rate.
    assert [s["revolutions"] for s in rt[:8:2]] == [1, 6, 12, 18]
    assert all(s["capture_s"] == pytest.approx(60.0) for s in rt)
    # Shorter than one turn: kept, marked partial; longer: rounded up to whole turns.
    assert plans.revolutions(20.0, 1.0) == (20.0, None)
    secs, n = plans.revolutions(25.0, 6.0)
    assert (n, secs) == (3, pytest.approx(30.0))


def test_detection_rules():
    rng = np.random.default_rng(1)
    g = earth.G0
    still_g = rng.normal(0, 0.004, (200, 3))
    step = plans.six_face_plan(1.0)[4]  # +x up
    on_x = np.array([g, 0.05, -0.1]) + rng.normal(0, 0.005, (200, 3))
    assert detect.status("six-face", step, on_x, still_g).ok
    on_y = np.array([0.0, g, 0.0]) + rng.normal(0, 0.005, (200, 3))
    st = detect.status("six-face", step, on_y, still_g)
    assert not st.ok and "+y up" in st.message and "+x up" in st.message
    shaking = on_x + rng.normal(0, 0.5, (200, 3))  # a hand: ~50 mg
    st = detect.status("six-face", step, shaking, still_g)
    assert not st.ok and "moving" in st.message
    leaning = np.array([g * np.cos(0.35), g * np.sin(0.35), 0.0]) + rng.normal(0, 0.005, (200, 3))  # 20 deg
    st = detect.status("six-face", step, leaning, still_g)
    assert not st.ok and "leans" in st.message

    # A still capture passes every check; one knocked half-way fails stillness and drift
    # (the drift limit comes from the noise inside each third, which a jump cannot inflate).
    checks, summary = detect.step_checks("six-face", step, on_x, still_g, missing=0, expected=200)
    assert all(c["passed"] for c in checks), checks
    assert summary["face"] == "+x" and summary["n"] == 200
    knocked = on_x.copy()
    knocked[120:] += [0.0, 0.3, 0.0]  # tilted by ~2 deg for the last 40 %
    checks, _ = detect.step_checks("six-face", step, knocked, still_g, missing=5, expected=205)
    by = {c["name"]: c["passed"] for c in checks}
    assert by == {"face": True, "stillness": False, "drift": False, "continuity": False}, checks

    case_step = next(s for s in plans.rate_table_plan(1.0) if s["label"] == "level, 6 rpm ccw")
    up = earth.up_vector(0, 0)
    accel = g * up + rng.normal(0, 0.005, (200, 3))
    ref = ratetable.reference_rate(0, 0, 6, "ccw")
    assert detect.status("rate-table", case_step, accel, ref + still_g).ok
    st = detect.status("rate-table", case_step, accel, -ref + still_g)
    assert not st.ok and "Reverse" in st.message
    st = detect.status("rate-table", case_step, accel, 2 * ref + still_g)
    assert not st.ok and "turns at 12.0" in st.message and "needs 6 rpm" in st.message
    st = detect.status("rate-table", case_step, accel, still_g)
    assert not st.ok and "not turning" in st.message
    rolled = g * earth.up_vector(85, 0) + rng.normal(0, 0.005, (200, 3))
    st = detect.status("rate-table", case_step, rolled, ref + still_g)
    assert not st.ok and "not mounted level" in st.message


# ---------------------------------------------------------------- REST
def test_six_face_end_to_end_agrees_with_the_simulator(api):
    serial = api.unit()
    r = api.create(serial)
    assert r.status_code == 201, r.text
    p = r.json()
    pid = p["id"]
    assert p["state"] == "awaiting_operator" and p["actions"] == ["ready", "abort"]
    assert p["step"] | {} and p["step"]["index"] == 0 and p["step"]["total"] == 6
    assert p["step"]["label"] == "-z up" and p["step"]["instruction"]
    assert p["step"]["positioner"] == "simulated fixture"
    assert p["operator"] == p["created_by"] == "fixture-ann"

    # A long poll answers when the state moves on (here: the capture of step 1 starts, then ends).
    p = api.act(pid, "ready")
    known = f"{p['state']}:{p['step']['index']}:{p['step']['attempt']}"
    r = api.c.get(f"/api/procedures/{pid}", params={"known": known, "wait_s": 5}, headers=api.h())
    assert r.status_code == 200 and r.json()["state"] in ("capturing", "reviewing"), r.text
    r = api.c.get(f"/api/procedures/{pid}", params={"known": "nonsense", "wait_s": 1}, headers=api.h())
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "known"

    p = api.run_to_end(pid)
    assert p["progress"] == {"steps_done": 6, "total": 6, "fraction": 1.0}
    assert p["calibration_id"] is None and p["result"] is not None  # reviewed before it is stored
    assert api.c.get(f"/api/units/{serial}/calibrations", headers=api.h()).json() == []

    done = api.act(pid, "ready")  # a fixture that only knows ready/retake/abort stores it with ready
    assert done["state"] == "done" and done["actions"] == []
    cal = api.c.get(f"/api/calibrations/{done['calibration_id']}", headers=api.h()).json()
    assert cal["kind"] == "accel" and cal["unit"] == serial and cal["status"] == "draft"
    assert cal["created_by"] == "fixture-ann" and cal["passed"]
    assert [c["label"] for c in cal["captures"]] == list(earth.FACES)
    # The certificate names the procedure and the devices, and says the data were simulated.
    cert = api.c.get(f"/api/calibrations/{cal['id']}/certificate", headers=api.h()).text
    assert "not recorded</span>" not in cert.split("<h2>3. Equipment</h2>")[1].split("<h2>")[0]
    assert f"guided six-face accelerometer calibration procedure #{pid}" in cert
    dev = api.c.get(f"/api/devices/{done['imu']}", headers=api.h()).json()
    assert f"serial {dev['serial']}" in cert and f"firmware {dev['firmware']}" in cert
    assert "SIMULATED DATA." in cert and "(SIMULATED)" in cert

    # Within the stated uncertainty of the simulator's truth. The stated sigma is
    # the 1-sigma of a t-distributed error (core.calibration.six_face); 4 sigma
    # keeps a single element inside with p > 0.99 even at the floor of 3 dof.
    truth = _truth(api)["accel"]
    for key in ("bias", "matrix"):
        est, sig = np.array(cal[key]), np.array(cal["uncertainty"][key])
        err = est - np.array(truth[key])
        assert np.all(np.abs(err) <= 4 * sig), (key, err / sig)
    assert done["result"]["simulator_truth"]["bias"]["max_abs_z"] <= 4

    # The same numbers as the REST endpoint gives for the same captures (same code path).
    from imulab.app.procedures import repository

    with api.app.state.sessionmaker() as s:
        caps = {c.label: repository.samples(c) for c in repository.captures(s, pid) if c.status == "accepted"}
    faces = {f"{lab.split()[0]}": caps[lab][:, 1:4].tolist() for lab in caps}
    r = api.c.post(f"/api/units/{serial}/accel-calibrations", headers=api.h(),
                   json={"rate_hz": done["rate_hz"], "units": "m/s^2", "faces": faces})
    assert r.status_code == 201, r.text
    assert r.json()["inputs_sha256"] == cal["inputs_sha256"]
    assert np.allclose(r.json()["matrix"], cal["matrix"], rtol=0, atol=1e-15)

    # Every transition is logged with its actor.
    ev = api.c.get(f"/api/procedures/{pid}/events", headers=api.h()).json()
    assert ev[0]["action"] == "create" and ev[-1]["to_state"] == "done"
    assert {e["actor"] for e in ev} == {"fixture-ann", "imulab"}
    assert sum(e["action"] == "captured" for e in ev) == 6
    lst = api.c.get(f"/api/units/{serial}/procedures", headers=api.h()).json()
    assert [x["id"] for x in lst] == [pid] and lst[0]["calibration_id"] == done["calibration_id"]


def _wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)


def test_wrong_face_is_detected_then_a_failed_capture_is_retaken(api):
    serial = api.unit()
    # settle_s 1 s: time to put the unit on a wrong face after the fixture placed it, before a capture starts.
    pid = api.create(serial, settle_s=1.0).json()["id"]
    fixture = api.app.state.devices.fixture("imu-1")
    api.act(pid, "ready")
    api.wait(pid, "reviewing", step=0)
    api.act(pid, "ready")  # -> positioning of +z; the simulated fixture turns the unit
    _wait_for(lambda: fixture.state()["face"] == "+z")
    fixture.set_face("+y")  # ... and the operator put it on the wrong face
    time.sleep(0.6)
    p = api.get(pid)
    assert p["state"] == "positioning" and p["step"]["index"] == 1
    assert "+y up" in p["live"]["detection"]["message"] and not p["live"]["detection"]["ok"]
    fixture.set_face("+z")
    api.wait(pid, "capturing", step=1)
    fixture.set_face("-y")  # knocked over during the capture
    p = api.wait(pid, "reviewing", step=1)
    failed = {c["name"] for c in p["checks"] if not c["passed"]}
    assert failed & {"stillness", "drift", "face"}, p["checks"]
    assert p["steps"][1]["status"] == "failed" and p["actions"] == ["ready", "retake", "abort"]
    r = api.c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=api.h())
    assert r.status_code == 409 and "retake" in r.json()["detail"]
    p = api.act(pid, "retake")  # the fixture puts it back
    assert p["state"] == "positioning" and p["step"]["attempt"] == 2
    p = api.wait(pid, "reviewing", step=1)
    assert all(c["passed"] for c in p["checks"]) and p["steps"][1]["attempts"] == 2
    assert p["steps"][1]["status"] == "captured"
    # Retake while capturing starts the capture again.
    api.act(pid, "ready")
    api.wait(pid, "capturing", step=2)
    p = api.act(pid, "retake")
    assert p["state"] == "positioning" and p["step"]["index"] == 2
    api.act(pid, "abort")
    ev = [e["action"] for e in api.c.get(f"/api/procedures/{pid}/events", headers=api.h()).json()]
    assert ev.count("retake") == 2 and ev[-1] == "abort"


def test_abort_frees_the_imu_and_actions_are_checked(api):
    serial = api.unit()
    pid = api.create(serial).json()["id"]
    r = api.create(serial)
    assert r.status_code == 409 and f"procedure {pid}" in r.json()["detail"]
    r = api.c.post(f"/api/procedures/{pid}/actions", json={"action": "accept"}, headers=api.h())
    assert r.status_code == 409 and "nothing to accept" in r.json()["detail"]
    r = api.c.post(f"/api/procedures/{pid}/actions", json={"action": "retake"}, headers=api.h())
    assert r.status_code == 409
    r = api.c.post(f"/api/procedures/{pid}/actions", json={"action": "jump"}, headers=api.h())
    assert r.status_code == 422
    api.act(pid, "ready")
    api.wait(pid, "capturing", "reviewing")
    p = api.act(pid, "abort")
    assert p["state"] == "aborted" and p["actions"] == [] and p["finished_at"]
    r = api.c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=api.h())
    assert r.status_code == 409 and "aborted" in r.json()["detail"]
    assert api.create(serial).status_code == 201  # the IMU is free again
    audit = api.c.get(f"/api/audit?unit={serial}", headers=api.h("supervisor")).json()
    assert "procedure.abort" in {a["action"] for a in audit}


def test_create_is_validated(api):
    serial = api.unit()
    r = api.create(serial, imu="imu-9")
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "imu"
    r = api.create(serial, imu="rate-table-1")
    assert r.status_code == 422 and "not an IMU" in r.json()["detail"][0]["msg"]
    r = api.create(serial, table="rate-table-1")
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "table"
    r = api.create(serial, kind="rate-table")
    assert r.status_code == 422 and "simulated" in r.json()["detail"][0]["msg"]
    r = api.create(serial, capture_s=0.1)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "capture_s"
    r = api.create("NO-SUCH-UNIT")
    assert r.status_code == 404
    r = api.c.post(f"/api/units/{serial}/procedures", json={"kind": "six-face", "imu": "imu-1"})
    assert r.status_code == 401
    assert api.c.get("/api/procedures/999999", headers=api.h()).status_code == 404


def test_rate_table_steps_follow_the_table(api):
    serial = api.unit()
    r = api.create(serial, kind="rate-table", table="rate-table-1", settle_s=1.0)
    assert r.status_code == 201, r.text
    p = r.json()
    assert p["step"]["total"] == 24 and p["step"]["positioner"] == "simulated rate table"
    assert p["step"]["case"] == {"roll_deg": 0.0, "pitch_deg": 0.0, "rpm": 1.0, "direction": "ccw"}
    pid = p["id"]
    api.act(pid, "ready")  # the simulated table takes the case
    p = api.wait(pid, "reviewing", step=0)
    assert all(c["passed"] for c in p["checks"]), p["checks"]
    assert {c["name"] for c in p["checks"]} >= {"mounting", "rate", "steady"}
    assert p["steps"][0]["summary"]["rpm"] == pytest.approx(1.0, abs=0.1)
    table = api.app.state.devices.rate_table("rate-table-1")
    api.act(pid, "ready")  # step 2: 1 rpm cw, the partner of step 1
    _wait_for(lambda: table.state()["direction"] == "cw")
    table.set_case(0, 0, 1, "ccw")  # the technician did not reverse the table
    time.sleep(0.6)
    p = api.get(pid)
    assert p["state"] == "positioning" and "Reverse" in p["live"]["detection"]["message"]
    table.set_case(0, 0, 1, "cw")
    p = api.wait(pid, "reviewing", step=1)
    assert all(c["passed"] for c in p["checks"])
    # Left: the 22 steps after this one (this one is captured and only waits for ready).
    assert p["remaining_s"] == pytest.approx(sum(s["capture_s"] for s in p["plan"][2:]))
    p = api.act(pid, "abort")
    assert table.state()["rpm"] == 0  # the table is stopped at the end


def test_restart_resumes_at_the_step_it_was_on(bench):
    """The app is recreated on the same database (a restarted server); the procedure goes on where it was."""
    from fastapi.testclient import TestClient

    url, tokens = bench
    with TestClient(_make_app(url)) as c:
        a = Api(c, tokens, role="technician")
        serial = a.unit()
        pid = a.create(serial).json()["id"]
        for i in range(2):
            a.act(pid, "ready")
            a.wait(pid, "reviewing", step=i)
        a.act(pid, "ready")
        a.wait(pid, "capturing", step=2)  # killed in the middle of step 3's capture
    with TestClient(_make_app(url)) as c:
        a = Api(c, tokens, role="technician")
        p = a.get(pid)
        # On a loaded machine the resumed 1 s capture may already be over by the first read.
        assert p["state"] in ("positioning", "capturing", "reviewing") and p["step"]["index"] == 2
        assert p["steps"][0]["status"] == p["steps"][1]["status"] == "accepted"
        ev = c.get(f"/api/procedures/{pid}/events", headers=a.h()).json()
        # Handed back at the stop (one process, as a station does), then resumed at the start.
        back = [i for i, e in enumerate(ev) if e["action"] in ("server-stop", "resume")]
        assert back and ev[back[0]]["step_index"] == 2 and ev[back[0]]["detail"]["was"] == "capturing"
        assert ev[back[0]]["action"] == "server-stop" and any(e["action"] == "resume" for e in ev[back[0]:])
        p = a.wait(pid, "reviewing", step=2)  # re-placed and captured by itself
        a.act(pid, "ready")
        a.wait(pid, "reviewing", step=3)
    with TestClient(_make_app(url)) as c:  # restarted while reviewing: still reviewing, nothing lost
        a = Api(c, tokens, role="technician")
        p = a.get(pid)
        assert p["state"] == "reviewing" and p["step"]["index"] == 3
        p = a.run_to_end(pid)
        p = a.act(pid, "retake", step=0)  # at the end any step can be retaken
        assert p["state"] == "positioning" and p["step"]["index"] == 0 and p["result"] is None
        p = a.run_to_end(pid)
        assert p["steps"][0]["attempts"] == 2 and p["steps"][0]["status"] == "accepted"
        done = a.act(pid, "accept")
        assert done["state"] == "done" and done["operator"] == "technician-ann"
        truth = a.app.state.devices.get("imu-1")["truth"]["accel"]
        cal = c.get(f"/api/calibrations/{done['calibration_id']}", headers=a.h()).json()
        err = np.array(cal["bias"]) - truth["bias"]
        assert np.all(np.abs(err) <= 4 * np.array(cal["uncertainty"]["bias"]))

"""Batches (docs/batches.md): several units on one simulated fixture, one procedure, one result per unit.

The app runs ``--simulate --imus 3`` (three simulated 3DM-GX3-25s, seeds
SEED..SEED+2, each with its own truth) on a fresh database of the backend
under test, as tests/app/test_procedures.py does for one unit. Each slot's
result is held against its own unit's truth within the bound the server states
for it (``simulator_truth.bound``, procedures.service.agreement_bound): a
correct result stays inside with probability 0.999 over its 12 values, from
the Student-t tails of sigmas with few degrees of freedom (about 5 for six
faces, where a flat 4.5 sigma would fail a correct slot about once in 30).
Z_MAX stays as a floor-free fallback for results that state no bound.
"""

from __future__ import annotations

import numpy as np
import pytest

from .test_procedures import CAPTURE_S, SEED, SETTLE_S, Api, bench  # noqa: F401  (fixtures)

N = 3
Z_MAX = 4.5


def _make_app(url: str, imus: int = N, chamber_speed: float = 1.0):
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    return create_app(Settings(database_url=url, simulate=True, simulate_seed=SEED, simulate_imus=imus,
                               simulate_chamber_speed=chamber_speed))


@pytest.fixture()
def api(bench):  # noqa: F811
    from fastapi.testclient import TestClient

    url, tokens = bench
    with TestClient(_make_app(url)) as c:
        yield Api(c, tokens)


@pytest.fixture()
def hot(bench):  # noqa: F811
    """Two simulated units in one chamber running 900 times faster than real time (test_thermal_procedure.py)."""
    from fastapi.testclient import TestClient

    url, tokens = bench
    with TestClient(_make_app(url, imus=2, chamber_speed=900.0)) as c:
        yield Api(c, tokens)


def _create(api, slots, expect=201, headers=None, **body):
    body = {"kind": "six-face", "slots": slots, "capture_s": CAPTURE_S, "settle_s": SETTLE_S, **body}
    r = api.c.post("/api/procedures", json=body, headers={**api.h(), **(headers or {})})
    assert r.status_code == expect, r.text
    return r.json()


def _run(api, pid, retakes: int = 2):
    """ready at every step until the results are shown; a slot that lost records on the line (a loaded
    machine starves a pty reader now and then: the gap check sees it) or whose capture the calibration
    refused at the end (the core's drift limit on a 1 s capture is stricter than the step's) is retaken,
    only that slot, up to ``retakes`` times a step; any other failed check fails the test."""
    tries: dict[int, int] = {}
    while True:
        p = api.wait(pid, "awaiting_operator", "reviewing", "awaiting_acceptance")
        if p["state"] == "awaiting_acceptance":
            return p
        if p["state"] == "reviewing":
            bad = [s for s in p["slots"] if s["state"] not in ("captured", "dropped")]
            lost = all(c["name"] in ("continuity", "solver") or c["passed"] or c.get("severity") == "warning"
                       for s in bad for c in s["checks"])
            k = p["step"]["index"]
            if bad and lost and tries.get(k, 0) < retakes:
                tries[k] = tries.get(k, 0) + 1
                assert api.act(pid, "retake")["retake_scope"] == "failed"
                continue
            for s in bad:
                raise AssertionError((s["index"], s["state"], s["checks"]))
        api.act(pid, "ready")


def _bound(slot: dict) -> float:
    """The server's bound for this slot's |error| / sigma (follows the sigma's degrees of freedom)."""
    return float(((slot.get("result") or {}).get("simulator_truth") or {}).get("bound") or Z_MAX)


def _against_truth(cal: dict, truth: dict) -> float:
    """max |estimate - truth| / sigma over bias and matrix."""
    z = 0.0
    for key in ("bias", "matrix"):
        err = np.abs(np.array(cal[key]) - np.array(truth[key]))
        z = max(z, float(np.max(err / np.array(cal["uncertainty"][key]))))
    return z


def test_six_face_batch_one_calibration_per_unit_against_its_truth(api):
    serials = [api.unit() for _ in range(N)]
    slots = [{"serial": s, "imu": f"imu-{k + 1}"} for k, s in enumerate(serials)]
    p = _create(api, slots)
    assert p["batch"] and [s["serial"] for s in p["slots"]] == serials
    assert {s["state"] for s in p["slots"]} == {"awaiting_operator"}
    assert p["slots"][1]["live_url"] == "/api/devices/imu-2/live" and "drop" in p["actions"]
    truths = [api.app.state.devices.get(f"imu-{k + 1}")["truth"]["accel"] for k in range(N)]
    assert not np.allclose(truths[0]["bias"], truths[1]["bias"])  # different units
    p = _run(api, p["id"])
    assert {s["state"] for s in p["slots"]} == {"awaiting_acceptance"}
    for s in p["slots"]:
        assert s["result"]["simulator_truth"]["bias"]["max_abs_z"] is not None
    done = api.act(p["id"], "accept")
    assert done["state"] == "done" and done["calibration_id"] is None
    zs = []
    for k, s in enumerate(done["slots"]):
        assert s["state"] == "done" and s["calibration_id"]
        cal = api.c.get(f"/api/calibrations/{s['calibration_id']}", headers=api.h()).json()
        assert cal["unit"] == serials[k]
        assert cal["conditions"]["batch"] == {"procedure_id": p["id"], "slot": k, "slots": N}
        assert cal["conditions"]["imu_device"] == f"imu-{k + 1}"
        zs.append(_against_truth(cal, truths[k]) / _bound(p["slots"][k]))
    assert max(zs) <= 1.0, zs
    listed = api.c.get(f"/api/units/{serials[2]}/procedures", headers=api.h()).json()
    assert [q["id"] for q in listed] == [p["id"]] and listed[0]["serials"] == serials


def test_bad_slots_are_refused_naming_the_field_and_store_nothing(api):
    a, b = api.unit(), api.unit()
    before = len(api.c.get("/api/procedures", headers=api.h()).json())
    r = api.c.post("/api/procedures", headers=api.h(), json={"kind": "six-face", "slots": [
        {"serial": a, "imu": "imu-1"}, {"serial": "NO-SUCH-UNIT", "imu": "imu-2"}]})
    assert r.status_code == 404 and "NO-SUCH-UNIT" in r.text, r.text
    for slots, field in (([{"serial": a, "imu": "imu-1"}, {"serial": b, "imu": "imu-1"}], "slots[1].imu"),
                         ([{"serial": a, "imu": "imu-1"}, {"serial": a, "imu": "imu-2"}], "slots[1].serial"),
                         ([{"serial": a, "imu": "imu-9"}], "slots[0].imu"),
                         ([{"serial": a, "imu": "rate-table-1"}], "slots[0].imu")):
        r = api.c.post("/api/procedures", headers=api.h(), json={"kind": "six-face", "slots": slots})
        assert r.status_code == 422, r.text
        assert field in r.text, (field, r.text)
    r = api.c.post("/api/procedures", headers=api.h(), json={"kind": "six-face", "slots": []})
    assert r.status_code == 422 and "slots" in r.text
    assert len(api.c.get("/api/procedures", headers=api.h()).json()) == before


def test_idempotent_create_and_a_busy_imu(api):
    a, b = api.unit(), api.unit()
    slots = [{"serial": a, "imu": "imu-1"}, {"serial": b, "imu": "imu-2"}]
    key = {"Idempotency-Key": "batch-key-1"}
    p1 = _create(api, slots, headers=key)
    p2 = _create(api, slots, headers=key)
    assert p1["id"] == p2["id"]
    c = api.unit()
    r = api.c.post("/api/procedures", headers=api.h(), json={"kind": "six-face", "slots": [
        {"serial": c, "imu": "imu-2"}]})
    assert r.status_code == 409 and "imu-2" in r.text, r.text
    api.act(p1["id"], "abort")
    assert {s["state"] for s in api.get(p1["id"])["slots"]} == {"aborted"}


def test_retake_one_slot_then_drop_it_the_others_go_on(api):
    serials = [api.unit() for _ in range(N)]
    p = _create(api, [{"serial": s, "imu": f"imu-{k + 1}"} for k, s in enumerate(serials)])
    pid = p["id"]
    api.act(pid, "ready")
    p = api.wait(pid, "reviewing")
    first = [s["steps"][0]["capture_id"] for s in p["slots"]]
    assert p["retake_scope"] == "failed"
    p = api.act(pid, "retake", slot=2)
    assert [s["state"] for s in p["slots"]][:2] == ["captured", "captured"]
    p = api.wait(pid, "reviewing")
    again = [s["steps"][0]["capture_id"] for s in p["slots"]]
    assert again[:2] == first[:2] and again[2] != first[2]  # only slot 2 was captured again
    assert p["slots"][2]["steps"][0]["attempts"] == 2
    p = api.act(pid, "drop", slot=2, reason="cracked case")
    assert p["slots"][2]["state"] == "dropped" and p["slots"][2]["dropped"]["reason"] == "cracked case"
    api.act(pid, "drop", expect=409, slot=2)
    p = _run(api, pid)
    done = api.act(pid, "accept")
    assert [s["state"] for s in done["slots"]] == ["done", "done", "dropped"]
    assert done["slots"][2]["calibration_id"] is None
    cals = api.c.get(f"/api/units/{serials[2]}/calibrations", headers=api.h()).json()
    assert cals == []
    audit = api.c.get(f"/api/audit?unit={serials[2]}", headers=api.h("supervisor")).json()
    text = str(audit)
    assert "procedure.drop_slot" in text


def test_one_unit_procedure_is_the_one_slot_case(api):
    serial = api.unit()
    p = api.create(serial)
    assert p.status_code == 201, p.text
    p = p.json()
    assert not p["batch"] and len(p["slots"]) == 1 and p["slots"][0]["serial"] == serial
    api.act(p["id"], "abort")


def test_vehicle_imus_are_a_batch_of_three(api):
    """A three-IMU simulated flight controller calibrated as one batch (issue 18 item 3)."""
    v = api.c.get("/api/devices/vehicle-1", headers=api.h()).json()
    assert v["kind"] == "vehicle" and len(v["imus"]) == 3
    imus = [api.c.get(f"/api/devices/{i}", headers=api.h()).json() for i in v["imus"]]
    for imu in imus:
        r = api.c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]}, headers=api.h())
        assert r.status_code == 201, r.text
    p = _create(api, [{"serial": imu["serial"], "imu": imu["id"]} for imu in imus])
    assert p["step"]["positioner"] == "simulated fixture"
    _run(api, p["id"])
    done = api.act(p["id"], "accept")
    zs = []
    for imu, s in zip(imus, done["slots"]):
        assert s["state"] == "done"
        cal = api.c.get(f"/api/calibrations/{s['calibration_id']}", headers=api.h()).json()
        assert cal["unit"] == imu["serial"]
        zs.append(_against_truth(cal, imu["truth"]["accel"]) / _bound(s))
    assert max(zs) <= 1.0, zs


def test_thermal_batch_one_fit_per_unit_against_its_truth(hot):
    api = hot
    serials = [api.unit() for _ in range(2)]
    p = _create(api, [{"serial": s, "imu": f"imu-{k + 1}"} for k, s in enumerate(serials)], kind="thermal",
                chamber="chamber-1", setpoints_c=[0, 10, 20, 30, 40, 50], capture_s=4, settle_s=0.5, ramp_c_min=10)
    pid = p["id"]
    assert p["chamber"] == "chamber-1" and len(p["slots"]) == 2
    api.act(pid, "ready")
    p = api.wait(pid, "done", timeout=240.0)
    for k, s in enumerate(p["slots"]):
        assert s["state"] == "done" and s["calibration_id"], s
        cal = api.c.get(f"/api/calibrations/{s['calibration_id']}", headers=api.h()).json()
        assert cal["kind"] == "thermal" and cal["unit"] == serials[k]
        assert cal["conditions"]["batch"]["slot"] == k
        res = s["result"]
        st = res["simulator_truth"]
        # tolerance: the fit's stated 1-sigma band at 6 sigma, as for one unit (test_thermal_procedure.py)
        err = np.abs(np.asarray(st["error"]))
        sig = np.asarray(res["curve"]["sigma"])
        band = np.array([np.interp(st["temperature_c"], res["curve"]["temperature_c"], sig[:, i])
                         for i in range(6)]).T
        assert np.all(err <= 6.0 * band), (k, (err / band).max(axis=0))
    assert {pt["slot"] for pt in p["thermal"]["points"]} == {0, 1}


def test_rate_table_batch_two_units_on_one_table(api):
    """Both units turn with the one simulated table; each slot's gyro result against its own truth."""
    serials = [api.unit() for _ in range(2)]
    p = _create(api, [{"serial": s, "imu": f"imu-{k + 1}"} for k, s in enumerate(serials)], kind="rate-table",
                table="rate-table-1")
    assert p["step"]["total"] == 24 and p["step"]["positioner"] == "simulated rate table"
    p = _run(api, p["id"])
    zs = [max(s["result"]["simulator_truth"][k]["max_abs_z"] for k in ("bias", "matrix")) / _bound(s)
          for s in p["slots"]]
    assert max(zs) <= 1.0, zs
    done = api.act(p["id"], "accept")
    assert [s["state"] for s in done["slots"]] == ["done", "done"]
    for k, s in enumerate(done["slots"]):
        cal = api.c.get(f"/api/calibrations/{s['calibration_id']}", headers=api.h()).json()
        assert cal["kind"] == "gyro" and cal["unit"] == serials[k]
    assert api.app.state.devices.rate_table("rate-table-1").state()["rpm"] == 0


def test_odd_bodies_and_actions_are_4xx_naming_the_field(api):
    a, b = api.unit(), api.unit()
    for body in ({"kind": "six-face", "slots": [{"serial": "bad\x00serial", "imu": "imu-1"}]},
                 {"kind": "six-face", "slots": [{"serial": a}]},
                 {"kind": "six-face", "slots": [{"serial": a, "imu": "imu-1", "extra": 1}]},
                 {"kind": "spin", "slots": [{"serial": a, "imu": "imu-1"}]},
                 {"kind": "six-face", "imu": "imu-1", "slots": [{"serial": a, "imu": "imu-1"}]},
                 {"kind": "six-face", "slots": [{"serial": a, "imu": "imu-1"}], "table": "rate-table-1"},
                 {"kind": "six-face", "slots": [{"serial": a, "imu": "imu-1"}], "setpoints_c": [0, 40]},
                 {"kind": "six-face", "slots": [{"serial": s, "imu": "imu-1"} for s in [a] * 33]}):
        r = api.c.post("/api/procedures", headers=api.h(), json=body)
        assert 400 <= r.status_code < 500, (body, r.text)
    p = _create(api, [{"serial": a, "imu": "imu-1"}, {"serial": b, "imu": "imu-2"}])
    r = api.c.post(f"/api/procedures/{p['id']}/actions", headers=api.h(), json={"action": "drop"})
    assert r.status_code == 422 and "slot" in r.text, r.text
    r = api.c.post(f"/api/procedures/{p['id']}/actions", headers=api.h(), json={"action": "drop", "slot": 5})
    assert r.status_code == 422 and "slot" in r.text, r.text
    p = api.act(p["id"], "drop", slot=0)
    p = api.act(p["id"], "drop", slot=1)
    assert p["state"] == "aborted" and [s["state"] for s in p["slots"]] == ["dropped", "dropped"]

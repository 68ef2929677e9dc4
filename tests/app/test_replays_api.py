"""POST /api/replays (docs/contract.md §2.3) with a simulated drive, the background path, uploads, bad input."""

from __future__ import annotations

import io

from datetime import datetime

import numpy as np
import pytest

from imulab.core import drives

TRAJ_KEYS = {"t", "lat_deg", "lon_deg", "alt_m", "velocity_ned", "rph_deg"}


@pytest.fixture(scope="module")
def drive():
    # A short drive: 20 s at rest, accelerate, turn, cruise (60 s at 50 Hz keeps the body small).
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.5), drives.Segment(15.0, yaw_rate_deg_s=6.0),
            drives.Segment(15.0)]
    return drives.simulate_drive(segs, fs=50.0, static_s=20.0, seed=3, yaw_deg=30.0,
                                 mounting_deg=(0.0, 0.0, 0.0))


def test_replay_returns_both_solutions(client, auth, drive):
    body = drive.to_request(with_yaw=True)
    body["compare"] = True
    body["truth"] = drive.truth.to_dict()
    r = client.post("/api/replays", json=body, headers=auth())
    assert r.status_code == 201, r.text
    res = r.json()
    assert res["status"] == "done"
    for name in ("ins", "ins_gps"):
        sol = res["solutions"][name]
        assert TRAJ_KEYS <= set(sol)
        assert len(sol["t"]) == len(sol["lat_deg"]) == len(sol["rph_deg"])
        assert len(sol["velocity_ned"][0]) == 3
    # Aided by GPS (2 m noise), the solution stays within a few metres of truth;
    # free inertial on a commercial-grade IMU drifts more.
    assert res["drift"]["ins_gps"]["horizontal_rms_m"] < 5.0
    assert res["drift"]["ins_gps"]["horizontal_rms_m"] < res["drift"]["ins"]["horizontal_max_m"] + 5.0
    assert {"raw", "denoised"} <= set(res["variants"])
    got = client.get(f"/api/replays/{res['id']}", params={"max_points": 200}, headers=auth()).json()
    assert len(got["solutions"]["ins"]["t"]) <= 200
    assert datetime.fromisoformat(got["finished_at"]) >= datetime.fromisoformat(got["created_at"])  # issue 15
    assert any(x["id"] == res["id"] for x in client.get("/api/replays", headers=auth()).json())


def test_long_replay_runs_as_job(client, auth, drive, monkeypatch):
    from imulab.app.replays import service

    monkeypatch.setattr(service, "INLINE_MAX_SAMPLES", 100)
    r = client.post("/api/replays", json=drive.to_request(with_yaw=True), headers=auth())
    assert r.status_code == 202, r.text
    got = client.get(f"/api/replays/{r.json()['id']}", headers=auth()).json()
    assert got["status"] == "done" and TRAJ_KEYS <= set(got["solutions"]["ins_gps"])
    # The page's long poll: a finished replay answers at once, with where the time went.
    waited = client.get(f"/api/replays/{r.json()['id']}", params={"wait_s": 1, "max_points": 100}, headers=auth())
    assert waited.status_code == 200 and waited.json()["status"] == "done"
    assert [p.split(";")[0] for p in waited.headers["server-timing"].split(", ")] == ["wait", "render"]
    too_long = client.get(f"/api/replays/{r.json()['id']}", params={"wait_s": 60}, headers=auth())
    assert too_long.status_code == 422 and "wait_s" in too_long.text


def test_upload_files(client, auth, drive):
    csv = "t,ax,ay,az,gx,gy,gz\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in drive.imu_samples())
    log = "\n".join(f"{t:.3f},{s}" for t, s in drive.nmea)
    init = drive.initial
    r = client.post("/api/replays/upload", headers=auth(),
                    files={"imu": ("drive.csv", io.BytesIO(csv.encode()), "text/csv"),
                           "nmea": ("drive.nmea", io.BytesIO(log.encode()), "text/plain")},
                    data={"lat_deg": init["lat_deg"], "lon_deg": init["lon_deg"], "alt_m": init["alt_m"],
                          "yaw_deg": init["yaw_deg"], "static_s": drive.static_s})
    assert r.status_code == 201, r.text
    assert r.json()["drift"]["ins_gps"]["vs_gps_rms_m"] < 10
    stages = [p.split(";")[0] for p in r.headers["server-timing"].split(", ")]
    assert stages[-3:] == ["read", "parse", "store"]  # ("form" too behind the request log middleware)


def _bad(client, auth, body, field):
    r = client.post("/api/replays", json=body, headers=auth())
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"].startswith(field), r.json()
    return r


def test_bad_times(client, auth, drive):
    body = drive.to_request()
    body["imu"]["samples"][10][0] = body["imu"]["samples"][9][0]
    _bad(client, auth, body, "imu")


def test_rate_mismatch(client, auth, drive):
    body = drive.to_request()
    body["imu"]["rate_hz"] = 200.0
    _bad(client, auth, body, "imu.rate_hz")


def test_nmea_outside_span(client, auth, drive):
    body = drive.to_request()
    body["nmea"].append([1e6, body["nmea"][-1][1]])
    _bad(client, auth, body, "nmea")


def test_initial_off_globe(client, auth, drive):
    body = drive.to_request()
    body["initial"]["lat_deg"] = 123.0
    _bad(client, auth, body, "initial")


def test_static_too_short(client, auth, drive):
    body = drive.to_request()
    body["static_s"] = 0.05
    _bad(client, auth, body, "static_s")


@pytest.mark.slow
def test_demo_drives_are_seeded_once(fresh_database):
    """A new database gets the study's two drives as replays (background jobs), only once."""
    import time

    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    with make_sessionmaker(eng)() as s:
        _, tok = create_token(s, role="technician", name="t")
        s.commit()
    eng.dispose()
    h = {"Authorization": f"Bearer {tok}"}
    settings = Settings(database_url=fresh_database, seed_demos=True, jobs_mode="thread")  # the server runs them
    with TestClient(create_app(settings)) as c:
        for _ in range(600):
            rows = c.get("/api/replays", headers=h).json()
            if len(rows) == 2 and all(r["status"] in ("done", "failed") for r in rows):
                break
            time.sleep(0.1)
        assert sorted(r["status"] for r in rows) == ["done", "done"], rows
        for r in rows:
            d = r["drift"]
            # GPS-aided stays at the GPS noise level; free inertial on a MEMS unit drifts far more.
            assert d["ins_gps"]["horizontal_rms_m"] < 3.0
            assert d["ins"]["horizontal_final_m"] > 10 * d["ins_gps"]["horizontal_final_m"]
            assert {"raw", "denoised", "denoised_mounting"} <= set(d)
    with TestClient(create_app(settings)) as c:
        assert len(c.get("/api/replays", headers=h).json()) == 2

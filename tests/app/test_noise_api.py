"""POST /api/units/{serial}/noise-analyses: inline (201) and background (202) paths."""

from __future__ import annotations

import time

from datetime import datetime

import numpy as np
import pytest

from imulab.core import sim


def static_record(seed=1, fs=100.0, seconds=60.0):
    model = sim.ImuModel.gx3_25(seed)
    mat = sim.face_attitude("-z")
    a, g = sim.static_capture(model, mat, fs, seconds, np.random.default_rng(seed))
    return np.hstack([a, g]), model


def test_inline_analysis_recovers_white_noise(client, auth, unit):
    x, model = static_record(seconds=120.0)
    r = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                    headers=auth("technician"))
    assert r.status_code == 201, r.text
    res = r.json()
    assert res["status"] == "done" and res["n_samples"] == len(x)
    taus = np.array(res["taus"])
    assert taus.ndim == 1 and len(res["gyro_adev"]) == len(taus) and len(res["gyro_adev"][0]) == 3
    arw = np.array(res["gyro"]["arw"], dtype=float)
    # White-noise density of the simulated gyro; the ARW estimate from a 120 s
    # record has a few percent statistical error (EDF of hundreds at tau ~ 1 s).
    assert np.allclose(arw, model.gyro.white, rtol=0.15)
    vrw = np.array(res["accel"]["vrw"], dtype=float)
    assert np.allclose(vrw, model.accel.white, rtol=0.15)
    assert res["grade"] in ("navigation", "tactical", "industrial", "commercial", "below commercial", None)
    assert len(res["predicted_drift_m"]) == 5
    got = client.get(f"/api/noise-analyses/{res['id']}", headers=auth()).json()
    assert got["gyro"] == res["gyro"]
    assert datetime.fromisoformat(got["finished_at"]) >= datetime.fromisoformat(got["created_at"])  # issue 15


def test_units_converted(client, auth, unit):
    x, _ = static_record(seconds=30.0)
    y = x.copy()
    y[:, :3] /= 9.80665
    y[:, 3:] *= 180 / np.pi
    a = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                    headers=auth()).json()
    b = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": y.tolist(),
                                                                "accel_units": "g", "gyro_units": "deg/s"},
                    headers=auth()).json()
    assert np.allclose(a["gyro_adev"], b["gyro_adev"], rtol=1e-9)


def test_long_record_runs_as_job(client, auth, unit, monkeypatch):
    from imulab.app.analyses import service

    monkeypatch.setattr(service, "INLINE_MAX_SAMPLES", 1000)
    x, _ = static_record(seconds=30.0)
    r = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                    headers=auth())
    assert r.status_code == 202, r.text
    job = r.json()
    assert "id" in job
    got = client.get(f"/api/noise-analyses/{job['id']}", headers=auth()).json()
    assert got["status"] == "done" and got["progress"] == 1.0 and "gyro" in got


@pytest.mark.parametrize("body, field", [
    ({"rate_hz": 100.0, "samples": [[0.0] * 6] * 20}, "samples"),
    ({"rate_hz": 100.0, "samples": [[0.0] * 5] * 500}, "samples"),
    ({"rate_hz": 100.0, "accel_units": "furlongs", "samples": [[0.0] * 6] * 500}, "accel_units"),
    ({"samples": [[0.0] * 6] * 500}, "rate_hz"),
    ({"rate_hz": 100.0}, "samples"),
    ({"rate_hz": 100.0, "capture_id": 999999}, "capture_id"),
])
def test_bad_input(client, auth, unit, body, field):
    r = client.post(f"/api/units/{unit}/noise-analyses", json=body, headers=auth())
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"].startswith(field)


def test_non_finite(client, auth, unit):
    x, _ = static_record(seconds=10.0)
    x[7, 4] = np.inf
    import json

    r = client.post(f"/api/units/{unit}/noise-analyses", content=json.dumps({"rate_hz": 100.0, "samples": x.tolist()}),
                    headers={**auth(), "Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "samples"


def test_background_job_threads_and_resume(fresh_database):
    """The real thread runner: 202, progress, done; and a job left 'running' by a killed server resumes."""
    from fastapi.testclient import TestClient

    from imulab.app.analyses import service
    from imulab.app.analyses.models import NoiseAnalysis
    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    upgrade(fresh_database)
    eng = make_engine(fresh_database)
    with make_sessionmaker(eng)() as s:
        _, tok = create_token(s, role="technician", name="t")
        s.commit()
    h = {"Authorization": f"Bearer {tok}"}
    x, _ = static_record(seconds=20.0)
    old = service.INLINE_MAX_SAMPLES
    service.INLINE_MAX_SAMPLES = 100
    try:
        with TestClient(create_app(Settings(database_url=fresh_database, jobs_mode="thread"))) as c:
            c.post("/api/units", json={"serial": "J1", "model": "m"}, headers=h)
            r = c.post("/api/units/J1/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()}, headers=h)
            assert r.status_code == 202
            jid = r.json()["id"]
            for _ in range(300):
                got = c.get(f"/api/noise-analyses/{jid}", headers=h).json()
                if got["status"] in ("done", "failed"):
                    break
                time.sleep(0.05)
            assert got["status"] == "done", got
        # A server killed mid-job: the row says "running" with no result.
        with make_sessionmaker(eng)() as s:
            row = s.get(NoiseAnalysis, jid)
            row.status, row.result, row.progress = "running", None, 0.3
            s.commit()
        with TestClient(create_app(Settings(database_url=fresh_database, jobs_mode="thread"))) as c:
            for _ in range(300):
                got = c.get(f"/api/noise-analyses/{jid}", headers=h).json()
                if got["status"] == "done":
                    break
                time.sleep(0.05)
            assert got["status"] == "done" and "gyro" in got
    finally:
        service.INLINE_MAX_SAMPLES = old
        eng.dispose()


def test_kalibr_export(client, auth, unit):
    import yaml

    x, model = static_record(seconds=120.0)
    res = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                      headers=auth()).json()
    r = client.get(f"/api/noise-analyses/{res['id']}/export", params={"format": "kalibr"}, headers=auth())
    assert r.status_code == 200, r.text
    assert "CONTINUOUS-TIME" in r.text
    doc = yaml.safe_load(r.text)
    # The white-noise density is the simulator's (the worst of three axes: within ~15 %).
    assert doc["gyroscope_noise_density"] == pytest.approx(model.gyro.white, rel=0.2)
    assert doc["accelerometer_noise_density"] == pytest.approx(model.accel.white, rel=0.2)
    assert doc["update_rate"] == 100 and doc["rostopic"] == "/imu0"
    assert client.get(f"/api/noise-analyses/{res['id']}/export", params={"format": "px4"},
                      headers=auth()).status_code == 422


def test_list_for_unit(client, auth, unit):
    x, _ = static_record(seconds=10.0)
    a = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                    headers=auth()).json()
    rows = client.get(f"/api/units/{unit}/noise-analyses", headers=auth()).json()
    assert [r["id"] for r in rows] == [a["id"]] and rows[0]["status"] == "done"
    assert client.get("/api/units/nobody/noise-analyses", headers=auth()).status_code == 404


def test_upload_csv(client, auth, unit):
    import io

    x, model = static_record(seconds=60.0)
    t = np.arange(len(x)) / 100.0
    csv = "t,ax,ay,az,gx,gy,gz\n" + "\n".join(",".join(f"{v:.9g}" for v in (ti, *row)) for ti, row in zip(t, x))
    r = client.post(f"/api/units/{unit}/noise-analyses/upload", headers=auth(),
                    files={"file": ("static.csv", io.BytesIO(csv.encode()), "text/csv")})
    assert r.status_code == 201, r.text
    assert r.json()["rate_hz"] == pytest.approx(100.0) and r.json()["n_samples"] == len(x)
    bad = client.post(f"/api/units/{unit}/noise-analyses/upload", headers=auth(),
                      files={"file": ("x.csv", io.BytesIO(b"a,b\n1,2\n"), "text/csv")})
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "file"

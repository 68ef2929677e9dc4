"""Background jobs on the job engine (procrastinate, PostgreSQL) and the one-result rule on every backend.

The worker tests run real ``imulab worker`` processes (tests/app/job_worker.py
slows or breaks the noise-analysis handler) against a fresh PostgreSQL
database, with short heartbeats (0.5 s) and a short stall timeout (2 s), and
the REST API in this process deferring to the engine. No timed asserts: every
wait is bounded generously (``IMULAB_E2E_STARTUP_S``, default 120 s) and only
fails the test when it runs out.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from tests.conftest import is_postgres

HERE = Path(__file__).resolve().parent
#: Bound of every wait (a loaded 2-core machine starts a worker in 10-30 s).
WAIT_S = float(os.environ.get("IMULAB_E2E_STARTUP_S", "120"))
FAST = ["--heartbeat-s", "0.5", "--stalled-s", "2", "--recover-s", "0.5"]
#: Samples of the posted record; the server's inline limit is lowered below it (a job).
N_SAMPLES = 4000

needs_pg = pytest.mark.skipif(not is_postgres(), reason="the job engine runs on PostgreSQL "
                                                       "(IMULAB_TEST_DATABASE=postgresql+psycopg://...)")


def _wait(pred, what: str, timeout: float = WAIT_S, logs=()):
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            tails = "\n".join(f"--- {p.name}\n" + p.read_text(errors="replace")[-3000:] for p in logs if p.exists())
            pytest.fail(f"waited {timeout:g} s for {what}\n{tails}")
        time.sleep(0.05)


@contextlib.contextmanager
def worker(url: str, workdir: Path, name: str, mode: str = "real", *extra: str):
    """``imulab worker`` (via job_worker.py) until the block ends; yields (Popen, log path) once it is ready."""
    log = workdir / f"{name}.log"
    cmd = [sys.executable, str(HERE / "job_worker.py"), mode, "--", "--database", url, "--name", name, *FAST, *extra]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("IMULAB_DATABASE_URL", None)
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=HERE.parents[1])
    try:
        _wait(lambda: proc.poll() is not None or f"worker {name} ready" in log.read_text(errors="replace"),
              f"worker {name} to start", logs=[log])
        assert proc.poll() is None, log.read_text(errors="replace")[-3000:]
        yield proc, log
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)


@pytest.fixture()
def engine_api(fresh_database, monkeypatch):
    """(url, TestClient of an app that defers to the engine, headers, serial) on a fresh migrated database."""
    from fastapi.testclient import TestClient

    from imulab.app.analyses import service
    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    url = fresh_database
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="technician", name="jobs-test")
        s.commit()
    eng.dispose()
    monkeypatch.setattr(service, "INLINE_MAX_SAMPLES", 1000)  # the record below becomes a background job
    headers = {"Authorization": f"Bearer {token}"}
    with TestClient(create_app(Settings(database_url=url, jobs_mode="engine"))) as client:
        serial = f"GX3-{uuid.uuid4().hex[:8]}"
        r = client.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=headers)
        assert r.status_code == 201, r.text
        yield url, client, headers, serial


def _record(seed: int = 7) -> list:
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, [0.02, 0.02, 0.02, 0.002, 0.002, 0.002], size=(N_SAMPLES, 6))
    x[:, 2] -= 9.80665
    return x.tolist()


def _post(client, headers, serial) -> int:
    r = client.post(f"/api/units/{serial}/noise-analyses", json={"samples": _record(), "rate_hz": 100.0},
                    headers=headers)
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "queued"
    return r.json()["id"]


def _jobs(url: str, row_id: int) -> list[tuple]:
    """(id, status, attempts, worker_id) of procrastinate's jobs for noise analysis ``row_id``."""
    eng = sa.create_engine(url)
    try:
        with eng.connect() as c:
            return [tuple(r) for r in c.execute(sa.text(
                "SELECT id, status::text, attempts, worker_id FROM procrastinate.procrastinate_jobs "
                "WHERE task_name = 'imulab.job' AND args->>'kind' = 'noise-analysis' "
                "AND (args->>'row_id')::int = :rid ORDER BY id"), {"rid": row_id})]
    finally:
        eng.dispose()


def _rows(url: str, serial: str) -> int:
    eng = sa.create_engine(url)
    try:
        with eng.connect() as c:
            return c.execute(sa.text("SELECT count(*) FROM noise_analyses a JOIN units u ON u.id = a.unit_id "
                                     "WHERE u.serial = :s"), {"s": serial}).scalar_one()
    finally:
        eng.dispose()


def _get(client, headers, aid) -> dict:
    r = client.get(f"/api/noise-analyses/{aid}", headers=headers)
    assert r.status_code == 200, r.text
    return r.json()


@needs_pg
def test_a_worker_killed_mid_job_another_finishes_it_with_one_result(engine_api, tmp_path):
    url, client, headers, serial = engine_api
    with worker(url, tmp_path, "worker-a", "slow:600") as (a, log_a):
        aid = _post(client, headers, serial)
        # Mid-job: worker A has written "running" and reports progress, for minutes.
        _wait(lambda: _get(client, headers, aid)["status"] == "running", "worker A to take the job", logs=[log_a])
        [(job_id, status, _, owner)] = _jobs(url, aid)
        assert status == "doing" and owner is not None
        a.send_signal(signal.SIGKILL)
        a.wait(timeout=30)
    assert _get(client, headers, aid)["status"] == "running"  # nobody finished it

    with worker(url, tmp_path, "worker-b") as (b, log_b):
        done = _wait(lambda: (j := _get(client, headers, aid))["status"] in ("done", "failed") and j,
                     "worker B to finish the job", logs=[log_b])
        assert done["status"] == "done", done
        assert done["progress"] == 1.0 and done["n_samples"] == N_SAMPLES and done["taus"], done
        assert "back in the queue" in log_b.read_text(errors="replace")
        b.send_signal(signal.SIGTERM)
        assert b.wait(timeout=WAIT_S) == 0  # a graceful stop
    # Exactly one result: one analysis row; the one job ran twice (killed, then retried) and succeeded once.
    assert _rows(url, serial) == 1
    jobs = _jobs(url, aid)
    assert [(j[0], j[1]) for j in jobs] == [(job_id, "succeeded")], jobs
    assert jobs[0][2] >= 1  # attempts: the retry after the kill
    listed = client.get(f"/api/units/{serial}/noise-analyses", headers=headers).json()
    assert [(x["id"], x["status"]) for x in listed] == [(aid, "done")]


@needs_pg
def test_a_failing_handler_marks_the_job_failed_with_a_readable_error(engine_api, tmp_path):
    url, client, headers, serial = engine_api
    with worker(url, tmp_path, "worker-f", "fail") as (w, log):
        aid = _post(client, headers, serial)
        failed = _wait(lambda: (j := _get(client, headers, aid))["status"] in ("done", "failed") and j,
                       "the job to end", logs=[log])
        # Not retried: the failure is the handler's own, not the database's.
        _wait(lambda: [j[1] for j in _jobs(url, aid)] == ["failed"], "the engine to record the failure", logs=[log])
    assert failed["status"] == "failed" and failed["finished_at"], failed
    assert failed["error"]["message"] == "internal error: RuntimeError: simulated fault in the analysis", failed
    assert "taus" not in failed or not failed["taus"]
    assert len(_jobs(url, aid)) == 1  # one job, ended failed: not retried


@needs_pg
def test_sigterm_hands_the_running_job_back_and_the_next_worker_finishes_it(engine_api, tmp_path):
    url, client, headers, serial = engine_api
    with worker(url, tmp_path, "worker-t", "slow:600", "--shutdown-timeout-s", "0.5") as (w, log):
        aid = _post(client, headers, serial)
        _wait(lambda: _get(client, headers, aid)["status"] == "running", "the worker to take the job", logs=[log])
        w.send_signal(signal.SIGTERM)
        assert w.wait(timeout=WAIT_S) == 0, log.read_text(errors="replace")[-3000:]
    back = _get(client, headers, aid)
    assert back["status"] == "queued" and back["progress"] == 0.0, back
    assert [j[1] for j in _jobs(url, aid)] == ["todo"]
    with worker(url, tmp_path, "worker-u") as (_, log_u):
        done = _wait(lambda: (j := _get(client, headers, aid))["status"] in ("done", "failed") and j,
                     "the next worker to finish the job", logs=[log_u])
        # The analysis row is done inside the handler; the engine records the job after it returns.
        _wait(lambda: [j[1] for j in _jobs(url, aid)] == ["succeeded"], "the engine to record the success",
              logs=[log_u])
    assert done["status"] == "done" and done["taus"], done
    assert _rows(url, serial) == 1
    assert [j[1] for j in _jobs(url, aid)] == ["succeeded"]


@needs_pg
def test_a_lost_defer_is_found_by_the_sweep(engine_api, monkeypatch):
    """The server commits the row and then cannot reach the engine: a worker's sweep defers it again."""
    from imulab.app import job_engine
    from imulab.app.db import make_engine, make_sessionmaker
    from imulab.app.jobs import load_handlers

    url, client, headers, serial = engine_api

    def unreachable(self, kind, row_id):
        raise OSError("connection refused")

    monkeypatch.setattr(job_engine.EngineRunner, "submit", unreachable)
    aid = _post(client, headers, serial)  # still 202: after the commit nothing fails the request
    assert _jobs(url, aid) == []
    eng = make_engine(url)
    try:
        factory = make_sessionmaker(eng)
        assert job_engine.sweep(factory, load_handlers(), older_than_s=3600) == ([], 0)  # too fresh to be lost
        again, gave_up = job_engine.sweep(factory, load_handlers(), older_than_s=0)
    finally:
        eng.dispose()
    assert again == [("noise-analysis", aid)] and gave_up == 0


def test_worker_refuses_settings_that_would_take_a_live_worker_for_dead():
    r = subprocess.run([sys.executable, "-m", "imulab.cli", "worker", "--database", "postgresql+psycopg://u@h/db",
                        "--heartbeat-s", "10", "--stalled-s", "5"], capture_output=True, text=True, timeout=WAIT_S)
    assert r.returncode == 2 and "--stalled-s must be longer than --heartbeat-s" in r.stderr


def test_worker_on_sqlite_says_why_it_is_not_needed(tmp_path):
    r = subprocess.run([sys.executable, "-m", "imulab.cli", "worker", "--database", f"sqlite:///{tmp_path}/x.db"],
                       capture_output=True, text=True, timeout=WAIT_S)
    assert r.returncode == 2
    assert "imulab serve` runs the background jobs itself" in r.stderr and "PostgreSQL" in r.stderr


# --------------------------------------------------------------------------- one result, every backend
def _queued_analysis(client, auth, unit, monkeypatch) -> int:
    from imulab.app.analyses import service

    monkeypatch.setattr(service, "INLINE_MAX_SAMPLES", 1000)
    runner = client.app.state.jobs
    monkeypatch.setattr(runner, "submit", lambda kind, row_id: None)  # queued, not run: the test runs it
    r = client.post(f"/api/units/{unit}/noise-analyses", json={"samples": _record(), "rate_hz": 100.0},
                    headers=auth("technician"))
    assert r.status_code == 202, r.text
    return r.json()["id"]


def test_a_job_run_twice_stores_one_result(client, auth, unit, session_factory, monkeypatch):
    from imulab.app.jobs import JobRunner

    aid = _queued_analysis(client, auth, unit, monkeypatch)
    runner = JobRunner(session_factory, mode="inline")
    assert runner.run("noise-analysis", aid) == "done"
    first = client.get(f"/api/noise-analyses/{aid}", headers=auth()).json()
    assert runner.run("noise-analysis", aid) == "skipped"  # a second run (a retried job) stores nothing
    assert client.get(f"/api/noise-analyses/{aid}", headers=auth()).json() == first


def test_a_late_run_does_not_overwrite_the_first_result(client, auth, unit, session_factory, monkeypatch):
    """Two runs overlap (a stalled worker wakes up): the first to finish stores, the other is discarded."""
    from imulab.app import jobs
    from imulab.app.analyses.models import NoiseAnalysis

    aid = _queued_analysis(client, auth, unit, monkeypatch)
    runner = jobs.JobRunner(session_factory, mode="inline")
    model, work = jobs.load_handlers()["noise-analysis"]

    def overtaken(session, row, progress):
        result = work(session, row, progress)
        with session_factory() as s:  # meanwhile the other run finishes first
            s.execute(sa.update(NoiseAnalysis).where(NoiseAnalysis.id == aid)
                      .values(status="done", result={"marker": "first"}, progress=1.0))
            s.commit()
        return result

    monkeypatch.setitem(jobs._HANDLERS, "noise-analysis", (model, overtaken))
    assert runner.run("noise-analysis", aid) == "skipped"
    with session_factory() as s:
        assert s.get(NoiseAnalysis, aid).result == {"marker": "first"}


def test_a_stopping_worker_hands_the_job_back(client, auth, unit, session_factory, monkeypatch):
    from imulab.app.jobs import HandBack, JobRunner

    aid = _queued_analysis(client, auth, unit, monkeypatch)
    runner = JobRunner(session_factory, mode="inline")
    with pytest.raises(HandBack):
        runner.run("noise-analysis", aid, should_stop=lambda: True)
    back = client.get(f"/api/noise-analyses/{aid}", headers=auth()).json()
    assert back["status"] == "queued" and back["progress"] == 0.0 and back["error"] is None
    assert runner.run("noise-analysis", aid) == "done"

"""Background jobs on the job engine: latency and throughput with 1 and 2 ``imulab worker`` processes.

Posts N small noise analyses (made background jobs by lowering the inline
limit of the in-process API) to a fresh PostgreSQL database and reads
procrastinate's own event times: queue wait (deferred -> started), run time
(started -> succeeded), and jobs per second over the whole batch; then kills
one of two workers mid-job and reports how long the job took to finish
elsewhere. Not a test: figures for the README and the issue.

    .venv/bin/python bench/jobs.py [--pg postgresql+psycopg://postgres@127.0.0.1:5432/postgres] [--jobs 20]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--heartbeat-s", "1", "--stalled-s", "3", "--recover-s", "1"]


@contextlib.contextmanager
def fresh_db(pg: str):
    name = f"imulab_bench_{uuid.uuid4().hex[:8]}"
    admin = sa.create_engine(make_url(pg).set(database="postgres"), isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{name}"')
    try:
        yield make_url(pg).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


@contextlib.contextmanager
def workers(url: str, n: int, logdir: Path, mode: str = "real"):
    procs, logs = [], []
    for i in range(n):
        log = logdir / f"w{i}-{uuid.uuid4().hex[:4]}.log"
        cmd = [sys.executable, str(ROOT / "tests" / "app" / "job_worker.py"), mode, "--", "--database", url,
               "--name", f"bench-{i}", *FAST]
        with open(log, "wb") as out:
            procs.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                                          env={**os.environ, "PYTHONUNBUFFERED": "1"}))
        logs.append(log)
    try:
        deadline = time.monotonic() + 180
        while not all(f"bench-{i} ready" in log.read_text(errors="replace") for i, log in enumerate(logs)):
            if time.monotonic() > deadline:
                raise SystemExit("workers did not start within 180 s")
            time.sleep(0.1)
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def events(url: str, job_ids: list[int]) -> dict[int, dict[str, float]]:
    eng = sa.create_engine(url)
    with eng.connect() as c:
        rows = c.execute(sa.text("SELECT job_id, type::text, extract(epoch FROM at) FROM procrastinate.procrastinate_events "
                                 "WHERE job_id = ANY(:ids)"), {"ids": job_ids}).all()
    eng.dispose()
    out: dict[int, dict[str, float]] = {}
    for jid, kind, at in rows:
        out.setdefault(jid, {}).setdefault(kind, float(at))  # the first of each kind
    return out


def pct(v, q):
    return float(np.percentile(v, q)) if len(v) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pg", default="postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
    ap.add_argument("--jobs", type=int, default=20)
    args = ap.parse_args()

    try:
        sa.create_engine(args.pg).connect().close()
    except Exception as exc:
        print(f"skipped: no PostgreSQL at {args.pg} ({type(exc).__name__}); the job engine needs one")
        return 0
    from fastapi.testclient import TestClient

    from imulab.app.analyses import service
    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    service.INLINE_MAX_SAMPLES = 100
    rng = np.random.default_rng(3)
    body = rng.normal(0.0, 0.01, size=(2000, 6))
    body[:, 2] -= 9.80665
    body = {"samples": body.tolist(), "rate_hz": 100.0}
    logdir = Path(tempfile.mkdtemp(prefix="imulab-bench-jobs-"))
    print(f"{args.jobs} noise analyses of 2000 samples each, as background jobs; worker logs in {logdir}")
    for n_workers in (1, 2):
        with fresh_db(args.pg) as url:
            upgrade(url)
            eng = make_engine(url)
            with make_sessionmaker(eng)() as s:
                _, token = create_token(s, role="technician", name="bench")
                s.commit()
            eng.dispose()
            h = {"Authorization": f"Bearer {token}"}
            with workers(url, n_workers, logdir), TestClient(create_app(Settings(database_url=url, jobs_mode="engine"))) as c:
                c.post("/api/units", json={"serial": "BENCH-1", "model": "3DM-GX3-25"}, headers=h)
                # One job on idle workers: the engine's own latency (defer -> a worker starts it).
                t_idle = time.monotonic()
                first = c.post("/api/units/BENCH-1/noise-analyses", json=body, headers=h).json()["id"]
                while c.get(f"/api/noise-analyses/{first}", headers=h).json()["status"] not in ("done", "failed"):
                    time.sleep(0.02)
                idle_total = time.monotonic() - t_idle
                t0 = time.monotonic()
                ids = [c.post("/api/units/BENCH-1/noise-analyses", json=body, headers=h).json()["id"]
                       for _ in range(args.jobs)]
                while any(c.get(f"/api/noise-analyses/{i}", headers=h).json()["status"] not in ("done", "failed")
                          for i in ids):
                    time.sleep(0.05)
                wall = time.monotonic() - t0
                statuses = {c.get(f"/api/noise-analyses/{i}", headers=h).json()["status"] for i in ids}
            ev = events(url, list(range(1, args.jobs + 2)))
            idle = ev.pop(1)
            wait = [e["started"] - e["deferred"] for e in ev.values() if "started" in e]
            run = [e["succeeded"] - e["started"] for e in ev.values() if "succeeded" in e]
            print(f"{n_workers} worker(s): idle job: defer -> start {idle['started'] - idle['deferred']:.3f} s, "
                  f"202 -> done seen by polling {idle_total:.2f} s; batch of {args.jobs}: {args.jobs / wall:.2f} jobs/s "
                  f"(wall {wall:.1f} s incl. posting), statuses {statuses}; queue wait p50/p95 "
                  f"{pct(wait, 50):.3f}/{pct(wait, 95):.3f} s, run p50/p95 {pct(run, 50):.3f}/{pct(run, 95):.3f} s")
    # The kill: a slowed worker takes the job, is SIGKILLed; a second worker finishes it.
    with fresh_db(args.pg) as url:
        upgrade(url)
        eng = make_engine(url)
        with make_sessionmaker(eng)() as s:
            _, token = create_token(s, role="technician", name="bench")
            s.commit()
        eng.dispose()
        h = {"Authorization": f"Bearer {token}"}
        with TestClient(create_app(Settings(database_url=url, jobs_mode="engine"))) as c:
            c.post("/api/units", json={"serial": "BENCH-1", "model": "3DM-GX3-25"}, headers=h)
            with workers(url, 1, logdir, "slow:600") as [a]:
                aid = c.post("/api/units/BENCH-1/noise-analyses", json=body, headers=h).json()["id"]
                while c.get(f"/api/noise-analyses/{aid}", headers=h).json()["status"] != "running":
                    time.sleep(0.05)
                a.send_signal(signal.SIGKILL)
                killed = time.monotonic()
            with workers(url, 1, logdir):
                ready = time.monotonic()
                while c.get(f"/api/noise-analyses/{aid}", headers=h).json()["status"] not in ("done", "failed"):
                    time.sleep(0.05)
                done = time.monotonic()
            final = c.get(f"/api/noise-analyses/{aid}", headers=h).json()["status"]
            n_rows = len(c.get("/api/units/BENCH-1/noise-analyses", headers=h).json())
        print(f"kill mid-job: status {final}, {n_rows} analysis row(s); second worker started {ready - killed:.1f} s "
              f"after the kill and finished the job {done - ready:.1f} s later (stall timeout 3 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

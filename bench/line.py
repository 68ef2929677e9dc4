"""The production line: many fixtures calibrating at once (prints figures; not a test).

    .venv/bin/python bench/line.py [--fixtures 50] [--postgres URL [--workers 1,2,4]] [--retries 6] [--profile]
    .venv/bin/python bench/line.py --database URL          # one pass on that database

Starts a real ``imulab serve`` (uvicorn, bench/restclient.py) on a fresh
SQLite file, then, with ``--postgres URL``, on PostgreSQL with 1, 2 and 4
server processes (``imulab serve --workers N``); the run's units get a serial
prefix of their own, so an existing database is not disturbed. A summary
table ends the run, with the bar of issue 13 (2 processes >= 1.5x the
throughput of 1, p99 <= 2.5 s). Then N
fixtures run at once, each on its own thread and HTTP connection, as a fixture
on the line would: register a unit, post 3 six-face and 3 rate-table
calibrations (6 faces / 24 cases x 10 s x 200 Hz from the GX3-25 simulator,
0.8 MB and 3 MB of JSON). Every POST carries an ``Idempotency-Key`` (kept
across its retries) and is retried on 5xx and connection errors, at most
``--retries`` times, after ``Retry-After`` (or a short backoff) with jitter.

Printed, from the client's answers and the database afterwards:

* errors: requests that never succeeded, and attempts answered 5xx / reset;
* phantoms: records stored although their request finally failed;
* duplicates: records stored more than once for one logical request (a retry
  after a lost answer, without idempotency);
* lost: records a client got 201 for that are not in the database;
* p50/p95/p99 of a calibration request (first attempt to final answer) and
  calibrations stored per second of wall time.

``--profile`` times one six-face request in process, stage by stage (parse,
validation, arrays, compute, storage, response) on a 0.8 MB body.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from restclient import server as live_server  # noqa: E402

from imulab.core import ratetable as rt  # noqa: E402
from imulab.core import sim  # noqa: E402

FS = 200.0
SECONDS = 10.0
LAT = 45.0


def sixface_body(seed: int) -> bytes:
    model = sim.ImuModel.gx3_25(seed=seed)
    faces = sim.six_face_captures(model, FS, SECONDS, np.random.default_rng(seed), tilt_error_deg=0.05)
    return json.dumps({"rate_hz": FS, "units": "m/s^2",
                       "faces": {k: np.asarray(v).tolist() for k, v in faces.items()}}).encode()


def ratetable_body(seed: int) -> bytes:
    model = sim.ImuModel.gx3_25(seed=seed)
    rng = np.random.default_rng(seed)
    cases = []
    for c in rt.standard_cases():
        _, g = sim.rate_table_capture(model, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=FS, seconds=SECONDS,
                                      rng=rng, lat_deg=LAT, yaw0_deg=rng.uniform(0, 360), rate_jitter=1e-3)
        cases.append({"roll_deg": c.roll_deg, "pitch_deg": c.pitch_deg, "rpm": c.rpm, "direction": c.direction,
                      "samples": np.asarray(g).tolist()})
    return json.dumps({"rate_hz": FS, "units": "rad/s", "latitude_deg": LAT, "cases": cases}).encode()


class Fixture(threading.Thread):
    """One fixture: a unit, then its calibrations, one after the other (as on the line)."""

    def __init__(self, base, headers, serial, bodies, retries, start_evt):
        super().__init__(daemon=True)
        self.base, self.headers, self.serial, self.bodies = base, headers, serial, bodies
        self.retries, self.start_evt = retries, start_evt
        self.requests: list[dict] = []  # one per logical request
        self.attempt_status: Counter = Counter()

    def post(self, client, path, payload: bytes, kind: str, tag: str):
        key = uuid.uuid4().hex
        rec = {"kind": kind, "tag": tag, "ok": False, "id": None, "attempts": 0, "final": None}
        t0 = time.perf_counter()
        for attempt in range(self.retries + 1):
            rec["attempts"] = attempt + 1
            wait = min(0.2 * 2 ** attempt, 5.0)
            try:
                r = client.post(path, content=payload, headers={"Idempotency-Key": key})
            except httpx.HTTPError as exc:
                self.attempt_status[type(exc).__name__] += 1
                rec["final"] = type(exc).__name__
            else:
                self.attempt_status[r.status_code] += 1
                rec["final"] = r.status_code
                if r.status_code in (200, 201, 202):
                    rec.update(ok=True, id=r.json().get("id"))
                    break
                if kind == "unit" and r.status_code == 409:  # a retry of a lost answer, without idempotency
                    rec.update(ok=True)
                    break
                if r.status_code < 500:
                    break  # the request itself is wrong: retrying will not help
                ra = r.headers.get("retry-after")
                if ra and ra.isdigit():
                    wait = min(float(ra), 10.0)
            time.sleep(wait * random.uniform(0.5, 1.5))
        rec["seconds"] = time.perf_counter() - t0
        self.requests.append(rec)
        return rec

    def run(self):
        self.start_evt.wait()
        with httpx.Client(base_url=self.base, headers=self.headers, timeout=120) as c:
            unit = self.post(c, "/api/units", json.dumps({"serial": self.serial, "model": "3DM-GX3-25"}).encode(),
                             "unit", "unit")
            if not unit["ok"]:
                return
            for i, body in enumerate(self.bodies["accel"]):
                self.post(c, f"/api/units/{self.serial}/accel-calibrations", body, "accel", f"accel{i}")
            for i, body in enumerate(self.bodies["gyro"]):
                self.post(c, f"/api/units/{self.serial}/gyro-calibrations", body, "gyro", f"gyro{i}")


def stored(database: str, prefix: str) -> dict[str, list[tuple[str, int, str]]]:
    """serial -> [(kind, id, inputs_sha256)] stored for the run's units."""
    import sqlalchemy as sa

    from imulab.app.calibrations.models import Calibration
    from imulab.app.db import make_engine
    from imulab.app.units.models import Unit

    eng = make_engine(database)
    try:
        with eng.connect() as conn:
            rows = conn.execute(sa.select(Unit.serial, Calibration.kind, Calibration.id, Calibration.inputs_sha256)
                                .join(Calibration, Calibration.unit_id == Unit.id)
                                .where(Unit.serial.like(f"{prefix}%")))
            out: dict = {}
            for serial, kind, cid, sha in rows:
                out.setdefault(serial, []).append((kind, cid, sha))
            n_units = conn.scalar(sa.select(sa.func.count()).select_from(Unit).where(Unit.serial.like(f"{prefix}%")))
    finally:
        eng.dispose()
    return out, n_units


def digest_of(payload: bytes, kind: str) -> str:
    """inputs_sha256 the server stores for a body (to tie records to requests)."""
    from imulab.app.calibrations.service import RawCapture, inputs_digest
    from imulab.core import earth

    b = json.loads(payload)
    if kind == "accel":
        raw = [RawCapture(f, np.asarray(b["faces"][f], dtype=float), b["units"], b["rate_hz"]) for f in earth.FACES]
    else:
        raw = [RawCapture(f"{c['direction']}-{c['rpm']:g}rpm-r{c['roll_deg']:g}-p{c['pitch_deg']:g}",
                          np.asarray(c["samples"], dtype=float), b["units"], b["rate_hz"]) for c in b["cases"]]
    return inputs_digest(raw)


def make_bodies() -> tuple[dict, dict]:
    print(f"making bodies: 3 six-face + 3 rate-table ({SECONDS:g} s x {FS:g} Hz each) ...", flush=True)
    bodies = {"accel": [sixface_body(100 + i) for i in range(3)], "gyro": [ratetable_body(200 + i) for i in range(3)]}
    digests = {(k, i): digest_of(b, k) for k in bodies for i, b in enumerate(bodies[k])}
    return bodies, digests


def run_line(args, bodies=None, digests=None, *, database=None, workers: int = 1) -> dict:
    """One pass of the line against one server (``workers`` processes); prints and returns its figures."""
    if bodies is None:
        bodies, digests = make_bodies()
    mb = {k: len(v[0]) / 1e6 for k, v in bodies.items()}
    prefix = f"LINE-{uuid.uuid4().hex[:6]}-"
    with live_server(database=database, demos=args.demos, workers=workers) as (base, headers, url):
        print(f"server up ({url.split('@')[-1]}, {workers} process{'es' if workers > 1 else ''}); {args.fixtures} "
              f"fixtures x (1 unit + 3 six-face {mb['accel']:.1f} MB + 3 rate-table {mb['gyro']:.1f} MB) at once ...",
              flush=True)
        go = threading.Event()
        fixtures = [Fixture(base, headers, f"{prefix}{i:03d}", bodies, args.retries, go) for i in range(args.fixtures)]
        for f in fixtures:
            f.start()
        t0 = time.perf_counter()
        go.set()
        for f in fixtures:
            f.join()
        wall = time.perf_counter() - t0
        db, n_units = stored(url, prefix)
        jobs = _stuck_jobs(url)
    reqs = [r for f in fixtures for r in f.requests]
    attempts = sum((f.attempt_status for f in fixtures), Counter())
    failed = [r for r in reqs if not r["ok"]]
    phantom = dup = lost = 0
    for f in fixtures:
        rows = db.get(f.serial, [])
        by = Counter((kind, sha) for kind, _, sha in rows)
        ids = {cid for _, cid, _ in rows}
        for r in f.requests:
            if r["kind"] == "unit":
                continue
            n = by.get((r["kind"], digests[(r["kind"], int(r["tag"][-1]))]), 0)
            dup += max(n - 1, 0)
            if not r["ok"] and n:
                phantom += 1
            if r["ok"] and r["id"] not in ids:
                lost += 1
    cal = [r for r in reqs if r["kind"] != "unit"]
    t = np.array([r["seconds"] for r in cal if r["ok"]]) if any(r["ok"] for r in cal) else np.array([np.nan])
    n_stored = sum(len(v) for v in db.values())
    bad = {k: v for k, v in attempts.items() if not (isinstance(k, int) and k < 500)}
    print(f"requests: {len(reqs)} ({len(cal)} calibrations), failed for good: {len(failed)}; attempts: "
          f"{sum(attempts.values())}, of them 5xx/connection errors: {sum(bad.values())} "
          f"{dict(sorted(bad.items(), key=str))}")
    print(f"all answers: {dict(sorted(attempts.items(), key=str))}")
    print(f"units stored {n_units}/{args.fixtures}; calibrations stored {n_stored}, phantom {phantom}, "
          f"duplicate {dup}, lost {lost}")
    print(f"calibration request (first attempt to final answer): p50 {np.percentile(t, 50):.2f} s, "
          f"p95 {np.percentile(t, 95):.2f} s, p99 {np.percentile(t, 99):.2f} s, max {t.max():.2f} s")
    print(f"wall {wall:.1f} s, {n_stored / wall:.2f} calibrations stored per second; jobs left running: {jobs}")
    import os

    return {"workers": workers, "backend": url.split(":")[0].split("+")[0], "load": os.getloadavg()[0], "failed": len(failed),
            "bad_attempts": sum(bad.values()), "phantom": phantom, "duplicate": dup, "lost": lost,
            "stored": n_stored, "per_s": n_stored / wall, "p50": float(np.percentile(t, 50)),
            "p95": float(np.percentile(t, 95)), "p99": float(np.percentile(t, 99)), "wall": wall}


def run_all(args) -> None:
    """SQLite (one process), then PostgreSQL with each of ``--workers`` (default 1, 2, 4) server processes."""
    import os

    bodies, digests = make_bodies()
    rows = []
    if not args.postgres_only:
        print("\n== SQLite, 1 process", flush=True)
        rows.append(run_line(args, bodies, digests, database=None))
    pg = args.postgres or os.environ.get("IMULAB_BENCH_POSTGRES")
    if pg:
        for n in args.workers:
            print(f"\n== PostgreSQL, {n} server process{'es' if n > 1 else ''}", flush=True)
            rows.append(run_line(args, bodies, digests, database=pg, workers=n))
    print(f"\nsummary ({args.fixtures} fixtures; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "at the end)")
    print(f"  {'backend':<12s} {'procs':>5s} {'cal/s':>7s} {'p50 s':>7s} {'p95 s':>7s} {'p99 s':>7s} "
          f"{'errors':>6s} {'5xx/reset':>9s} {'phantom':>7s} {'dup':>4s} {'lost':>4s} {'load':>5s}")
    for r in rows:
        print(f"  {r['backend']:<12s} {r['workers']:>5d} {r['per_s']:>7.2f} {r['p50']:>7.2f} {r['p95']:>7.2f} "
              f"{r['p99']:>7.2f} {r['failed']:>6d} {r['bad_attempts']:>9d} {r['phantom']:>7d} {r['duplicate']:>4d} "
              f"{r['lost']:>4d} {r['load']:>5.1f}")
    pgrows = {r["workers"]: r for r in rows if r["backend"].startswith("postgresql")}
    if 1 in pgrows and 2 in pgrows:
        ratio = pgrows[2]["per_s"] / pgrows[1]["per_s"]
        print(f"bar: PostgreSQL 2 processes / 1 process throughput = {ratio:.2f} (bar >= 1.5: "
              f"{'met' if ratio >= 1.5 else 'NOT met'}); p99 with 2 processes {pgrows[2]['p99']:.2f} s (bar <= 2.5 s: "
              f"{'met' if pgrows[2]['p99'] <= 2.5 else 'NOT met'})")


def _stuck_jobs(url: str) -> int:
    import sqlalchemy as sa

    from imulab.app.db import make_engine
    from imulab.app.replays.models import Replay

    eng = make_engine(url)
    try:
        with eng.connect() as c:
            return c.scalar(sa.select(sa.func.count()).select_from(Replay).where(Replay.status == "running"))
    finally:
        eng.dispose()


def profile(repeat: int = 5) -> None:
    """One six-face request in process, stage by stage (median of ``repeat`` runs, ms)."""
    import tempfile

    from imulab.app import strict_json
    from imulab.app.auth.service import Principal
    from imulab.app.calibrations import service
    from imulab.app.calibrations.schemas import AccelCalibrationCreate
    from imulab.app.records import readmodel
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.units import repository as units_repo
    from imulab.app.units.models import Unit
    from imulab.core import calibration as core_cal
    from imulab.core import earth

    try:
        from imulab.app.idempotency import render
    except ImportError:
        render = None
    payload = sixface_body(7)
    principal = Principal(token_id=None, name="bench", role="fixture")
    stages: dict[str, list[float]] = {}

    def lap(name, t0):
        stages.setdefault(name, []).append((time.perf_counter() - t0) * 1e3)
        return time.perf_counter()

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/profile.db"
        upgrade(url)
        eng = make_engine(url)
        factory = make_sessionmaker(eng)
        with factory() as s:
            s.add(Unit(serial="PROFILE", model="3DM-GX3-25"))
            s.commit()
        for _ in range(repeat + 1):
            with strict_json._paused_gc(), factory() as s:
                t = time.perf_counter()
                strict_json.find_duplicate_key(payload)
                t = lap("parse: duplicate-key scan", t)
                data = strict_json.loads(payload)
                t = lap("parse: orjson", t)
                body = AccelCalibrationCreate.model_validate(data)
                t = lap("validation (pydantic)", t)
                if not hasattr(service, "prepare_accel"):  # the code before the line's fixes
                    out = service.create_accel(s, "PROFILE", body, principal)
                    t = lap("arrays + compute + store + commit + response model", t)
                    content = json.dumps(out.model_dump(mode="json")).encode()
                    t = lap("response JSON", t)
                    continue
                raw = {f: service.as_samples(body.faces[f], f"faces.{f}") for f in earth.FACES}
                t = lap("arrays (lists -> numpy)", t)
                result = core_cal.six_face(raw, body.rate_hz).to_dict()
                t = lap("compute (core six_face + checks)", t)
                prep = service.Prepared("accel", result, {"rate_hz": body.rate_hz, "units": body.units},
                                        [service.RawCapture(f, raw[f], body.units, body.rate_hz) for f in earth.FACES])
                t = lap("pack captures + inputs digest", t)
                unit = units_repo.get_by_serial(s, "PROFILE", for_update=True)
                cal = service.store(s, unit, kind="accel", result=prep.result, conditions=prep.conditions,
                                    raw=prep.raw, principal=principal, packed=prep.packed, digest=prep.digest)
                s.flush()
                t = lap("store (insert, flush)", t)
                public = readmodel.to_public(s, cal, unit)
                t = lap("response model", t)
                content = render(public)
                t = lap("response JSON", t)
                s.commit()
                t = lap("commit", t)
        eng.dispose()
    print(f"one six-face request in process ({len(payload) / 1e6:.2f} MB body, {len(content)} B answer), "
          f"median of {repeat} (ms):")
    for name, v in stages.items():
        print(f"  {name:<52s} {np.median(v[1:]):8.1f}")
    print(f"  {'total':<52s} {sum(np.median(v[1:]) for v in stages.values()):8.1f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fixtures", type=int, default=50)
    ap.add_argument("--database", default=None, help="one pass on this database URL only (default: SQLite, then "
                                                      "PostgreSQL when --postgres is given)")
    ap.add_argument("--postgres", default=None, help="PostgreSQL URL for the multi-process passes "
                                                      "(default $IMULAB_BENCH_POSTGRES; none: SQLite only)")
    ap.add_argument("--workers", default="1,2,4", type=lambda v: [int(x) for x in v.split(",")],
                    help="server processes of the PostgreSQL passes (default 1,2,4)")
    ap.add_argument("--postgres-only", action="store_true", help="skip the SQLite pass")
    ap.add_argument("--retries", type=int, default=6, help="retries per request on 5xx / connection errors")
    ap.add_argument("--demos", action="store_true", help="let the server queue its two demo replays at start")
    ap.add_argument("--profile", action="store_true", help="only profile one six-face request in process")
    args = ap.parse_args()
    if args.profile:
        profile()
    elif args.database:
        run_line(args, database=args.database)
    else:
        run_all(args)


if __name__ == "__main__":
    main()

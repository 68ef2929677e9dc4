"""The production line: many fixtures calibrating at once (prints figures; not a test).

    .venv/bin/python bench/line.py [--fixtures 50] [--postgres URL [--workers 1,2,4]] [--retries 6] [--profile]
    .venv/bin/python bench/line.py --database URL          # one pass on that database
    .venv/bin/python bench/line.py --short --postgres URL  # 10 fixtures; PostgreSQL with 1 and 2 processes
    .venv/bin/python bench/line.py --postgres URL --postgres-only --workers 1,2 --rounds 5  # the ratio, interleaved
    .venv/bin/python bench/line.py --postgres URL --workers 2 --postgres-only --waits  # what the backends wait for

Starts a real ``imulab serve`` (uvicorn, bench/restclient.py) on a fresh
SQLite file, then, with ``--postgres URL``, on PostgreSQL with 1, 2 and 4
server processes (``imulab serve --workers N``); the run's units get a serial
prefix of their own, so an existing database is not disturbed. A summary
table ends the run, with the bar of issue 13 (2 processes >= 1.5x the
throughput of 1, p99 <= 2.5 s). Then N
fixtures run at once, each on its own thread and HTTP connection, as a fixture
on the line would: register a unit, post 3 six-face and 3 rate-table
calibrations (6 faces / 24 cases x 10 s x 200 Hz from the GX3-25 simulator,
0.8 MB and 3 MB of JSON; the samples the device's float32 singles in g and
rad/s, or with ``--samples float64`` the simulator's float64 values). Every POST carries an ``Idempotency-Key`` (kept
across its retries) and is retried on 5xx and connection errors, at most
``--retries`` times, after ``Retry-After`` (or a short backoff) with jitter.

Printed, from the client's answers and the database afterwards:

* errors: requests that never succeeded, and attempts answered 5xx / reset;
* phantoms: records stored although their request finally failed;
* duplicates: records stored more than once for one logical request (a retry
  after a lost answer, without idempotency);
* lost: records a client got 201 for that are not in the database;
* p50/p95/p99 of a calibration request (first attempt to final answer) and
  calibrations stored per second of wall time;
* CPU per stored calibration of each party on the shared cores: the server
  processes, the database's backends, and this load generator (its fixture
  threads apart from the CPU sampler), and the cores each used.

A pass starts once the server is in its steady state (every process up and
none busy: the start-up's imports and the numba warm-up thread cost 1-5 CPU
seconds per process, which were counted in the first seconds of a pass).

``--profile`` times one six-face and one rate-table request in process, stage
by stage (parse, validation, arrays and compute, storage, response, commit,
freeing), with the body parsed whole (as before) and with its matrices read
straight into numpy (``--database URL``: on that database, else SQLite).
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import re
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import orjson

sys.path.insert(0, str(Path(__file__).resolve().parent))

from restclient import server as live_server  # noqa: E402

from imulab.core import ratetable as rt  # noqa: E402
from imulab.core import sim  # noqa: E402
from imulab.core.earth import G0  # noqa: E402

FS = 200.0
SECONDS = 10.0
LAT = 45.0


#: "device": the samples as a GX3-25 fixture posts them, the device's float32 singles in its own units (g,
#: rad/s); "float64": the simulator's float64 values in m/s^2 and rad/s (the bench's workload before
#: 2026-12-18). The server stores singles in half the bytes (app/captures/blob.py).
SAMPLES = "device"


def _as_sent(a, scale: float = 1.0) -> list:
    a = np.asarray(a) * scale
    return (a.astype(np.float32).astype(np.float64) if SAMPLES == "device" else a).tolist()


def sixface_body(seed: int) -> bytes:
    model = sim.ImuModel.gx3_25(seed=seed)
    faces = sim.six_face_captures(model, FS, SECONDS, np.random.default_rng(seed), tilt_error_deg=0.05)
    units, scale = ("g", 1.0 / G0) if SAMPLES == "device" else ("m/s^2", 1.0)
    return json.dumps({"rate_hz": FS, "units": units,
                       "faces": {k: _as_sent(v, scale) for k, v in faces.items()}}).encode()


def ratetable_body(seed: int) -> bytes:
    model = sim.ImuModel.gx3_25(seed=seed)
    rng = np.random.default_rng(seed)
    cases = []
    for c in rt.standard_cases():
        _, g = sim.rate_table_capture(model, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=FS, seconds=SECONDS,
                                      rng=rng, lat_deg=LAT, yaw0_deg=rng.uniform(0, 360), rate_jitter=1e-3)
        cases.append({"roll_deg": c.roll_deg, "pitch_deg": c.pitch_deg, "rpm": c.rpm, "direction": c.direction,
                      "samples": _as_sent(g)})
    return json.dumps({"rate_hz": FS, "units": "rad/s", "latitude_deg": LAT, "cases": cases}).encode()


class Lean:
    """A keep-alive HTTP/1.1 connection of the standard library (``http.client``), the bodies sent as they
    are: the client's CPU per request is a few socket calls (httpx's layers cost several ms per 0.8 MB
    request, CPU the server processes lose on these 2 cores)."""

    def __init__(self, base: str, headers: dict, timeout: float = 120.0):
        host, port = base.split("//", 1)[1].rsplit(":", 1)
        self.addr, self.timeout, self.headers, self.conn = (host, int(port)), timeout, headers, None

    def post(self, path: str, body: bytes, headers: dict) -> tuple[int, dict, bytes]:
        """(status, lower-cased headers, body) of a POST; ``OSError``/``http.client.HTTPException`` on a reset."""
        if self.conn is None:
            self.conn = http.client.HTTPConnection(*self.addr, timeout=self.timeout)
        try:
            self.conn.request("POST", path, body=body, headers={**self.headers, **headers})
            r = self.conn.getresponse()
            data = r.read()
        except (OSError, http.client.HTTPException):
            self.close()  # a fresh connection for the retry
            raise
        if r.will_close:
            self.close()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, data

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


class Fixture(threading.Thread):
    """One fixture: a unit, then its calibrations, one after the other (as on the line)."""

    def __init__(self, base, headers, serial, bodies, retries, start_evt):
        super().__init__(daemon=True)
        self.base, self.headers, self.serial, self.bodies = base, headers, serial, bodies
        self.retries, self.start_evt = retries, start_evt
        self.requests: list[dict] = []  # one per logical request
        self.attempt_status: Counter = Counter()

    def post(self, client: Lean, path, payload: bytes, kind: str, tag: str):
        key = uuid.uuid4().hex
        rec = {"kind": kind, "tag": tag, "ok": False, "id": None, "attempts": 0, "final": None}
        t0 = time.perf_counter()
        for attempt in range(self.retries + 1):
            rec["attempts"] = attempt + 1
            wait = min(0.2 * 2 ** attempt, 5.0)
            try:
                status, headers, data = client.post(path, payload, {"Idempotency-Key": key})
            except (OSError, http.client.HTTPException) as exc:
                self.attempt_status[type(exc).__name__] += 1
                rec["final"] = type(exc).__name__
            else:
                self.attempt_status[status] += 1
                rec["final"] = status
                if status in (200, 201, 202):
                    rec.update(ok=True, id=_id_of(data))
                    break
                if kind == "unit" and status == 409:  # a retry of a lost answer, without idempotency
                    rec.update(ok=True)
                    break
                if status < 500:
                    break  # the request itself is wrong: retrying will not help
                ra = headers.get("retry-after")
                if ra and ra.isdigit():
                    wait = min(float(ra), 10.0)
            time.sleep(wait * random.uniform(0.5, 1.5))
        rec["seconds"] = time.perf_counter() - t0
        self.requests.append(rec)
        return rec

    def run(self):
        self.start_evt.wait()
        t0 = time.thread_time()
        c = Lean(self.base, self.headers)
        try:
            unit = self.post(c, "/api/units", json.dumps({"serial": self.serial, "model": "3DM-GX3-25"}).encode(),
                             "unit", "unit")
            if not unit["ok"]:
                return
            for i, body in enumerate(self.bodies["accel"]):
                self.post(c, f"/api/units/{self.serial}/accel-calibrations", body, "accel", f"accel{i}")
            for i, body in enumerate(self.bodies["gyro"]):
                self.post(c, f"/api/units/{self.serial}/gyro-calibrations", body, "gyro", f"gyro{i}")
        finally:
            c.close()
            self.cpu = time.thread_time() - t0  # this fixture's own CPU (user + system), the sampler's not in it


_ID = re.compile(rb'"id"\s*:\s*(\d+)')


def _id_of(answer: bytes) -> int | None:
    """The record's ``id`` in a 201 answer: the first top-level ``"id"`` (the answer's first key; not a full
    parse of a 10-100 kB answer on the client's CPU)."""
    m = _ID.search(answer, 0, 200)
    return int(m.group(1)) if m else orjson.loads(answer).get("id")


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
    print(f"making bodies: 3 six-face + 3 rate-table ({SECONDS:g} s x {FS:g} Hz each; samples: {SAMPLES}) ...",
          flush=True)
    bodies = {"accel": [sixface_body(100 + i) for i in range(3)], "gyro": [ratetable_body(200 + i) for i in range(3)]}
    digests = {(k, i): digest_of(b, k) for k in bodies for i, b in enumerate(bodies[k])}
    return bodies, digests


def _proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) a process has used so far, from /proc (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _descendants(root: int) -> list[int]:
    """``root`` and every process below it (the server and its uvicorn workers)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def wait_quiet(root: int, workers: int, *, window: float = 0.5, quiet: float = 0.05, limit: float = 120.0) -> float:
    """Wait until the server is in its steady state: ``workers`` processes below ``root`` (uvicorn's
    supervisor and its children, or the one process) and none of them using more than ``quiet`` of a core
    over ``window`` seconds (the start-up's imports and the numba kernels' warm-up thread are done: a
    line's server runs for days, so its start is not a calibration's cost). Returns the seconds waited."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        procs = _descendants(root)
        before = {p: _proc_cpu(p) for p in procs}
        time.sleep(window)
        busy = max(_proc_cpu(p) - c for p, c in before.items()) / window
        if len(procs) >= (workers + 1 if workers > 1 else 1) and busy <= quiet:
            break
    return time.monotonic() - t0


class _Backends:
    """PostgreSQL backend pids connected to the run's database (their CPU is the database's share), asked
    on one connection kept for the pass: the sampler's CPU is the load generator's, on the same cores."""

    def __init__(self, url: str):
        self.eng = self.conn = None
        if url.startswith("postgresql"):
            from imulab.app.db import make_engine

            self.eng = make_engine(url)
            self.conn = self.eng.connect()

    def pids(self) -> list[int]:
        if self.conn is None:
            return []
        import sqlalchemy as sa

        pids = list(self.conn.scalars(sa.text("SELECT pid FROM pg_stat_activity WHERE datname = current_database() "
                                              "AND pid <> pg_backend_pid()")))
        self.conn.rollback()  # a fresh snapshot of pg_stat_activity next time
        return pids

    def close(self) -> None:
        if self.eng is not None:
            self.conn.close()
            self.eng.dispose()


class CpuShares:
    """CPU seconds used during a pass by the server processes, the database's backends and this client.

    The database's backends come and go with the server's connection pool, so they are sampled every
    half second (a backend that closes between two samples loses at most its last half second)."""

    def __init__(self, server_pid: int):
        self.server_pid = server_pid
        self.start: dict[int, float] = {}
        self.seen: dict[int, float] = {}
        self._stop = threading.Event()

    def begin(self, url: str) -> None:
        self.url = url
        self.server0 = {p: _proc_cpu(p) for p in _descendants(self.server_pid)}
        self.backends = _Backends(url)
        self.db0 = {p: _proc_cpu(p) for p in self.backends.pids()}
        self.client0 = time.process_time()
        self._sampler = threading.Thread(target=self._sample, daemon=True)
        self._sampler.start()

    def _sample(self) -> None:
        while not self._stop.wait(0.5):
            for p in self.backends.pids():
                self.seen[p] = max(self.seen.get(p, 0.0), _proc_cpu(p))

    def end(self, url: str) -> dict[str, float]:
        client = time.process_time() - self.client0
        self._stop.set()
        self._sampler.join()
        for p in self.backends.pids():
            self.seen[p] = max(self.seen.get(p, 0.0), _proc_cpu(p))
        self.backends.close()
        server = sum(_proc_cpu(p) - self.server0.get(p, 0.0) for p in _descendants(self.server_pid))
        database = sum(cpu - self.db0.get(p, 0.0) for p, cpu in self.seen.items())
        return {"server": server, "database": database, "client": client}


class Waits:
    """``--waits``: what the database's active backends wait for, sampled every 20 ms during a pass
    (pg_stat_activity's wait_event_type/wait_event, with the statement for a lock): a serialisation point
    (one lock every writer takes) shows as most samples waiting on it. Its own connection and thread; its
    CPU is the load generator's."""

    def __init__(self, url: str):
        self.counts: Counter = Counter()
        self.samples = 0
        self._stop = threading.Event()
        self._thread = None
        if url.startswith("postgresql"):
            self.url = url
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()

    def _sample(self) -> None:
        import sqlalchemy as sa

        from imulab.app.db import make_engine

        eng = make_engine(self.url)
        q = sa.text("SELECT wait_event_type, wait_event, left(query, 50) FROM pg_stat_activity "
                    "WHERE datname = current_database() AND state = 'active' AND pid <> pg_backend_pid()")
        with eng.connect() as conn:
            while not self._stop.wait(0.02):
                for kind, event, query in conn.execute(q):
                    self.counts[(kind or "CPU", event or "-", query if kind == "Lock" else "")] += 1
                self.samples += 1
                conn.rollback()
        eng.dispose()

    def report(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        total = sum(self.counts.values())
        print(f"database backends' waits ({self.samples} samples, {total / max(self.samples, 1):.1f} active "
              "backends per sample):")
        for (kind, event, query), n in self.counts.most_common(6):
            print(f"  {n / max(self.samples, 1):5.2f} backends  {kind}/{event} {query}")


def run_line(args, bodies=None, digests=None, *, database=None, workers: int = 1) -> dict:
    """One pass of the line against one server (``workers`` processes); prints and returns its figures."""
    if bodies is None:
        bodies, digests = make_bodies()
    mb = {k: len(v[0]) / 1e6 for k, v in bodies.items()}
    prefix = f"LINE-{uuid.uuid4().hex[:6]}-"
    log = tempfile.NamedTemporaryFile(prefix="line-server-", suffix=".log", delete=False).name
    with live_server(database=database, demos=args.demos, workers=workers, with_pid=True,
                     log=log) as (base, headers, url, pid):
        settled = wait_quiet(pid, workers)
        print(f"server up ({url.split('@')[-1]}, {workers} process{'es' if workers > 1 else ''}); {args.fixtures} "
              f"fixtures x (1 unit + 3 six-face {mb['accel']:.1f} MB + 3 rate-table {mb['gyro']:.1f} MB) at once "
              f"(the server quiet after {settled:.1f} s: start-up and kernel warm-up not counted) ...",
              flush=True)
        go = threading.Event()
        fixtures = [Fixture(base, headers, f"{prefix}{i:03d}", bodies, args.retries, go) for i in range(args.fixtures)]
        for f in fixtures:
            f.start()
        cpu = CpuShares(pid)
        cpu.begin(url)
        waits = Waits(url) if args.waits else Waits("")
        t0 = time.perf_counter()
        go.set()
        for f in fixtures:
            f.join()
        wall = time.perf_counter() - t0
        shares = cpu.end(url)
        waits.report()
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
    shares["fixtures"] = sum(f.cpu for f in fixtures)
    per = {k: v / max(n_stored, 1) * 1e3 for k, v in shares.items()}
    served, busy = _requests_per_process(log)
    print(f"calibration requests answered per server process: {served or '(no access log)'}")
    for cause, n in busy.most_common():
        print(f"  503 (busy database) x{n}: {cause}")
    print(f"CPU per stored calibration (ms): server processes {per['server']:.1f}, database backends "
          f"{per['database']:.1f} (a backend that closed loses its last 0.5 s), load generator {per['client']:.1f} "
          f"(of it the {args.fixtures} fixture threads {per['fixtures']:.1f}, the rest the CPU sampler)")
    used = (shares["server"] + shares["database"] + shares["client"]) / wall
    print(f"wall CPU use {used:.2f} of {os.cpu_count()} cores (server {shares['server'] / wall:.2f}, database "
          f"{shares['database'] / wall:.2f}, load generator {shares['client'] / wall:.2f})")

    return {"workers": workers, "backend": url.split(":")[0].split("+")[0], "load": os.getloadavg()[0], "failed": len(failed),
            "bad_attempts": sum(bad.values()), "phantom": phantom, "duplicate": dup, "lost": lost,
            "stored": n_stored, "per_s": n_stored / wall, "cores": used, "p50": float(np.percentile(t, 50)),
            "p95": float(np.percentile(t, 95)), "p99": float(np.percentile(t, 99)), "wall": wall,
            "cpu_ms": per}


def _requests_per_process(log: str) -> tuple[list[int], Counter]:
    """From the server's log (``<time> <pid> INFO imulab.access: ... "POST ...-calibrations" ...``):
    calibration POSTs answered by each process, largest first (a fixture keeps its connection, so its
    requests all go to the process that accepted it), and the causes of its busy-database 503s (the wait
    that ran out: a lock and its statement, the pool), counted."""
    per: Counter = Counter()
    busy: Counter = Counter()
    with open(log, errors="replace") as f:
        for line in f:
            parts = line.split()
            if "imulab.access:" in parts and '"POST' in line and "-calibrations" in line:
                per[parts[2]] += 1
            elif "busy database (503)" in line:
                busy[line.split(": ", 3)[-1].strip()] += 1
    os.unlink(log)
    return sorted(per.values(), reverse=True), busy


def _spin(n: int) -> None:
    s = 0
    for i in range(n):
        s += i


def machine_scaling(n: int = 4_000_000, repeat: int = 3) -> float:
    """How much faster this machine runs 2 processes of a plain loop than 1 (median of ``repeat``
    alternations): the ceiling of any 2-process ratio here before the database and the client take their
    share. On a 2-core virtual machine it is not 2: 1.08-2.63 in one minute on 2026-12-18."""
    import multiprocessing as mp

    def wall(k: int) -> float:
        ps = [mp.Process(target=_spin, args=(n,)) for _ in range(k)]
        t = time.perf_counter()
        for p in ps:
            p.start()
        for p in ps:
            p.join()
        return time.perf_counter() - t

    return float(np.median([2 * wall(1) / wall(2) for _ in range(repeat)]))


def run_all(args) -> None:
    """SQLite (one process), then PostgreSQL with each of ``--workers`` (default 1, 2, 4) server processes."""

    bodies, digests = make_bodies()
    rows, scaling = [], []
    if not args.postgres_only:
        print("\n== SQLite, 1 process", flush=True)
        rows.append(run_line(args, bodies, digests, database=None))
    pg = args.postgres or os.environ.get("IMULAB_BENCH_POSTGRES")
    if pg:
        # Rounds interleave the process counts (1, 2, 4, 1, 2, 4, ...): this machine's speed drifts (a plain
        # loop took 0.10 to 0.21 s in one second here), so only passes run side by side compare.
        for rnd in range(args.rounds):
            scaling.append(machine_scaling())
            print(f"\nmachine: 2 processes of a plain loop run {scaling[-1]:.2f} x as fast as 1 (median of 3)",
                  flush=True)
            for n in args.workers:
                print(f"\n== PostgreSQL, {n} server process{'es' if n > 1 else ''}"
                      + (f", round {rnd + 1} of {args.rounds}" if args.rounds > 1 else ""), flush=True)
                rows.append({**run_line(args, bodies, digests, database=pg, workers=n), "round": rnd})
    print(f"\nsummary ({args.fixtures} fixtures; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "at the end)")
    print(f"  {'backend':<12s} {'procs':>5s} {'cal/s':>7s} {'p50 s':>7s} {'p95 s':>7s} {'p99 s':>7s} "
          f"{'errors':>6s} {'5xx/reset':>9s} {'phantom':>7s} {'dup':>4s} {'lost':>4s} {'load':>5s}  "
          "CPU ms/cal: server db client")
    for r in rows:
        print(f"  {r['backend']:<12s} {r['workers']:>5d} {r['per_s']:>7.2f} {r['p50']:>7.2f} {r['p95']:>7.2f} "
              f"{r['p99']:>7.2f} {r['failed']:>6d} {r['bad_attempts']:>9d} {r['phantom']:>7d} {r['duplicate']:>4d} "
              f"{r['lost']:>4d} {r['load']:>5.1f}  {r['cpu_ms']['server']:10.0f} {r['cpu_ms']['database']:3.0f} "
              f"{r['cpu_ms']['client']:6.0f}")
    ratios, bounds = [], []
    for rnd in range(args.rounds):
        pgrows = {r["workers"]: r for r in rows if r["backend"].startswith("postgresql") and r.get("round") == rnd}
        label = f"round {rnd + 1}: " if args.rounds > 1 else ""
        if 1 in pgrows:
            c, u1 = pgrows[1]["cpu_ms"], pgrows[1]["cores"]
            srv, other = c["server"], c["database"] + c["client"]
            bounds.append(os.cpu_count() / u1)
            print(f"{label}CPU bound of the 2-process ratio on {os.cpu_count()} cores (the database and this load "
                  f"generator take their CPU from the same cores): the 1-process pass used {u1:.2f} cores in all, "
                  f"so 2 processes can at most go {os.cpu_count()}/{u1:.2f} = {bounds[-1]:.2f} x as fast at the same "
                  f"CPU per calibration (2S/(S+O) = 2*{srv:.0f}/({srv:.0f}+{other:.0f}) = "
                  f"{2 * srv / (srv + other):.2f} if one process used one core); on an idle machine; under load "
                  "the measured ratio is the load's as much as the code's")
        if 1 in pgrows and 2 in pgrows:
            ratios.append(pgrows[2]["per_s"] / pgrows[1]["per_s"])
            print(f"{label}bar: PostgreSQL 2 processes / 1 process throughput = {ratios[-1]:.2f} (bar >= 1.5: "
                  f"{'met' if ratios[-1] >= 1.5 else 'NOT met'}); p99 with 2 processes {pgrows[2]['p99']:.2f} s "
                  f"(bar <= 2.5 s: {'met' if pgrows[2]['p99'] <= 2.5 else 'NOT met'}); the machine's own "
                  f"2-process scaling before the round {scaling[rnd]:.2f}")
    if len(ratios) > 1:
        print(f"over {len(ratios)} rounds: ratio median {np.median(ratios):.2f} (range {min(ratios):.2f}-"
              f"{max(ratios):.2f}; bar >= 1.5: {'met' if np.median(ratios) >= 1.5 else 'NOT met'}), CPU bound "
              f"median {np.median(bounds):.2f} (range {min(bounds):.2f}-{max(bounds):.2f}), the machine's "
              f"2-process scaling median {np.median(scaling):.2f} (range {min(scaling):.2f}-{max(scaling):.2f})")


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


def _profile_one(factory, kind: str, payload: bytes, parser, repeat: int) -> tuple[dict, int]:
    """Stages (ms, median of ``repeat`` after one warm-up) of one ``kind`` request parsed by ``parser``."""
    from imulab.app import strict_json
    from imulab.app.auth.service import Principal
    from imulab.app.calibrations import service
    from imulab.app.calibrations.schemas import AccelCalibrationCreate, GyroCalibrationCreate
    from imulab.app.idempotency import render
    from imulab.app.records import readmodel
    from imulab.app.units import repository as units_repo

    model, prepare = ((AccelCalibrationCreate, service.prepare_accel) if kind == "accel"
                      else (GyroCalibrationCreate, service.prepare_gyro))
    principal = Principal(token_id=None, name="bench", role="fixture")
    stages: dict[str, list[float]] = {}

    def lap(name, t0):  # CPU time of this thread: what the request costs the server, whatever the load
        stages.setdefault(name, []).append((time.thread_time() - t0) * 1e3)
        return time.thread_time()

    for _ in range(repeat + 1):
        with strict_json._paused_gc(), factory() as s:
            t = time.thread_time()
            parsed = parser(payload)
            if parsed.duplicate_key() is not None:
                raise RuntimeError("duplicate key")
            data = parsed.value()
            t = lap("parse (+ duplicate-key scan)", t)
            body = model.model_validate(data)
            t = lap("validation (pydantic)", t)
            prep = prepare(body)
            t = lap("arrays + checks + compute + pack + digest", t)
            unit = units_repo.get_by_serial(s, "PROFILE", for_update=True)
            cal = service.store(s, unit, kind=kind, result=prep.result, conditions=prep.conditions,
                                raw=prep.raw, principal=principal, packed=prep.packed, digest=prep.digest)
            s.flush()
            t = lap("store (insert, flush)", t)
            content = render(readmodel.to_public(s, cal, unit))
            t = lap("response (model + JSON)", t)
            s.commit()
            t = lap("commit", t)
            del data, body, prep, parsed
            t = lap("free the request's objects", t)
    return {k: float(np.median(v[1:])) for k, v in stages.items()}, len(content)


def profile(repeat: int = 5, database: str | None = None) -> None:
    """One six-face and one rate-table request in process, stage by stage (median of ``repeat`` runs, ms):
    the whole body parsed as JSON (lists of lists, as before the matrix parser) beside the matrices read
    straight into numpy (imulab.app.jsonarrays, what the calibration routes use). CPU time of the
    request's thread: waits (a commit's fsync) are not in it, and the machine's load hardly changes it."""
    import tempfile

    from imulab.app import jsonarrays, strict_json
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.units.models import Unit

    parsers = {"whole body": strict_json.WholeBody, "matrices": jsonarrays.Parsed}
    with tempfile.TemporaryDirectory() as tmp:
        url = database or f"sqlite:///{tmp}/profile.db"
        upgrade(url)
        eng = make_engine(url)
        factory = make_sessionmaker(eng)
        with factory() as s:
            if s.scalar(sa_select_unit(Unit, "PROFILE")) is None:
                s.add(Unit(serial="PROFILE", model="3DM-GX3-25"))
                s.commit()
        for kind, payload in (("accel", sixface_body(7)), ("gyro", ratetable_body(8))):
            results = {name: _profile_one(factory, kind, payload, p, repeat) for name, p in parsers.items()}
            names = list(results)
            print(f"\none {'six-face' if kind == 'accel' else 'rate-table'} request in process "
                  f"({len(payload) / 1e6:.2f} MB body, {results[names[-1]][1]} B answer, {url.split(':')[0]}), "
                  f"median of {repeat} (CPU ms):")
            print(f"  {'stage':<44s}" + "".join(f"{n:>12s}" for n in names))
            for stage in results[names[0]][0]:
                print(f"  {stage:<44s}" + "".join(f"{results[n][0][stage]:12.1f}" for n in names))
            print(f"  {'total':<44s}" + "".join(f"{sum(results[n][0].values()):12.1f}" for n in names))
        eng.dispose()
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


def sa_select_unit(Unit, serial: str):
    import sqlalchemy as sa

    return sa.select(Unit.id).where(Unit.serial == serial)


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
    ap.add_argument("--rounds", type=int, default=1, help="repeat the PostgreSQL passes, interleaved, this many "
                                                          "times (the ratio per round and its median)")
    ap.add_argument("--retries", type=int, default=6, help="retries per request on 5xx / connection errors")
    ap.add_argument("--demos", action="store_true", help="let the server queue its two demo replays at start")
    ap.add_argument("--profile", action="store_true", help="only profile one six-face request in process")
    ap.add_argument("--waits", action="store_true", help="sample the PostgreSQL backends' wait events during "
                                                         "each pass (every 20 ms; the load generator's CPU)")
    ap.add_argument("--short", action="store_true", help="a short run: 10 fixtures, PostgreSQL with 1 and 2 "
                                                         "processes (unless --fixtures / --workers say otherwise)")
    ap.add_argument("--samples", choices=("device", "float64"), default="device",
                    help="device: the GX3-25's float32 singles in g and rad/s, as a fixture posts them (default); "
                         "float64: the simulator's float64 values in m/s^2")
    args = ap.parse_args()
    global SAMPLES
    SAMPLES = args.samples
    if args.short:
        args.fixtures = 10 if args.fixtures == 50 else args.fixtures
        args.workers = [1, 2] if args.workers == [1, 2, 4] else args.workers
    if args.profile:
        profile(database=args.database)
    elif args.database:
        run_line(args, database=args.database)
    else:
        run_all(args)


if __name__ == "__main__":
    main()

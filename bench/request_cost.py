"""The cost of one six-face request, phase by phase (prints figures; not a test).

    .venv/bin/python bench/request_cost.py [--repeat 7] [--seconds 10] [--profile]

Builds the line's 0.8 MB body (6 faces x 10 s x 200 Hz from the GX3-25
simulator, bench/line.py) and runs it through the steps a POST
``/api/units/{serial}/accel-calibrations`` takes, in process, on a fresh SQLite
file: the parse (:mod:`imulab.app.jsonarrays`: the matrices, the skeleton) and the duplicate-key scan, the
validation (``AccelCalibrationCreate``), the arrays, the solve, the captures'
compression and digests, the insert, the answer (read model, JSON), the commit;
then the whole request through the ASGI app (``TestClient``). Per phase: the
median CPU time (``time.process_time``) over ``--repeat`` runs, in ms.
``--profile`` prints the top of a cProfile of one whole request; ``--statements``
lists the SQL statements (and transactions) of one whole request.

Run against another checkout (the figures before a change) with
``PYTHONPATH=<checkout>/backend``.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import json
import os
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from imulab.core import sim

FS = 200.0


def sixface_body(seed: int, seconds: float) -> bytes:
    model = sim.ImuModel.gx3_25(seed=seed)
    faces = sim.six_face_captures(model, FS, seconds, np.random.default_rng(seed), tilt_error_deg=0.05)
    return json.dumps({"rate_hz": FS, "units": "m/s^2",
                       "faces": {k: np.asarray(v).tolist() for k, v in faces.items()}}).encode()


def _render_of(service):
    """The 201 renderer (the read model's; older checkouts rendered in the calibrations service)."""
    try:
        from imulab.app.records import readmodel

        return readmodel.to_public
    except ImportError:
        return service.to_public


def phases(body: bytes, factory, repeat: int) -> dict[str, float]:
    import imulab.app.calibrations.service as service
    from imulab.app import jsonarrays, strict_json
    from imulab.app.auth.service import Principal
    from imulab.app.calibrations.schemas import AccelCalibrationCreate
    from imulab.app.idempotency import Idempotency, render
    from imulab.app.units import repository as units_repo
    from imulab.core import calibration as core_cal
    from imulab.core import earth

    to_public = _render_of(service)
    principal = Principal(token_id=None, name="bench", role="fixture")
    laps: dict[str, list[float]] = {}
    for i in range(repeat + 1):  # the first run warms caches and kernels
        with strict_json._paused_gc(), factory() as s:
            t = time.process_time()

            def lap(name):
                nonlocal t
                now = time.process_time()
                if i:
                    laps.setdefault(name, []).append((now - t) * 1e3)
                t = now

            parsed = jsonarrays.Parsed(body)  # what the calibration routes parse with (MatrixJSONRoute)
            lap("parse: matrices + skeleton")
            parsed.duplicate_key()
            data = parsed.value()
            lap("parse: duplicate-key scan")
            req = AccelCalibrationCreate.model_validate(data)
            lap("validation (schema)")
            raw = {f: service.as_samples(req.faces[f], f"faces.{f}") for f in earth.FACES}
            lap("arrays (samples -> numpy)")
            gravity, source = earth.resolve_gravity(req.gravity, req.latitude_deg, req.altitude_m)
            result = core_cal.six_face(raw, req.rate_hz, gravity=gravity, gravity_source=source,
                                       units=req.units).to_dict()
            lap("solve (six_face + checks)")
            prep = service.Prepared("accel", result, {"rate_hz": req.rate_hz, "units": req.units},
                                    [service.RawCapture(f, raw[f], req.units, req.rate_hz) for f in earth.FACES])
            lap("compress + hash captures")
            idem = Idempotency()
            idem.claim(s)
            unit = units_repo.get_by_serial(s, "BENCH", for_update=True)
            cal = service.store(s, unit, kind="accel", result=prep.result, conditions=prep.conditions, raw=prep.raw,
                                principal=principal, packed=prep.packed, digest=prep.digest)
            s.flush()
            lap("store (insert, flush)")
            public = to_public(s, cal, unit)
            lap("answer (read model)")
            render(public)
            lap("answer (JSON)")
            s.commit()
            lap("commit")
    return {k: statistics.median(v) for k, v in laps.items()}


class InThread:
    """The ASGI app called directly on this thread: FastAPI's threadpool hops made plain calls, so
    ``time.process_time`` and cProfile see the server's work alone (no client, no other thread)."""

    def __init__(self, app, token: str):
        import asyncio

        import fastapi.dependencies.utils as deps
        import fastapi.routing as routing

        async def here(func, *args, **kwargs):
            return func(*args, **kwargs)

        for mod in (routing, deps):
            if hasattr(mod, "run_in_threadpool"):
                mod.run_in_threadpool = here
        self.app, self.token, self.loop = app, token, asyncio.new_event_loop()

    def post(self, path: str, body: bytes) -> int:
        import uuid

        headers = [(b"host", b"bench"), (b"content-type", b"application/json"),
                   (b"idempotency-key", uuid.uuid4().hex.encode()),  # as the line's fixtures send
                   (b"content-length", str(len(body)).encode()), (b"authorization", f"Bearer {self.token}".encode())]
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
                 "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "",
                 "headers": headers, "client": ("127.0.0.1", 1), "server": ("bench", 80)}
        sent = iter([{"type": "http.request", "body": body, "more_body": False}])
        status = []

        async def receive():
            return next(sent, {"type": "http.disconnect"})

        async def send(message):
            if message["type"] == "http.response.start":
                status.append(message["status"])

        self.loop.run_until_complete(self.app(scope, receive, send))
        return status[0]


def whole_request(body: bytes, server: InThread, repeat: int, path: str, url: str) -> tuple[float, float]:
    """(median CPU ms of the request in this process, mean CPU ms of the database's backends per request)."""
    from line import _Backends, _proc_cpu

    times, db = [], 0.0
    backends = _Backends(url)  # one connection kept (line.py's sampler): none opened between the requests
    try:
        for i in range(repeat + 1):
            pids = backends.pids()
            before = {p: _proc_cpu(p) for p in pids}
            t = time.process_time()
            assert server.post(path, body) == 201
            if i:
                times.append((time.process_time() - t) * 1e3)
                db += sum(_proc_cpu(p) - before[p] for p in pids)
    finally:
        backends.close()
    return statistics.median(times), db / repeat * 1e3


def print_statements(eng, server: InThread, body: bytes, path: str) -> None:
    """The SQL statements one whole request sends (each a round trip), with the transactions' ends."""
    import sqlalchemy as sa

    seen: list[str] = []

    def on_execute(conn, cursor, statement, parameters, context, executemany):
        rows = f" x{len(parameters)}" if executemany else ""
        seen.append(" ".join(statement.split())[:110] + rows)

    events = {"before_cursor_execute": on_execute, "commit": lambda conn: seen.append("COMMIT"),
              "rollback": lambda conn: seen.append("ROLLBACK")}
    for name, fn in events.items():
        sa.event.listen(eng, name, fn)
    try:
        server.post(path, body)
    finally:
        for name, fn in events.items():
            sa.event.remove(eng, name, fn)
    print(f"SQL of one whole request: {sum(x not in ('COMMIT', 'ROLLBACK') for x in seen)} statements, "
          f"{seen.count('COMMIT') + seen.count('ROLLBACK')} transaction ends")
    for x in seen:
        print(f"  {x}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per face at 200 Hz (10: the 0.8 MB body)")
    ap.add_argument("--profile", action="store_true", help="print the top of a cProfile of one whole request")
    ap.add_argument("--kind", choices=("accel", "gyro"), default="accel",
                    help="six-face (0.8 MB) or rate-table (3.2 MB) body; the phases are the six-face's only")
    ap.add_argument("--statements", action="store_true", help="list the SQL statements of one whole request")
    ap.add_argument("--database", default=None, help="a database URL (default: a fresh SQLite file)")
    args = ap.parse_args(argv)

    import imulab
    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app
    from imulab.app.units.models import Unit

    if args.kind == "gyro":
        from line import ratetable_body

        body, path = ratetable_body(8), "/api/units/BENCH/gyro-calibrations"
    else:
        body, path = sixface_body(7, args.seconds), "/api/units/BENCH/accel-calibrations"
    with tempfile.TemporaryDirectory() as tmp:
        url = args.database or f"sqlite:///{tmp}/bench.db"
        upgrade(url)
        eng = make_engine(url)
        factory = make_sessionmaker(eng)
        with factory() as s:
            if s.query(Unit).filter_by(serial="BENCH").first() is None:
                s.add(Unit(serial="BENCH", model="3DM-GX3-25"))
            _, token = create_token(s, role="fixture", name="bench")
            s.commit()
        print(f"one {'rate-table' if args.kind == 'gyro' else 'six-face'} request ({len(body) / 1e6:.2f} MB body), "
              f"{imulab.__file__}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print(f"CPU ms, median of {args.repeat} (time.process_time):")
        if args.kind == "accel":
            got = phases(body, factory, args.repeat)
            for name, ms in got.items():
                print(f"  {name:<30} {ms:8.1f}")
            print(f"  {'sum of the phases':<30} {sum(got.values()):8.1f}")
        app = create_app(Settings(database_url=url, max_body_bytes=8 * 1024 * 1024, jobs_mode="inline"),
                         session_factory=factory)
        server = InThread(app, token)
        ms, db_ms = whole_request(body, server, args.repeat, path, url)
        print(f"  {'whole request (ASGI app)':<30} {ms:8.1f}")
        if url.startswith("postgresql"):
            print(f"  {'database backends (per request)':<30} {db_ms:8.1f}  (clock ticks of 10 ms: use --repeat 20+)")
        if args.statements:
            print_statements(eng, server, body, path)
        if args.profile:
            prof = cProfile.Profile(time.process_time)  # CPU, not wall: the load and the waits for the database drop out
            gc.collect()
            prof.enable()
            server.post(path, body)
            prof.disable()
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats(os.environ.get("SORT", "tottime")).print_stats(int(os.environ.get("TOP", "25")))
            print(out.getvalue())
        eng.dispose()
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())

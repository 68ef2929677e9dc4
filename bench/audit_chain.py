"""Cost of the audit hash chain: one append, and a full ``audit verify``.

On a fresh database (a temporary SQLite file, or the PostgreSQL URL given, whose
public schema is REPLACED), prints:

* the time of one write transaction (insert a unit, commit) without and with
  its chained audit event, median of ``--commits`` each, and the parts of the
  append: hashing the event, the chain lock + head read;
* the time of ``verify`` over ``--events`` events (default 10 000), best of 3,
  and per event.

Run: .venv/bin/python bench/audit_chain.py [--database URL] [--events 10000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import sqlalchemy as sa


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--database", help="PostgreSQL URL (its public schema is dropped); default a temp SQLite file")
    p.add_argument("--events", type=int, default=10_000)
    p.add_argument("--commits", type=int, default=500)
    a = p.parse_args()

    from imulab.app.audit import chain
    from imulab.app.audit.repository import record
    from imulab.app.tools.audit_verify import verify
    from imulab.app.auth.service import Principal
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    tmp = None
    url = a.database
    if url is None:
        tmp = tempfile.TemporaryDirectory()
        url = f"sqlite:///{Path(tmp.name) / 'bench.db'}"
    else:
        e = sa.create_engine(url, isolation_level="AUTOCOMMIT")
        with e.connect() as c:
            c.exec_driver_sql("DROP SCHEMA IF EXISTS public CASCADE")
            c.exec_driver_sql("CREATE SCHEMA public")
        e.dispose()
    upgrade(url)
    eng = make_engine(url)
    sm = make_sessionmaker(eng)
    who = Principal(None, "bench", "admin")
    detail = {"revision": 3, "kind": "accel", "verdict_passed": True, "reasons": [], "comment": "six faces in spec",
              "superseded": [12], "sha256": "ab" * 32}

    from imulab.app.units.models import Unit

    # One write transaction (a unit row) with and without its audit event, interleaved so load
    # changes on the machine hit both alike.
    per, base, hashing, head, cpu_per, cpu_base = [], [], [], [], [], []
    for i in range(a.commits):
        with sm() as s:
            t0, c0 = time.perf_counter(), time.thread_time()
            s.add(Unit(serial=f"B-{i}", model="3DM-GX3-25"))
            s.commit()
            base.append(time.perf_counter() - t0)
            cpu_base.append(time.thread_time() - c0)
        with sm() as s:
            t0, c0 = time.perf_counter(), time.thread_time()
            s.add(Unit(serial=f"A-{i}", model="3DM-GX3-25"))
            ev = record(s, who, "calibration.approve", "calibration", i, unit_serial="GX3-1", detail=detail)
            s.commit()
            per.append(time.perf_counter() - t0)
            cpu_per.append(time.thread_time() - c0)
            t1 = time.perf_counter()
            chain.event_hash(ev)
            hashing.append(time.perf_counter() - t1)
            t2 = time.perf_counter()
            chain.lock(s)
            chain.head(s)
            s.rollback()
            head.append(time.perf_counter() - t2)
    # Fill up to --events in larger transactions.
    n = a.commits
    while n < a.events:
        with sm() as s:
            for _ in range(min(1000, a.events - n)):
                record(s, who, "calibration.export", "calibration", n, unit_serial="GX3-1", detail=detail)
                n += 1
            s.commit()
    best = best_cpu = float("inf")
    for _ in range(3):
        with eng.connect() as c:
            t0, c0 = time.perf_counter(), time.thread_time()
            r = verify(c)
            best = min(best, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.thread_time() - c0)
    assert r["intact"] and r["events"] == a.events, r["first_broken"]
    ms = 1e3
    print(f"backend: {eng.dialect.name}")
    med = statistics.median
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times stretch with it; "
          "this process's CPU time does not)")
    print(f"write transaction (insert a unit + commit), {a.commits} each, median wall / CPU: without an audit event "
          f"{med(base) * ms:.2f} / {med(cpu_base) * ms:.2f} ms, with one chained event {med(per) * ms:.2f} / "
          f"{med(cpu_per) * ms:.2f} ms")
    print(f"  of which hashing the event: {statistics.median(hashing) * 1e6:.0f} us; "
          f"chain lock + head read: {statistics.median(head) * ms:.3f} ms")
    print(f"verify of {r['events']} events: wall {best:.3f} s, CPU {best_cpu:.3f} s "
          f"({best_cpu / r['events'] * 1e6:.0f} us CPU per event), head seq {r['head']['seq']}")
    eng.dispose()
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()

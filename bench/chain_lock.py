"""How long the audit chain's lock is held on PostgreSQL: contended appends per second, two ways, one run.

Every audited write transaction takes the chain's advisory lock; while many
writers contend, the appends per second are 1 / (the time the lock is held),
so they show the hold directly. Two ways of appending are measured
alternately in the same run (``--rounds`` rounds of ``--seconds`` each):

* ``3 round trips``: lock and head (one simple query), the event's insert with
  the hash computed in Python, the commit (``chain.locked_head``, before
  ``chain._pg_append``);
* ``one query``: the lock, the inserts and the COMMIT in one simple query,
  each hash computed by PostgreSQL from the canonical bytes with the head
  spliced in (``chain._pg_append``; the sessions here own their transactions,
  as the app's do): the lock is held for no round trip.

``--writers`` threads each loop: open a session, record one event, commit.
Printed: appends/s and the median commit time per way, each round, with
the load average (other work on the machine takes the cores too).

Run: .venv/bin/python bench/chain_lock.py --database postgresql+psycopg://...  [--writers 8] [--seconds 4]
(the database's tables are created by the migrations if missing; events are appended to its chain)
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time


def _pass(sm, record, who, writers: int, seconds: float) -> tuple[float, float]:
    """(appends per second, median commit time in ms) of ``writers`` threads for ``seconds``."""
    stop, times, lock = threading.Event(), [], threading.Lock()

    def writer(k: int) -> None:
        mine = []
        while not stop.is_set():
            with sm() as s:
                record(s, who, "bench.append", "bench", f"w{k}")
                t0 = time.perf_counter()
                s.commit()
                mine.append(time.perf_counter() - t0)
        with lock:
            times.extend(mine)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(writers)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return len(times) / wall, 1e3 * statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--database", required=True, help="a PostgreSQL URL (psycopg)")
    p.add_argument("--writers", type=int, default=8)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()

    from imulab.app.audit import chain
    from imulab.app.audit.repository import record
    from imulab.app.auth.service import Principal
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.tools.audit_verify import verify

    upgrade(a.database)
    eng = make_engine(a.database, pool_size=a.writers)
    sm = make_sessionmaker(eng)
    who = Principal(None, "bench", "admin")
    split = chain._pg_parts
    ways = {"3 round trips": lambda session, pending: None, "one query": split}
    results: dict[str, list] = {w: [] for w in ways}
    _pass(sm, record, who, a.writers, 1.0)  # warm-up: connections open, statements cached
    for r in range(a.rounds):
        for name in (ways if r % 2 == 0 else reversed(list(ways))):
            chain._pg_parts = ways[name]
            rate, med = _pass(sm, record, who, a.writers, a.seconds)
            results[name].append(rate)
            print(f"round {r + 1}  {name}: {rate:7.1f} appends/s, median commit {med:6.2f} ms "
                  f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    chain._pg_parts = split
    with eng.connect() as c:
        v = verify(c)
    eng.dispose()
    base, new = (statistics.median(results[w]) for w in ways)
    print(f"median appends/s: 3 round trips {base:.1f}, one query {new:.1f} ({new / base:.2f} x); "
          f"lock held {1e3 / base:.2f} -> {1e3 / new:.2f} ms; chain intact: {v['intact']} ({v['events']} events)")


if __name__ == "__main__":
    main()

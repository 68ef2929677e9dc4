"""PostgreSQL's storage of the sample blobs: EXTENDED (pglz, then out of line) vs EXTERNAL (out of line as is).

A rate-table calibration's 24 captures (2000 x 3 float64 each, from the
simulator, packed as the application packs them: ``captures.blob.pack_all``)
inserted in one transaction, on two scratch tables that differ only in the
column's storage, alternated round by round. Prints the backend's CPU (from
/proc) and wall time per transaction, the WAL written and the stored size.
Migration 0019 sets EXTERNAL for the application's blob columns.

Run: .venv/bin/python bench/blob_storage.py [--url postgresql://postgres@127.0.0.1:5432/test] [--rounds 6]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import psycopg

from imulab.app.captures.blob import pack_all
from imulab.core import ratetable as rt
from imulab.core import sim


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _blobs() -> list[bytes]:
    """The 24 standard cases' gyro captures of one simulated GX3-25, packed as a calibration request packs them."""
    model = sim.ImuModel.gx3_25(seed=3)
    rng = np.random.default_rng(3)
    cases = [sim.rate_table_capture(model, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=200.0, seconds=10.0,
                                    rng=rng, lat_deg=45.0)[1] for c in rt.standard_cases()]
    return [data for data, _, _ in pack_all(cases)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="postgresql://postgres@127.0.0.1:5432/test")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--per-round", type=int, default=20, help="transactions per table per round")
    args = ap.parse_args()
    blobs = _blobs()
    with psycopg.connect(args.url, autocommit=True) as c:
        pid = c.execute("SELECT pg_backend_pid()").fetchone()[0]
        tables = {"EXTENDED": "bench_blob_extended", "EXTERNAL": "bench_blob_external"}
        for storage, t in tables.items():
            c.execute(f"DROP TABLE IF EXISTS {t}")
            c.execute(f"CREATE TABLE {t} (id serial PRIMARY KEY, data bytea)")
            c.execute(f"ALTER TABLE {t} ALTER COLUMN data SET STORAGE {storage}")
        res = {s: {"cpu": [], "wall": [], "wal": []} for s in tables}
        try:
            for _ in range(args.rounds):
                for storage, t in tables.items():
                    lsn = c.execute("SELECT pg_current_wal_lsn()").fetchone()[0]
                    c0, t0 = _cpu(pid), time.perf_counter()
                    for _ in range(args.per_round):
                        with c.transaction(), c.cursor() as cur:
                            cur.executemany(f"INSERT INTO {t} (data) VALUES (%s)", [(b,) for b in blobs])
                    n = args.per_round
                    res[storage]["wall"].append((time.perf_counter() - t0) / n)
                    res[storage]["cpu"].append((_cpu(pid) - c0) / n)
                    wal = c.execute("SELECT pg_wal_lsn_diff(pg_current_wal_lsn(), %s)", (lsn,)).fetchone()[0]
                    res[storage]["wal"].append(float(wal) / n)
            sizes = {s: c.execute(f"SELECT avg(pg_column_size(data)) FROM {t}").fetchone()[0] for s, t in tables.items()}
        finally:
            for t in tables.values():
                c.execute(f"DROP TABLE IF EXISTS {t}")
    raw = sum(len(b) for b in blobs)
    print(f"24 captures of 2000 x 3 float64 ({raw / 1e6:.2f} MB packed) per transaction, {args.rounds} rounds x "
          f"{args.per_round}, alternated; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for s, r in res.items():
        print(f"  {s:<9s} backend CPU median {np.median(r['cpu']) * 1e3:5.2f} ms (rounds {min(r['cpu']) * 1e3:.2f}-"
              f"{max(r['cpu']) * 1e3:.2f}), wall {np.median(r['wall']) * 1e3:5.1f} ms, WAL {np.median(r['wal']) / 1e6:.2f}"
              f" MB, stored {float(sizes[s]):.0f} B a value")
    e, x = np.median(res["EXTENDED"]["cpu"]), np.median(res["EXTERNAL"]["cpu"])
    print(f"  EXTERNAL / EXTENDED backend CPU: {x / e:.2f}")


if __name__ == "__main__":
    main()

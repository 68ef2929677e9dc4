"""Where the time of a 1 h upload goes, server side, stage by stage (in this process, no HTTP).

The drive and files of bench/replay_upload_browser.py (``long_drive(60)``:
720,001 samples at 200 Hz, 1 Hz RMC + GGA), taken through the same functions
the upload route and the replay job call, each stage timed in CPU seconds
(``time.process_time``, what load on a shared machine does not inflate) and
wall seconds:

* CSV parse: ours (:func:`imulab.app.replays.uploads.parse_capture_csv`)
  against ``pandas.read_csv`` (C engine) and ``numpy.loadtxt`` in the same
  run (peers; pandas only when installed, it is not a dependency);
* NMEA log parse, pre-checks, the capture blob (sha256 + deflate);
* the replay job: the computation (:func:`imulab.app.replays.service.run`,
  with the study's sequence as the page's form sends it), the stored JSON of
  its result (what SQLAlchemy's JSON column encodes);
* the answer of ``GET /api/replays/{id}?max_points=4000`` (unpack, decimate,
  orjson), the page's first look.

Run: .venv/bin/python bench/replay_upload_stages.py [--minutes 60]
"""

from __future__ import annotations

import argparse
import datetime
import io
import json
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from replay import long_drive  # noqa: E402

from imulab.app.captures.blob import pack  # noqa: E402
from imulab.app.replays import packed, service, uploads  # noqa: E402
from imulab.core import capture_csv  # noqa: E402


def timed(label, fn, rows, repeat=1):
    """Best of ``repeat`` (CPU and wall seconds), printed; the last result."""
    best_cpu = best_wall = np.inf
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    rows.append((label, best_cpu, best_wall))
    print(f"  {label:<58s} CPU {best_cpu:6.3f} s  wall {best_wall:6.3f} s")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=int, default=60)
    args = ap.parse_args(argv)
    drive = long_drive(args.minutes)
    buf = io.StringIO()
    capture_csv.write(buf, np.column_stack([drive.t, drive.accel, drive.gyro]))
    csv = buf.getvalue().encode()
    nmea = ("\n".join(f"{t:.3f},{s}" for t, s in drive.nmea) + "\n").encode()
    print(f"{args.minutes} min drive: {len(drive.t)} samples, CSV {len(csv) / 1e6:.1f} MB, NMEA {len(nmea) / 1e6:.2f} MB;"
          f" load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rows: list = []
    print("CSV parse (peers in the same run):")
    ours = timed("ours: parse_capture_csv (fastcsv + checks)", lambda: uploads.parse_capture_csv(csv), rows, 3)
    try:
        import pandas as pd

        peer = timed("pandas.read_csv (C engine), no checks",
                     lambda: pd.read_csv(io.BytesIO(csv), dtype=float).to_numpy(), rows, 3)
        print(f"    same values as pandas: {np.array_equal(ours, peer)}")
    except ImportError:
        print("    pandas not installed: no pandas peer")
    if args.minutes <= 60:
        timed("numpy.loadtxt, no checks", lambda: np.loadtxt(io.BytesIO(csv), delimiter=",", skiprows=1), rows)
    print("Upload request (after the body is read):")
    init = drive.initial
    body, samples = timed("body_from_files (CSV + NMEA + validation)", lambda: uploads.body_from_files(
        csv, nmea, lat_deg=init["lat_deg"], lon_deg=init["lon_deg"], alt_m=init["alt_m"], yaw_deg=init["yaw_deg"],
        static_s=drive.static_s, compare=True, name="bench"), rows)
    timed("parse_nmea_log alone", lambda: uploads.parse_nmea_log(nmea), rows)
    params = service._params(body)
    nmea_rows = [[float(t), s] for t, s in body.nmea]
    timed("pre-checks", lambda: service._precheck(samples, nmea_rows, params), rows)
    timed("capture blob (sha256 + deflate)", lambda: pack(samples), rows)
    print("Replay job:")
    result = timed("service.run (compare on: INS/GPS + raw + denoised INS)",
                   lambda: service.run(samples, nmea_rows, params), rows)
    no_compare = {**params, "compare": False}
    timed("service.run without the study's sequence", lambda: service.run(samples, nmea_rows, no_compare), rows)
    stored = timed("stored JSON of the result (json.dumps, the JSON column)", lambda: json.dumps(result), rows)
    print(f"    stored result {len(stored) / 1e6:.2f} MB")
    loaded = json.loads(stored)
    now = datetime.datetime.now(datetime.timezone.utc)
    row = SimpleNamespace(id=1, name="bench", status="done", progress=1.0, created_by="bench", created_at=now,
                          finished_at=now, error=None, params=params, result=loaded)
    answer = timed("GET answer at max_points=4000 (unpack, decimate, orjson)",
                   lambda: service.to_public(row, max_points=4000), rows, 3)
    print(f"    answer {len(answer) / 1e6:.2f} MB")
    timed("json.loads of the stored result (reading the row)", lambda: json.loads(stored), rows, 3)
    total = sum(c for label, c, _ in rows if label in (
        "body_from_files (CSV + NMEA + validation)", "capture blob (sha256 + deflate)",
        "service.run (compare on: INS/GPS + raw + denoised INS)",
        "stored JSON of the result (json.dumps, the JSON column)",
        "GET answer at max_points=4000 (unpack, decimate, orjson)"))
    print(f"server CPU from the body read to the first answer: {total:.2f} s; load average now "
          f"{os.getloadavg()[0]:.1f}")
    _ = packed


if __name__ == "__main__":
    main()

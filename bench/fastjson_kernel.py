"""ns per number of the compiled JSON matrix reader vs orjson and json, on a rate-table body (prints figures).

    .venv/bin/python bench/fastjson_kernel.py [--repeat 15]

The body is the line's rate-table POST (bench/line.py ``ratetable_body``: 24
cases of 2000 x 3 samples, repr'd floats of 16-17 digits, 3.2 MB).
:func:`imulab.core.fastjson.read_matrix` reads every matrix of it (found as
:mod:`imulab.app.jsonarrays` finds them); orjson and json parse the whole body
(and then the samples are in lists of Python floats, not an array). Per reader:
the best and median wall time of ``--repeat`` runs, in ms and in ns per number.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def _time(fn, repeat: int) -> tuple[float, float]:
    fn()
    laps = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        laps.append(time.perf_counter() - t)
    return min(laps), statistics.median(laps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args(argv)
    import orjson

    from imulab.core import fastjson
    from line import ratetable_body

    body = ratetable_body(8)
    buf = np.frombuffer(body, dtype=np.uint8)
    starts = [m.end() - 2 for m in re.finditer(rb'"samples": \[\[', body)]
    scratch = np.empty(len(body) // 2 + 1)

    def kernel():
        return [fastjson.read_matrix(body, buf, s, scratch)[0] for s in starts]

    got = kernel()
    count = sum(a.size for a in got)
    truth = np.concatenate([np.asarray(c["samples"]).ravel() for c in json.loads(body)["cases"]])
    assert np.array_equal(np.concatenate([a.ravel() for a in got]).view(np.uint64), truth.view(np.uint64))
    print(f"rate-table body {len(body) / 1e6:.2f} MB, {len(starts)} matrices, {count} numbers; "
          f"{fastjson.__file__}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'reader':<34} {'best ms':>8} {'median ms':>10} {'best ns/number':>15}")
    for name, fn in (("fastjson.read_matrix (matrices)", kernel), ("orjson.loads (whole body)", lambda: orjson.loads(body)),
                     ("json.loads (whole body)", lambda: json.loads(body))):
        best, med = _time(fn, args.repeat)
        print(f"{name:<34} {best * 1e3:8.2f} {med * 1e3:10.2f} {best / count * 1e9:15.1f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())

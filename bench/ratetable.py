"""Rate-table gyro calibration: solve time (prints figures; not a test).

    .venv/bin/python bench/ratetable.py [--repeat N]

Core: ``imulab.core.ratetable.rate_table`` on the study's 24 cases x 10 s x
200 Hz (48 000 samples of 3 axes), target <= 30 ms. Peer in the same run: the
bare least-squares floor (case means + ``numpy.linalg.lstsq`` of
``[1, reference]``, no noise model, no checks), which no full solve can beat.

``bench_rest()`` times the REST round trip of the same body
(``POST /api/units/{serial}/gyro-calibrations``) against a real server on a
temporary SQLite database (bench/restclient.py): JSON, HTTP, validation,
solve, compressed raw captures, commit.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from imulab.core import sim
from imulab.core import ratetable as rt

FS = 200.0
SECONDS = 10.0
LAT = 45.0


def make_cases(seed=0):
    model = sim.ImuModel.gx3_25(seed=seed)
    rng = np.random.default_rng(seed)
    cases = []
    for c in rt.standard_cases():
        _, g = sim.rate_table_capture(model, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=FS, seconds=SECONDS,
                                      rng=rng, lat_deg=LAT, yaw0_deg=rng.uniform(0, 360), rate_jitter=1e-3)
        cases.append(c.with_samples(g))
    return cases


def floor_solve(cases):
    """Least-squares floor: means and one lstsq, nothing else."""
    means = np.array([c.samples.mean(axis=0) for c in cases])
    ref = np.array([c.reference(LAT) for c in cases])
    x = np.hstack([np.ones((len(cases), 1)), ref])
    beta, *_ = np.linalg.lstsq(x, means, rcond=None)
    return beta


def timeit(fn, repeat):
    fn()  # warm-up (imports, FFT plans)
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 95))


def bench_core(repeat=50):
    cases = make_cases()
    n = sum(c.samples.shape[0] for c in cases)
    med, p95 = timeit(lambda: rt.rate_table(cases, FS, latitude_deg=LAT), repeat)
    fmed, fp95 = timeit(lambda: floor_solve(cases), repeat)
    print(f"rate_table, 24 cases x {SECONDS:g} s x {FS:g} Hz ({n} samples), {repeat} runs")
    print(f"  imulab.core.ratetable.rate_table : median {med:7.2f} ms   p95 {p95:7.2f} ms   (target <= 30 ms)")
    print(f"  floor (means + lstsq only)       : median {fmed:7.2f} ms   p95 {fp95:7.2f} ms")
    print(f"  full solve / floor               : {med / fmed:5.1f}x")
    return med, p95


def bench_rest(n=30):
    """REST round trip of the same 24 cases x 10 s x 200 Hz, p50/p95 over ``n`` requests."""
    from restclient import bench_calibration_post

    cases = make_cases(seed=1)
    body = {"rate_hz": FS, "units": "rad/s", "latitude_deg": LAT,
            "cases": [{"roll_deg": c.roll_deg, "pitch_deg": c.pitch_deg, "rpm": c.rpm, "direction": c.direction,
                       "samples": np.asarray(c.samples).tolist()} for c in cases]}
    bench_calibration_post("gyro", body, n=n, label="24 cases", target="")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()
    bench_core(args.repeat)
    bench_rest()


if __name__ == "__main__":
    main()

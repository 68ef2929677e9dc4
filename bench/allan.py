"""Overlapping Allan deviation: imulab.core.allan vs allantools.oadev, same run.

For white noise of 10^7 samples ("octave" and "decade" taus) and 10^5 samples
("all" taus: every m up to n/2; allantools needs O(n^2) for that list, hours
at 10^7), prints the time of both per second of wall time and per second of
CPU time (best of several runs) of imulab's kernel on one thread and, when numba
has more, on all its threads (the mode allan_deviation picks when a core is free;
both forced here, both printed; the one-thread figure is judged by CPU time, the
threaded one by wall time, which only a quiet machine makes meaningful), the speed
ratios, the largest relative difference of the
deviations, and the peak traced memory of each relative to the input array
(tracemalloc sees numpy's allocations; the kernels allocate only O(n / 1024)
scratch besides the phase buffer). Then the first call of a fresh interpreter
at 10^7 samples: with the cache that ``make setup`` filled (bare, and after the
warm-up a server's start runs), and with an empty cache directory (what a
server paid before: compilation at request time).
The machine's load average is printed with the figures.

Run: .venv/bin/python bench/allan.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import tracemalloc

import allantools
import numba
import numpy as np

from imulab.core import allan
from imulab.core.allan import allan_deviation

FS = 200.0


def best_time(fn, repeats):
    """(best wall s, best CPU s, result)."""
    best, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best, best_cpu, out


def peak_ratio(fn, nbytes):
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / nbytes


def thread_modes():
    """(label, cores free?) of the kernel's modes: one thread always; all of numba's threads, as
    allan_deviation uses them when a core is free (allan._cores_free), if numba has more than one."""
    modes = [("1 thread", False)]
    if numba.get_num_threads() > 1:
        modes.append((f"{numba.get_num_threads()} threads", True))
    return modes


def compare(n, taus, repeats_ours=3, repeats_theirs=1, label=None):
    x = np.random.default_rng(n).standard_normal(n) * 0.01 + 0.3  # rate noise with a bias
    load = os.getloadavg()[0]
    t_at, c_at, at = best_time(lambda: allantools.oadev(x, rate=FS, data_type="freq", taus=taus), repeats_theirs)
    m_at = peak_ratio(lambda: allantools.oadev(x, rate=FS, data_type="freq", taus=taus), x.nbytes) \
        if n <= 10**6 else float("nan")
    print(f"n = {n:>10,d}  taus = {label or taus:<6s} ({len(at[0])} taus), load average {load:.1f} at the start")
    print(f"   allantools            {t_at * 1e3:9.1f} ms wall {c_at * 1e3:9.1f} ms CPU   peak memory {m_at:4.2f} x input"
          "   (oadev, 1 thread: no EDF or interval)")
    cores_free = allan._cores_free
    try:
        for mode, free in thread_modes():
            allan._cores_free = lambda free=free: free  # the kernel's choice, forced both ways
            compare_mode(x, taus, mode, at, t_at, c_at, repeats_ours)
    finally:
        allan._cores_free = cores_free


def compare_mode(x, taus, mode, at, t_at, c_at, repeats_ours):
    """One thread mode of imulab against the allantools figures measured in the same run."""
    t_ours, c_ours, ours = best_time(lambda: allan_deviation(x, FS, taus), repeats_ours)
    t_ci, c_ci, _ = best_time(lambda: allan_deviation(x, FS, taus).adev_hi, repeats_ours)
    assert np.array_equal(ours.taus, at[0])
    rel = float(np.max(np.abs(ours.adev / at[1] - 1.0)))
    m_ours = peak_ratio(lambda: allan_deviation(x, FS, taus), x.nbytes)
    m_ci = peak_ratio(lambda: allan_deviation(x, FS, taus).adev_hi, x.nbytes)
    # CPU time adds up the threads' time: with threads the wall-time ratio is the speed-up a caller sees.
    bar = "CPU" if mode == "1 thread" else "wall"
    ratio = (c_at / c_ours) if bar == "CPU" else (t_at / t_ours)
    print(f"   imulab {mode:9s} adev {t_ours * 1e3:9.1f} ms wall {c_ours * 1e3:9.1f} ms CPU   "
          f"peak memory {m_ours:4.2f} x input (load {os.getloadavg()[0]:.1f})")
    print(f"   imulab {mode:9s} + CI {t_ci * 1e3:9.1f} ms wall {c_ci * 1e3:9.1f} ms CPU   peak memory {m_ci:4.2f} x input"
          "   (EDF and chi-squared interval too)")
    print(f"   {mode}: speed ratio adev {t_at / t_ours:6.1f} x wall, {c_at / c_ours:6.1f} x CPU; "
          f"with CI {t_at / t_ci:6.1f} x wall, {c_at / c_ci:6.1f} x CPU; by {bar} time {ratio:.1f} x: "
          f"{'meets' if ratio >= 20 else 'misses'} the 20 x bar   max |ours / allantools - 1| = {rel:.2e}")


FIRST = """
import sys, time, numpy as np
x = np.random.default_rng(0).standard_normal(10_000_000) * 0.01
t0, c0 = time.perf_counter(), time.process_time()
from imulab.core import allan
from imulab.core.allan import allan_deviation
if sys.argv[1] == "server":  # what the server's start does (app.main's kernel warm-up thread), before any request
    allan.warm_up()
t1, c1 = time.perf_counter(), time.process_time()
allan_deviation(x, 200.0, "octave")
t2, c2 = time.perf_counter(), time.process_time()
allan_deviation(x, 200.0, "octave")
t3, c3 = time.perf_counter(), time.process_time()
print(t1 - t0, c1 - c0, t2 - t1, c2 - c1, t3 - t2, c3 - c2)
"""


def first_call():
    """First call of a new interpreter: bare (numba's own start-up, ~0.3 s of importing its
    typing registries, falls on the first call) and as in a server (the start-up warm-up of
    app.main loads the cached kernels before any request: "import" then includes it)."""
    runs = [("cache filled by make setup", dict(os.environ), "bare"),
            ("same, server start warm-up", dict(os.environ), "server")]
    empty = tempfile.TemporaryDirectory()
    runs.append(("empty cache (compile)", dict(os.environ, NUMBA_CACHE_DIR=empty.name), "bare"))
    for label, env, mode in runs:
        load = os.getloadavg()[0]
        out = subprocess.run([sys.executable, "-c", FIRST, mode], env=env, capture_output=True, text=True, check=True)
        iw, ic, fw, fc, sw, sc = (float(v) for v in out.stdout.split())
        print(f"   fresh process, {label:27s}: import {iw:.2f} s; first allan_deviation(1e7, octave) "
              f"{fw:.2f} s wall / {fc:.2f} s CPU; second {sw:.2f} s / {sc:.2f} s (load {load:.1f}; target first <= 0.5 s)")
    empty.cleanup()


def main():
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, "
          f"allantools {getattr(allantools, '__version__', '?')}, numpy {np.__version__}, {os.cpu_count()} cores")
    allan_deviation(np.sin(np.arange(100.0)), FS)  # load the kernels before timing
    for taus in ("octave", "decade"):
        compare(10**7, taus)
    # "all" (every m up to n/2) is O(n^2) for any exact overlapping estimator: at 1e7 samples
    # ~2.5e13 second-difference terms, hours for both (allantools' 2.1 ns a term: ~15 h), so the
    # all-tau spacing is compared at 1e5 samples. The deviation alone peaks at the phase buffer
    # (1x) + its sums (0.5x) + m (int32, 0.25x); with the interval, edf, adev_lo and adev_hi
    # (3 more arrays of n/2 float64, 1.5x) come on top of the result's taus, adev, m and alpha
    # (1.3x): ~2.8x is the floor; the EDF's and scipy's chi-squared temporaries are per chunk
    # of 2048 taus (allan._CI_CHUNK), ~0.2x.
    compare(10**5, "all", repeats_ours=2)
    # The all-tau spacing at 1e7 samples: the start of the "all" list (m = 1 .. 64).
    compare(10**7, np.arange(1, 65) / FS, repeats_ours=2, label="1..64")
    first_call()


if __name__ == "__main__":
    main()

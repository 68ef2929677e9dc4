"""Overlapping Allan deviation: imulab.core.allan vs allantools.oadev, same run.

Prints, for white noise of 10^6 and 10^7 samples ("octave" taus), the wall
time of both (best of several runs), the speed ratio, the largest relative
difference of the deviations, and the peak traced memory of each relative to
the input array (tracemalloc sees numpy's allocations; the kernels allocate
only O(n / 1024) scratch besides the phase buffer). Then the first-call cost:
a cold numba compile (empty cache directory) and a warm start (cached), each
in a fresh interpreter. Also an "all"-taus case on 10^5 samples, and ours on
one thread (the figure that holds when the other core is busy).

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

from imulab.core.allan import allan_deviation

FS = 200.0


def best_time(fn, repeats):
    best = np.inf
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def peak_ratio(fn, nbytes):
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / nbytes


def compare(n, taus, repeats_ours=5, repeats_theirs=2):
    x = np.random.default_rng(n).standard_normal(n) * 0.01 + 0.3  # rate noise with a bias
    t_ours, ours = best_time(lambda: allan_deviation(x, FS, taus), repeats_ours)
    t_at, at = best_time(lambda: allantools.oadev(x, rate=FS, data_type="freq", taus=taus), repeats_theirs)
    assert np.array_equal(ours.taus, at[0])
    rel = float(np.max(np.abs(ours.adev / at[1] - 1.0)))
    m_ours = peak_ratio(lambda: allan_deviation(x, FS, taus), x.nbytes)
    m_at = peak_ratio(lambda: allantools.oadev(x, rate=FS, data_type="freq", taus=taus), x.nbytes)
    print(f"n = {n:>9,d}  taus = {taus:<6s} ({len(ours.taus)} taus)")
    print(f"   imulab     {t_ours * 1e3:9.1f} ms   peak memory {m_ours:4.2f} x input")
    print(f"   allantools {t_at * 1e3:9.1f} ms   peak memory {m_at:4.2f} x input")
    print(f"   speed ratio {t_at / t_ours:6.1f} x   max |ours / allantools - 1| = {rel:.2e}")
    if numba.get_num_threads() > 1:
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        t_one, _ = best_time(lambda: allan_deviation(x, FS, taus), repeats_ours)
        numba.set_num_threads(threads)
        print(f"   imulab on one thread {t_one * 1e3:9.1f} ms   speed ratio {t_at / t_one:6.1f} x")


def first_call():
    code = ("import time; t = time.perf_counter(); import numpy as np; "
            "from imulab.core.allan import allan_deviation; t1 = time.perf_counter(); "
            "allan_deviation(np.sin(np.arange(1000.0)), 100.0); "
            "print(f'{t1 - t:.2f} {time.perf_counter() - t1:.2f}')")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold (compile)", "warm (cached)"):
            out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            imp, call = out.stdout.split()
            print(f"   first call, {label:15s}: import {imp} s, first allan_deviation {call} s")


def main():
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, "
          f"allantools {getattr(allantools, '__version__', '?')}, numpy {np.__version__}")
    allan_deviation(np.sin(np.arange(100.0)), FS)  # compile / load the kernels before timing
    for n in (10**6, 10**7):
        compare(n, "octave")
    compare(10**5, "all", repeats_ours=2, repeats_theirs=1)
    first_call()


if __name__ == "__main__":
    main()

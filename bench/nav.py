"""Strapdown integration: imulab.core.nav.integrate versus python-ins, same truth.

The truth trajectory and its exact rate samples come from pyins.sim.generate_imu
(a level drive with circling velocity, the body rolling +-4 deg and pitching
+-3 deg, 200 Hz, 5 min). Both integrators start from the true
initial state and integrate the same samples; we print the maximum error
against truth per component, the horizontal error after 300 s, and the
throughput (best of 3 runs, after a warm-up that absorbs numba compilation),
both per second of wall time and per second of CPU time of the one core each
integrator runs on (the figure that holds on a shared machine), with the load
average of the machine during the run.

``--against REV`` also runs imulab.core.nav as it is at git revision REV
(e.g. ``main``) on the same input, interleaved with the current one (best of 7
each, CPU time): horizontal error after 300 s and M samples/s, old and new,
in the same run. Run it with NUMBA_NUM_THREADS=1.

The motion stays on the ellipsoid (h = 0): our gravity
uses the second-order free-air correction (Groves eq. 2.139) and pyins the
linear one, so at height the two "truths" differ and the unstable vertical
channel would amplify the model difference, not an integration error.
"""

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pyins import sim, strapdown
from pyins import transform as ptf

from imulab.core import nav

FS = 200.0
T = 300.0


def truth():
    """Level drive at h = 0 with a circling velocity and rolling/pitching body."""
    t = np.arange(0.0, T, 1.0 / FS)
    vel = np.zeros((len(t), 3))
    vel[:, 0] = 5.0 + 3.0 * np.sin(2 * np.pi * t / 60.0)
    vel[:, 1] = -3.0 + 3.0 * np.cos(2 * np.pi * t / 60.0)
    rph = np.zeros((len(t), 3))
    rph[:, 0] = 4.0 * np.sin(2 * np.pi * t / 7.0)
    rph[:, 1] = 3.0 * np.sin(2 * np.pi * t / 11.0 + 0.3)
    rph[:, 2] = np.rad2deg(np.arctan2(vel[:, 1], vel[:, 0]))
    return sim.generate_imu(t, [55.0, 37.0, 0.0], rph, vel, "rate")


def errors(ref, lat, lon, alt, v, rph):
    d = ptf.compute_lla_difference(np.c_[lat, lon, alt], ref[["lat", "lon", "alt"]].values)
    dv = v - ref[["VN", "VE", "VD"]].values
    da = (rph - ref[["roll", "pitch", "heading"]].values + 180.0) % 360.0 - 180.0
    return np.abs(d).max(0), np.abs(dv).max(0), np.abs(da).max(0)


def best_of(fn, n=3):
    """(best wall s, best CPU s, result) over n runs."""
    best, best_cpu, out = np.inf, np.inf, None
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, out


def nav_at(rev):
    """imulab.core.nav as it is at git revision ``rev``, loaded under another module name."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:backend/imulab/core/nav.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="nav_at_")) / "nav_at.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("imulab.core._nav_at_rev", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # numba's cache pickles refer to the module by name
    spec.loader.exec_module(mod)
    return mod


def interleaved_cpu(fns, rounds=7):
    """Best CPU seconds of each function, the runs interleaved (a shared machine's load hits all alike)."""
    best = [np.inf] * len(fns)
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            c0 = time.process_time()
            fn()
            best[i] = min(best[i], time.process_time() - c0)
    return best


def horizontal_at_end(ref, lat, lon, alt):
    d = ptf.compute_lla_difference(np.c_[lat, lon, alt][-1:], ref[["lat", "lon", "alt"]].values[-1:])
    return float(np.hypot(d[0, 0], d[0, 1]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="REV", help="also run imulab.core.nav of this git revision (old vs new)")
    args = ap.parse_args()
    ref, imu = truth()
    gyro = np.ascontiguousarray(imu[["gyro_x", "gyro_y", "gyro_z"]].values)
    accel = np.ascontiguousarray(imu[["accel_x", "accel_y", "accel_z"]].values)
    r0 = ref.iloc[0]
    n = len(gyro)

    def make_run(mod):
        def run():
            return mod.integrate(gyro, accel, FS, lat_deg=r0.lat, lon_deg=r0.lon, alt_m=r0.alt,
                                 velocity_ned=r0[["VN", "VE", "VD"]].values,
                                 rph_deg=r0[["roll", "pitch", "heading"]].values)
        return run

    ours = make_run(nav)

    def theirs():
        inc = strapdown.compute_increments_from_imu(imu, "rate")
        return strapdown.Integrator(r0).integrate(inc)

    ours(), theirs()  # warm-up (numba compile / cache load)
    load0 = os.getloadavg()[0]
    t_ours, c_ours, tr = best_of(ours)
    t_pyins, c_pyins, res = best_of(theirs)
    load1 = os.getloadavg()[0]
    e_ours = errors(ref, tr.lat_deg, tr.lon_deg, tr.alt_m, tr.velocity_ned, tr.rph_deg)
    e_pyins = errors(ref, res.lat.values, res.lon.values, res.alt.values,
                     res[["VN", "VE", "VD"]].values, res[["roll", "pitch", "heading"]].values)

    print(f"truth: pyins.sim.generate_imu level drive, rolling/pitching body, {n} samples at {FS:.0f} Hz ({T:.0f} s)")
    print(f"{'max |error|':<22}{'imulab':>14}{'python-ins':>14}{'ratio':>8}")
    labels = [("north m", 0, 0), ("east m", 0, 1), ("down m", 0, 2), ("vN m/s", 1, 0), ("vE m/s", 1, 1),
              ("vD m/s", 1, 2), ("roll deg", 2, 0), ("pitch deg", 2, 1), ("yaw deg", 2, 2)]
    worst = 0.0
    for name, i, j in labels:
        a, b = e_ours[i][j], e_pyins[i][j]
        ratio = a / b if b > 0 else np.inf
        worst = max(worst, ratio)
        print(f"{name:<22}{a:>14.3e}{b:>14.3e}{ratio:>8.2f}")
    print(f"{'samples/s (wall)':<22}{n / t_ours:>14.3e}{n / t_pyins:>14.3e}{t_pyins / t_ours:>8.2f}")
    print(f"{'samples/s (1 core CPU)':<22}{n / c_ours:>14.3e}{n / c_pyins:>14.3e}{c_pyins / c_ours:>8.2f}")
    h_ours = horizontal_at_end(ref, tr.lat_deg, tr.lon_deg, tr.alt_m)
    h_pyins = horizontal_at_end(ref, res.lat.values, res.lon.values, res.alt.values)
    print(f"horizontal error after {T:.0f} s: imulab {h_ours * 1e3:.3f} mm, python-ins {h_pyins * 1e3:.3f} mm "
          f"(ratio {h_ours / h_pyins:.3f}; target <= 1)")
    print(f"accuracy: worst error ratio imulab/python-ins = {worst:.2f}")
    print(f"speed: imulab is {c_pyins / c_ours:.1f}x python-ins per CPU second ({t_pyins / t_ours:.1f}x wall; "
          f"target >= 3), {n / c_ours / 1e6:.2f} M samples/s on one core (goal >= 5)")
    print(f"machine load average (1 min): {load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores")
    if args.against:
        against(args.against, make_run, ref, n, h_ours, h_pyins, c_pyins)


def against(rev, make_run, ref, n, h_ours, h_pyins, c_pyins):
    """Old (``rev``) versus new on the same input, interleaved: error after 300 s and CPU throughput."""
    run_old, run_new = make_run(nav_at(rev)), make_run(nav)
    tr_old = run_old()  # also the warm-up (compilation or cache load)
    load0 = os.getloadavg()[0]
    c_old, c_new = interleaved_cpu([run_old, run_new])
    load1 = os.getloadavg()[0]
    h_old = horizontal_at_end(ref, tr_old.lat_deg, tr_old.lon_deg, tr_old.alt_m)
    print(f"old ({rev}) vs new, same run, interleaved best of 7, CPU time, NUMBA_NUM_THREADS="
          f"{os.environ.get('NUMBA_NUM_THREADS', 'unset')}:")
    print(f"  horizontal error after {T:.0f} s: old {h_old * 1e3:.6f} mm, new {h_ours * 1e3:.6f} mm, "
          f"python-ins {h_pyins * 1e3:.6f} mm")
    print(f"  one core: old {n / c_old / 1e6:.2f} M samples/s, new {n / c_new / 1e6:.2f} M samples/s "
          f"(new/old {c_old / c_new:.2f}; per CPU second vs python-ins: old {c_pyins / c_old:.1f}x, "
          f"new {c_pyins / c_new:.1f}x)")
    print(f"  machine load average (1 min): {load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

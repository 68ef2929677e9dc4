"""Six-face accelerometer calibration: solve time (prints figures; not a test).

    .venv/bin/python bench/sixface.py [--repeat N]

Core: ``imulab.core.calibration.six_face`` on 6 faces x 10 s x 200 Hz
(12 000 samples of 3 axes) from the GX3-25 simulator, target <= 10 ms. It
includes validation, face identification, the stillness checks, the
correlated-noise estimate (autocorrelation of every face) and the
uncertainty. Peers in the same run:

* the bare closed-form floor (six means and the published formula, no checks,
  no uncertainty), which no full solve can beat;
* imucal's ``FerrarisCalibration.compute`` if imucal is installed (it needs
  rotation sections too; they are fed short dummy ones, so its figure includes
  a trivial gyro part). Skipped when imucal is not installed.

``bench_rest()`` is the place for the REST round trip
(``POST /api/units/{serial}/accel-calibrations``), to be filled in by the lead.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from imulab.core import calibration as cal
from imulab.core import earth, sim

FS = 200.0
SECONDS = 10.0


def make_faces(seed=0):
    model = sim.ImuModel.gx3_25(seed=seed)
    return sim.six_face_captures(model, FS, SECONDS, np.random.default_rng(seed), tilt_error_deg=0.05)


def floor_solve(faces):
    """Closed-form floor: means and the published formula, nothing else."""
    m = {f: a.mean(axis=0) for f, a in faces.items()}
    matrix = np.column_stack([(m["+" + a] - m["-" + a]) / (2 * earth.G0) for a in "xyz"])
    bias = np.mean([(m["+" + a] + m["-" + a]) / 2 for a in "xyz"], axis=0)
    return bias, matrix


def timeit(fn, repeat):
    fn()  # warm-up (imports, FFT plans)
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 95))


def _imucal_peer(faces, repeat):
    try:
        from imucal import FerrarisCalibration, FerrarisSignalRegions
    except ImportError:
        return None
    dummy = np.zeros((int(FS), 3))
    regions = FerrarisSignalRegions(
        acc_x_p=faces["+x"], acc_x_a=faces["-x"], acc_y_p=faces["+y"], acc_y_a=faces["-y"],
        acc_z_p=faces["+z"], acc_z_a=faces["-z"],
        gyr_x_p=dummy, gyr_x_a=dummy, gyr_y_p=dummy, gyr_y_a=dummy, gyr_z_p=dummy, gyr_z_a=dummy,
        acc_x_rot=dummy + [earth.G0, 0, 0], acc_y_rot=dummy + [0, earth.G0, 0], acc_z_rot=dummy + [0, 0, earth.G0],
        gyr_x_rot=dummy - [360.0, 0, 0], gyr_y_rot=dummy - [0, 360.0, 0], gyr_z_rot=dummy - [0, 0, 360.0])
    calib = FerrarisCalibration(grav=earth.G0)
    return timeit(lambda: calib.compute(regions, FS, "m/s^2", "deg/s"), repeat)


def bench_core(repeat=200):
    faces = make_faces()
    n = sum(a.shape[0] for a in faces.values())
    med, p95 = timeit(lambda: cal.six_face(faces, FS), repeat)
    lmed, lp95 = timeit(lambda: cal.six_face(faces, FS, method="least-squares"), repeat)
    fmed, fp95 = timeit(lambda: floor_solve(faces), repeat)
    print(f"six_face, 6 faces x {SECONDS:g} s x {FS:g} Hz ({n} samples), {repeat} runs")
    print(f"  imulab six_face (closed form)     : median {med:7.2f} ms   p95 {p95:7.2f} ms   (target <= 10 ms)")
    print(f"  imulab six_face (least squares)   : median {lmed:7.2f} ms   p95 {lp95:7.2f} ms")
    print(f"  floor (means + formula only)      : median {fmed:7.3f} ms   p95 {fp95:7.3f} ms")
    peer = _imucal_peer(faces, repeat)
    if peer is None:
        print("  imucal FerrarisCalibration        : not installed, skipped")
    else:
        print(f"  imucal FerrarisCalibration        : median {peer[0]:7.2f} ms   p95 {peer[1]:7.2f} ms "
              "(with dummy rotations)")
    return med, p95


def bench_rest(n=50):
    """REST round trip of the same six faces (6 x 10 s x 200 Hz), p50/p95 over ``n`` requests.

    A real server on a temporary SQLite database (bench/restclient.py):
    JSON encode, HTTP, validation, solve, compressed raw captures, commit.
    Target: p50 <= 150 ms.
    """
    from restclient import bench_calibration_post

    faces = make_faces(seed=1)
    body = {"rate_hz": FS, "units": "m/s^2", "faces": {k: np.asarray(v).tolist() for k, v in faces.items()}}
    bench_calibration_post("accel", body, n=n, label="6 faces", target=" (target p50 <= 150 ms)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    bench_core(args.repeat)
    bench_rest()


if __name__ == "__main__":
    main()

"""A guided thermal run against the simulated chamber and unit: run time, estimated end, accuracy vs truth.

    .venv/bin/python bench/thermal_procedure.py [--speed 900] [--capture 10] [--setpoints 0,10,20,30,40,50]
                                                [--runs 1] [--faces -z]

Drives ``POST /api/units/{serial}/procedures`` with kind "thermal" in-process
(a temporary SQLite database, ``imulab serve --simulate`` devices with the
chamber ``--speed`` times faster than real time), presses Ready once and waits
for the stored calibration. Prints per run: wall time, the duration of
the same run in real time (ramps and soaks in chamber time plus the captures),
the estimated end given at the start (wall seconds), and per channel the largest error of the
fitted change of bias over the calibrated range against the simulator's truth
(mg, deg/h), the residual variation as a fraction of the true variation, and
the largest error in units of the stated 1-sigma band.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "backend"))


def run_once(seed: int, speed: float, capture_s: float, setpoints, faces) -> dict:
    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    tmp = tempfile.mkdtemp(prefix="imulab-thermal-bench-")
    url = f"sqlite:///{tmp}/bench.db"
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="fixture", name="bench")
        s.commit()
    eng.dispose()
    h = {"Authorization": f"Bearer {token}"}
    app = create_app(Settings(database_url=url, simulate=True, simulate_seed=seed, simulate_chamber_speed=speed))
    with TestClient(app) as c:
        c.post("/api/units", json={"serial": "BENCH-1", "model": "3DM-GX3-25"}, headers=h)
        r = c.post("/api/units/BENCH-1/procedures", headers=h, json={
            "kind": "thermal", "imu": "imu-1", "chamber": "chamber-1", "setpoints_c": setpoints,
            "capture_s": capture_s, "settle_s": 0.5, "ramp_c_min": 5, "faces": faces})
        r.raise_for_status()
        pid = r.json()["id"]
        t0 = time.monotonic()
        p = c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=h).json()
        eta0 = p["thermal"]["eta_s"]
        while p["state"] not in ("done", "aborted", "awaiting_acceptance"):
            time.sleep(0.2)
            p = c.get(f"/api/procedures/{pid}", headers=h).json()
        wall = time.monotonic() - t0
    res = p.get("result") or {}
    st = res.get("simulator_truth") or {}
    n_cap = sum(st_["attempts"] for st_ in p["steps"])
    # the same run in real time: chamber time of the ramps and soaks, plus the real-time captures
    real_h = ((wall - n_cap * capture_s) * speed + n_cap * capture_s) / 3600
    return {"state": p["state"], "wall_s": wall, "chamber_h": real_h, "eta0_s": eta0,
            "order": res.get("order"), "err": np.asarray(st.get("max_abs_error") or [np.nan] * 6),
            "frac": np.asarray(st.get("residual_fraction") or [np.nan] * 6, dtype=float),
            "z": np.asarray(st.get("max_abs_z_per_channel") or [np.nan] * 6, dtype=float),
            "var": np.asarray(st.get("true_variation") or [np.nan] * 6)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--speed", type=float, default=900.0)
    ap.add_argument("--capture", type=float, default=10.0)
    ap.add_argument("--setpoints", default="0,10,20,30,40,50")
    ap.add_argument("--faces", default="-z")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--seed", type=int, default=11)
    a = ap.parse_args()
    sp = [float(v) for v in a.setpoints.split(",")]
    faces = a.faces.split(",")
    g, d2h = 9.80665, 180 / np.pi * 3600
    scale = np.array([1e3 / g] * 3 + [d2h] * 3)
    print(f"setpoints {sp} C, faces {faces}, {a.capture:g} s captures, chamber x{a.speed:g}")
    print("run  state  wall_s  as_real_h  eta_at_start_s  order | max error ax ay az (mg) gx gy gz (deg/h) | "
          "residual/true variation | max |err|/sigma")
    for k in range(a.runs):
        r = run_once(a.seed + k, a.speed, a.capture, sp, faces)
        e = r["err"] * scale
        print(f"{k:3d}  {r['state']}  {r['wall_s']:6.1f}  {r['chamber_h']:8.2f}  {r['eta0_s']:14.1f}  {r['order']} | "
              + " ".join(f"{v:6.3f}" for v in e[:3]) + " " + " ".join(f"{v:6.1f}" for v in e[3:]) + " | "
              + " ".join(f"{v:5.3f}" for v in r["frac"]) + " | " + " ".join(f"{v:4.1f}" for v in r["z"]))
        print("     true variation: " + " ".join(f"{v:6.3f}" for v in (r["var"] * scale)[:3]) + " mg, "
              + " ".join(f"{v:6.1f}" for v in (r["var"] * scale)[3:]) + " deg/h")


if __name__ == "__main__":
    main()

"""Time to calibrate and write a vehicle IMU end to end, against the simulated flight controller.

Runs the app in-process with ``--simulate`` (a simulated PX4 with three IMUs over MAVLink 2 on
UDP), registers IMU 0 as a unit, runs the guided six-face procedure and the 24-case rate-table
procedure on it (capture_s as given), approves both, writes both into the vehicle and prints:
the estimates against the instance's truth (in units of their stated sigma), the residual
bias after the write, the parameter round trips and the times.

    .venv/bin/python bench/vehicle_end_to_end.py [--capture-s 1.0] [--autopilot px4|ardupilot] [--seed 21]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--capture-s", type=float, default=1.0)
    ap.add_argument("--autopilot", default="px4")
    ap.add_argument("--seed", type=int, default=21)
    args = ap.parse_args()
    os.environ["IMULAB_SIMULATE_AUTOPILOT"] = args.autopilot
    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    url = "sqlite:///" + os.path.join(tempfile.mkdtemp(), "bench.db")
    upgrade(url)
    with make_sessionmaker(make_engine(url))() as s:
        _, fix = create_token(s, role="fixture", name="bench-fixture")
        _, sup = create_token(s, role="supervisor", name="bench-supervisor")
        s.commit()
    H = {"Authorization": f"Bearer {fix}"}
    S = {"Authorization": f"Bearer {sup}"}
    with TestClient(create_app(Settings(database_url=url, simulate=True, simulate_seed=args.seed))) as c:
        imu = c.get("/api/devices/vehicle-1-imu0", headers=H).json()
        truth = imu["truth"]
        c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]}, headers=H)
        for kind, extra in (("six-face", {}), ("rate-table", {"table": "vehicle-1-table"})):
            t0 = time.monotonic()
            r = c.post(f"/api/units/{imu['serial']}/procedures", headers=H,
                       json={"kind": kind, "imu": "vehicle-1-imu0", "capture_s": args.capture_s, "settle_s": 0.25,
                             **extra})
            assert r.status_code == 201, r.text
            pid = r.json()["id"]
            while True:
                p = c.get(f"/api/procedures/{pid}", headers=H).json()
                if p["state"] == "done":
                    break
                if p["state"] == "aborted":
                    raise SystemExit(p["message"])
                if p["state"] in ("awaiting_operator", "reviewing", "awaiting_acceptance"):
                    c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=H)
                time.sleep(0.05)
            t_proc = time.monotonic() - t0
            cal = c.get(f"/api/calibrations/{p['calibration_id']}", headers=H).json()
            sensor = "accel" if kind == "six-face" else "gyro"
            # The procedure's own comparison with the simulator's truth: for the 24 standard cases the gyro
            # bias is determined with 1 g along bias_up (G is not observable), so the truth it is held
            # against is b + G g bias_up, not b (the naive comparison put it 2-4 sigma off).
            z = {k: p["result"]["simulator_truth"][k]["max_abs_z"] for k in ("bias", "matrix")}
            assert c.post(f"/api/calibrations/{cal['id']}/approve", headers=S).status_code == 200
            t1 = time.monotonic()
            out = c.post(f"/api/calibrations/{cal['id']}/apply", json={"device": "vehicle-1"}, headers=S).json()
            t_write = time.monotonic() - t1
            after = c.get("/api/devices/vehicle-1-imu0", headers=H).json()["truth"]["after_vehicle_calibration"]
            res = np.abs(np.array(after[sensor]["bias"]))
            print(f"{kind}: procedure {t_proc:.1f} s, write+verify {len(out['written'])} parameters {t_write:.2f} s "
                  f"(verified {out['verified']}); max |error|/sigma bias {z['bias']:.2f}, matrix {z['matrix']:.2f}; "
                  f"bias before {np.abs(truth[sensor]['bias']).max():.3e}, after the write {res.max():.3e} "
                  f"({'m/s^2' if sensor == 'accel' else 'rad/s'})")


if __name__ == "__main__":
    main()

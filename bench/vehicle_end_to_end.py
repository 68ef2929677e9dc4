"""Time to calibrate and write a vehicle IMU end to end, against the simulated flight controller (issue 18).

Runs the app in-process with ``--simulate`` (a simulated PX4 or ArduPilot with three IMUs over
MAVLink 2 on UDP, sitting in the simulated chamber), registers IMU 0 as a unit and runs on it the
guided six-face procedure, the 24-case rate-table procedure and (``--thermal``, default on) the
thermal procedure in the chamber; approves each, writes each into the vehicle and prints:

* the procedure results against the simulator's truth (max |error| / stated sigma);
* the parameter round trips: parameters written, read back and equal, and the time per parameter;
* after all three writes (six-face and rate-table first, then thermal: the order that keeps the
  static offsets, docs/vehicles.md §3.1), the bias left over the thermal range (the simulator's
  firmware arithmetic over its die temperature);
* the time end to end (register to the last verified write).

The peer, measured in the same run: the same six-face and rate-table procedures on the simulated
3DM-GX3-25 ``imu-1`` (a serial IMU, no MAVLink), and the same calibration exported as a file
(the by-hand path) against its write into the vehicle. Ratios are vehicle / peer.

    .venv/bin/python bench/vehicle_end_to_end.py [--capture-s 1.0] [--autopilot px4|ardupilot] [--seed 21]
                                                  [--no-thermal] [--chamber-speed 600]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

STATIC = (("six-face", "accel", {}), ("rate-table", "gyro", {}))


def _run(c, H, serial: str, kind: str, imu: str, capture_s: float, **extra) -> tuple[dict, float]:
    """A guided procedure run to its end (every prompt answered at once); (procedure, seconds)."""
    t0 = time.monotonic()
    r = c.post(f"/api/units/{serial}/procedures", headers=H,
               json={"kind": kind, "imu": imu, "capture_s": capture_s, "settle_s": 0.25, **extra})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    while True:
        p = c.get(f"/api/procedures/{pid}", headers=H).json()
        if p["state"] == "done":
            return p, time.monotonic() - t0
        if p["state"] == "aborted":
            raise SystemExit(f"{kind} on {imu}: {p['message']}")
        if p["state"] in ("awaiting_operator", "reviewing", "awaiting_acceptance"):
            c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=H)
        time.sleep(0.05)


def _approve_and_write(c, H, S, cal_id: int) -> tuple[dict, float, float]:
    """Approve, write into vehicle-1 and export as a file: (write answer, write s, export s)."""
    assert c.post(f"/api/calibrations/{cal_id}/approve", headers=S).status_code == 200
    t0 = time.monotonic()
    out = c.post(f"/api/calibrations/{cal_id}/apply", json={"device": "vehicle-1"}, headers=S).json()
    t_write = time.monotonic() - t0
    fmt = c.get("/api/devices/vehicle-1", headers=H).json()["autopilot"]
    t0 = time.monotonic()
    assert c.get(f"/api/calibrations/{cal_id}/export", params={"format": fmt}, headers=H).status_code == 200
    return out, t_write, time.monotonic() - t0


def _z(p: dict) -> str:
    cmp = p["result"].get("simulator_truth") or {}
    return ", ".join(f"{k} {v['max_abs_z']:.2f}" for k, v in cmp.items() if isinstance(v, dict) and "max_abs_z" in v)


def _write_line(kind: str, out: dict, t_write: float, t_export: float) -> str:
    n = len(out["written"])
    same = sum(1 for k in out["written"] if k in out["values"])
    return (f"  write {kind}: {n} parameters set, {same} read back and equal (verified {out['verified']}) in "
            f"{t_write:.2f} s = {1e3 * t_write / max(n, 1):.0f} ms per parameter round trip; the file export "
            f"{t_export:.3f} s (ratio {t_write / t_export:.0f})")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--capture-s", type=float, default=1.0)
    ap.add_argument("--autopilot", default="px4")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--no-thermal", action="store_true")
    ap.add_argument("--chamber-speed", type=float, default=600.0)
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
    print(f"load: {open('/proc/loadavg').read().split()[:3]} (1, 5, 15 min); autopilot {args.autopilot}, "
          f"capture {args.capture_s:g} s, seed {args.seed}")
    settings = Settings(database_url=url, simulate=True, simulate_seed=args.seed,
                        simulate_chamber_speed=args.chamber_speed)
    with TestClient(create_app(settings)) as c:
        imu = c.get("/api/devices/vehicle-1-imu0", headers=H).json()
        peer = c.get("/api/devices/imu-1", headers=H).json()
        truth = imu["truth"]
        t_start = time.monotonic()
        c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]}, headers=H)
        c.post("/api/units", json={"serial": peer["serial"], "model": peer["model"]}, headers=H)
        done = []  # every procedure on the bare sensor first (docs/vehicles.md §4), then the writes
        for kind, sensor, _ in STATIC:
            table = {"table": "vehicle-1-table"} if kind == "rate-table" else {}
            p, t_proc = _run(c, H, imu["serial"], kind, "vehicle-1-imu0", args.capture_s, **table)
            peer_table = {"table": "rate-table-1"} if kind == "rate-table" else {}
            pp, t_peer = _run(c, H, peer["serial"], kind, "imu-1", args.capture_s, **peer_table)
            print(f"{kind} on the vehicle IMU: procedure {t_proc:.1f} s (the GX3-25 peer {t_peer:.1f} s, ratio "
                  f"{t_proc / t_peer:.2f}); max |error|/sigma: {_z(p)} (peer {_z(pp)})")
            done.append((kind, sensor, p))
        if not args.no_thermal:
            p, t_proc = _run(c, H, imu["serial"], "thermal", "vehicle-1-imu0", 4.0, chamber="chamber-1",
                             setpoints_c=[0, 10, 20, 30, 40, 50], ramp_c_min=10)
            lo, hi = p["result"]["range_c"]
            print(f"thermal on the vehicle IMU (chamber {args.chamber_speed:g} x real time): procedure {t_proc:.1f} s, "
                  f"die {lo:.1f}..{hi:.1f} C; max |error|/sigma: {_z(p) or 'n/a'}")
            done.append(("thermal", None, p))
        for kind, sensor, p in done:
            out, t_write, t_export = _approve_and_write(c, H, S, p["calibration_id"])
            print(_write_line(kind, out, t_write, t_export))
            if sensor is not None:
                after = c.get("/api/devices/vehicle-1-imu0", headers=H).json()["truth"]["after_vehicle_calibration"]
                print(f"    {sensor} bias before {np.abs(truth[sensor]['bias']).max():.3e}, after the write "
                      f"{np.abs(np.array(after[sensor]['bias'])).max():.3e} {'m/s^2' if sensor == 'accel' else 'rad/s'}"
                      " (at the die temperature now)")
        if not args.no_thermal:
            _left_over_range(c, done[-1][2]["result"])
        print(f"end to end (register, {len(done)} procedures on the vehicle and the GX3-25 peers, approvals, "
              f"writes): {time.monotonic() - t_start:.1f} s")


def _left_over_range(c, res: dict) -> None:
    """The bias left over the thermal range after all three writes (the simulator's firmware arithmetic),
    against the thermal fit's stated 1-sigma band (``curve.sigma``, accel columns 0-2, gyro 3-5)."""
    lo, hi = res["range_c"]
    band = np.asarray(res["curve"]["sigma"])
    fc = c.app.state.devices.stream("vehicle-1").sim
    grid = np.linspace(lo, hi, 11)
    x = fc.instances[0]
    da, dg = x.thermal.offsets(grid)
    before_a, before_g = np.abs(x.model.accel.bias + da).max(), np.abs(x.model.gyro.bias + dg).max()
    ra, rg = fc.residual_bias(0, grid)
    # The reading on the thermal run's face (-z up): the one-face fit holds the scale change with
    # temperature times g as a bias change (no firmware parameter holds a scale against temperature).
    f = x.model.accel.matrix @ np.array([0.0, 0.0, -9.80665])
    sc = fc._correction(x, grid)[1].astype(float)
    on_face = ra + sc * (1.0 + x.thermal.scale_change(grid)[0]) * f
    print(f"after six-face + rate-table + thermal written, over {lo:.0f}..{hi:.0f} C (bare sensor: accel bias up to "
          f"{before_a:.3e} m/s^2, gyro {before_g:.3e} rad/s): the accel reading on the run's face varies by "
          f"{np.ptp(on_face, axis=0).max():.3e} m/s^2 and its bias left is up to {np.abs(ra).max():.3e} (of which the "
          f"scale change with temperature x g, not a firmware parameter, {np.ptp(ra - on_face, axis=0).max():.3e}); "
          f"gyro bias left up to {np.abs(rg).max():.3e} rad/s, varying by {np.ptp(rg, axis=0).max():.3e}; the fit's "
          f"stated 1-sigma band up to {band[:, :3].max():.3e} m/s^2, {band[:, 3:].max():.3e} rad/s")


if __name__ == "__main__":
    main()

"""INS/GPS replay: imulab.core.fusion versus python-ins' feedback filter, same data.

1. An hour of 200 Hz IMU with 1 Hz GPS (RMC + GGA), replayed end to end by
   ``imulab.core.fusion.replay`` (NMEA parsing, alignment with the heading from
   the GPS course, free INS, INS/GPS): target <= 2 s.
2. The study's demo loop (220 s, MEMS grade, GPS 2 m per axis) through both
   filters: ours end to end from the NMEA text; python-ins'
   ``pyins.filters.run_feedback_filter`` from the already parsed fixes (its
   parsing is not counted), started from our alignment and static gyro bias,
   with the same noise model (ARW, VRW, bias sigmas and walks, GPS sigmas) and
   covariance step (0.1 s), position + NED velocity (VD = 0, a level drive)
   measurements. Target: ours at least 3x faster; accuracy printed for both.
   (python-ins needs about a minute for these 220 s, so longer drives are left out.)

3. ``--rest``: a 300 s drive at 200 Hz with 1 Hz RMC + GGA posted to a real
   ``imulab serve`` (uvicorn, temporary SQLite) at ``POST /api/replays``: the
   body JSON-encoded once as a fixture would, the time from the request to the
   whole 201 answer (parse, validate, replay, store, respond), p50 and best of 5,
   against python-ins' feedback filter on the same drive in the same run (one
   run after a warm-up). Target: python-ins / REST >= 20x.
4. ``--upload-browser``: bench/replay_upload_browser.py (a 1 h drive uploaded
   as files in Chromium, upload end to first plot).

Timings are the best of 3 runs after a warm-up that loads the numba cache.
Run: .venv/bin/python bench/replay.py [--rest] [--upload-browser]
"""

import argparse
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np
import pandas as pd
from pyins import filters, inertial_sensor, measurements, strapdown

from imulab.core import drives, fusion, transform
from imulab.app.replays import gps

GRADE = "commercial"


def best_of(fn, n=3):
    best, out = np.inf, None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def accuracy(t, lat, lon, alt, rph, truth):
    lat_t, lon_t, alt_t = (np.interp(t, truth.t, v) for v in (truth.lat_deg, truth.lon_deg, truth.alt_m))
    yaw_t = np.rad2deg(np.unwrap(np.deg2rad(truth.rph_deg[:, 2])))
    e = transform.lla_difference_ned(lat, lon, alt, lat_t, lon_t, alt_t)
    ey = transform.wrap_deg(rph[:, 2] - np.interp(t, truth.t, yaw_t))
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))), float(np.sqrt(np.mean(ey**2)))


def long_drive(minutes):
    """Rest, then S-turns at 10-16 m/s with speed changes, then brake and rest."""
    legs = int(round((minutes * 60 - 60) / 60))
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.0)]
    speed = 10.0
    for i in range(legs):
        a = 0.2 if i % 4 == 0 else (-0.2 if i % 4 == 2 else 0.0)
        speed += 30.0 * a
        segs += [drives.Segment(30.0, yaw_rate_deg_s=3.0 if i % 2 == 0 else -3.0), drives.Segment(30.0, accel=a)]
    segs += [drives.Segment(10.0, accel=-speed / 10.0), drives.Segment(20.0)]
    return drives.simulate_drive(segs, name=f"{minutes} min", grade=GRADE, seed=3)


def run_ours(d, settings):
    init = {k: d.initial[k] for k in ("lat_deg", "lon_deg", "alt_m")}
    fixes = gps.from_nmea(d.nmea, d.t).fixes  # the one NMEA parser (imulab.devices.nmea), as the service does
    return fusion.replay(d.t, d.gyro, d.accel, fixes, initial=init, static_s=d.static_s, rate_hz=d.fs,
                         settings=settings)


def run_pyins(d, settings, res_ours):
    """python-ins' EKF on the same samples and fixes, from our alignment."""
    s = settings
    fixes = [f for f in gps.from_nmea(d.nmea).fixes if f.valid]
    imu = pd.DataFrame(np.column_stack([d.gyro - res_ours.alignment.gyro_bias, d.accel]), index=d.t,
                       columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    increments = strapdown.compute_increments_from_imu(imu, "rate")
    ft = np.array([f.t for f in fixes])
    pos = pd.DataFrame({"lat": [f.lat_deg for f in fixes], "lon": [f.lon_deg for f in fixes],
                        "alt": [f.alt_m for f in fixes]}, index=ft)
    fast = [f for f in fixes if f.speed_mps >= s.min_speed]
    vel = pd.DataFrame({"VN": [f.speed_mps * np.cos(np.deg2rad(f.course_deg)) for f in fast],
                        "VE": [f.speed_mps * np.sin(np.deg2rad(f.course_deg)) for f in fast],
                        "VD": np.zeros(len(fast))}, index=[f.t for f in fast])
    meas = [measurements.Position(pos, s.position_sd), measurements.NedVelocity(vel, s.velocity_sd)]
    gyro_model = inertial_sensor.EstimationModel(bias_sd=min(s.gyro_bias_sd, 0.01 * np.pi / 180), noise=s.gyro_noise,
                                                 bias_walk=s.gyro_bias_walk)
    accel_model = inertial_sensor.EstimationModel(bias_sd=s.accel_bias_sd, noise=s.accel_noise,
                                                  bias_walk=s.accel_bias_walk)
    al = res_ours.alignment
    pva = pd.Series({"lat": d.initial["lat_deg"], "lon": d.initial["lon_deg"], "alt": d.initial["alt_m"],
                     "VN": 0.0, "VE": 0.0, "VD": 0.0, "roll": al.roll_deg, "pitch": al.pitch_deg,
                     "heading": al.yaw_deg}, name=d.t[0])
    return filters.run_feedback_filter(pva, s.init_position_sd, s.init_velocity_sd, s.init_level_sd_deg,
                                       max(al.heading.sd_deg or 1.0, 0.5), increments, gyro_model, accel_model,
                                       measurements=meas, time_step=s.propagation_s, with_altitude=True)


def pyins_warm(settings):
    """python-ins' numba is not cached: compile it on a 30 s slice of the loop first."""
    short = drives.demo_drive("loop", grade=GRADE, seed=0)
    k = int(30 * short.fs)
    short = replace(short, t=short.t[:k], gyro=short.gyro[:k], accel=short.accel[:k],
                    nmea=[x for x in short.nmea if x[0] <= short.t[k - 1]])
    run_pyins(short, settings, run_ours(short, settings))


def rest_main(n_posts=5):
    """POST /api/replays of a 300 s drive to a real server vs python-ins' filter on the same drive."""
    import httpx

    sys.path.insert(0, os.path.dirname(__file__))
    from restclient import server

    settings = fusion.FilterSettings.for_grade(GRADE)
    d = long_drive(5)
    body = d.to_request(with_yaw=True)
    t0 = time.perf_counter()
    payload = json.dumps(body).encode()  # once, as a fixture would
    t_encode = time.perf_counter() - t0
    print(f"REST replay: {len(d.t)} IMU samples at {d.fs:.0f} Hz ({d.t[-1] - d.t[0]:.0f} s), {len(d.nmea)} NMEA lines "
          f"(RMC + GGA at 1 Hz), body {len(payload) / 1e6:.1f} MB (client encode {t_encode * 1e3:.0f} ms, not counted); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    times, decode = [], []
    with server() as (base, headers, _):
        with httpx.Client(base_url=base, headers=headers, timeout=300) as c:
            for i in range(n_posts + 1):  # the first loads the numba cache into the server
                t0 = time.perf_counter()
                r = c.post("/api/replays", content=payload)
                dt = time.perf_counter() - t0
                if r.status_code != 201:
                    raise RuntimeError(f"{r.status_code} {r.text[:300]}")
                t1 = time.perf_counter()
                res = r.json()
                decode.append(time.perf_counter() - t1)
                if i:
                    times.append(dt)
            answer_mb = len(r.content) / 1e6
            t0 = time.perf_counter()
            g = c.get(f"/api/replays/{res['id']}", params={"max_points": 4000})
            t_get = time.perf_counter() - t0
    rest = float(np.median(times))
    print(f"  POST /api/replays -> 201: p50 {rest:.3f} s, best {min(times):.3f} s over {n_posts} (answer "
          f"{answer_mb:.1f} MB, client decode {np.median(decode) * 1e3:.0f} ms not counted); GET ?max_points=4000 "
          f"{t_get * 1e3:.0f} ms ({len(g.content) / 1e6:.2f} MB)", flush=True)
    ours = best_of(lambda: run_ours(d, settings))[0]
    print(f"  the replay alone (fusion.replay in this process): {ours:.3f} s, best of 3; the REST path costs "
          f"{rest / ours:.1f}x the computation", flush=True)
    pyins_warm(settings)
    r_o = run_ours(d, settings)
    t_p, _ = best_of(lambda: run_pyins(d, settings, r_o), n=1)
    print(f"  python-ins feedback filter, same drive: {t_p:.1f} s (one run after a warm-up)")
    print(f"  python-ins / REST: {t_p / rest:.0f}x p50, {t_p / min(times):.0f}x best (target >= 20x); load average "
          f"now {os.getloadavg()[0]:.1f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rest", action="store_true", help="only the REST replay vs python-ins (section 3)")
    ap.add_argument("--upload-browser", action="store_true", help="only the 1 h upload in Chromium (section 4)")
    args = ap.parse_args()
    if args.rest:
        return rest_main()
    if args.upload_browser:
        sys.path.insert(0, os.path.dirname(__file__))
        from replay_upload_browser import main as upload_main

        return upload_main()
    settings = fusion.FilterSettings.for_grade(GRADE)

    # 1. One hour, ours only -------------------------------------------------------
    hour = long_drive(60)
    run_ours(drives.demo_drive("loop", grade=GRADE), settings)  # warm-up
    c0 = time.process_time()
    t_hour, res = best_of(lambda: run_ours(hour, settings))
    cpu_hour = (time.process_time() - c0) / 3
    h, y = accuracy(hour.t, res.ins_gps.lat_deg, res.ins_gps.lon_deg, res.ins_gps.alt_m, res.ins_gps.rph_deg,
                    hour.truth)
    n = len(hour.t)
    print(f"one hour: {n} IMU samples at {hour.fs:.0f} Hz, {len(hour.nmea)} NMEA lines")
    print(f"  imulab replay end to end: {t_hour:.2f} s wall, best of 3 ({n / t_hour:.3e} samples/s; target <= 2 s);"
          f" {cpu_hour:.2f} s CPU per run (mean; the wall time also counts other load on the machine)")
    print(f"  accuracy: horizontal RMS {h:.2f} m, heading RMS {y:.2f} deg")

    # 2. Same data through both filters ---------------------------------------------
    d = drives.demo_drive("loop", grade=GRADE, seed=0)
    t_o, r_o = best_of(lambda: run_ours(d, settings))
    pyins_warm(settings)
    t_p, r_p = best_of(lambda: run_pyins(d, settings, r_o), n=1)  # ~1 min per run
    ho, yo = accuracy(d.t, r_o.ins_gps.lat_deg, r_o.ins_gps.lon_deg, r_o.ins_gps.alt_m, r_o.ins_gps.rph_deg,
                      d.truth)
    tr = r_p.trajectory
    hp, yp = accuracy(tr.index.values, tr.lat.values, tr.lon.values, tr.alt.values,
                      tr[["roll", "pitch", "heading"]].values, d.truth)
    n = len(d.t)
    print(f"\nsame data: the study's loop ({n} samples, {len(d.nmea)} NMEA lines, {GRADE} grade, GPS 2 m)")
    print(f"{'filter':<12}{'time s':>9}{'samples/s':>12}{'horiz RMS m':>13}{'heading RMS deg':>17}")
    print(f"{'imulab':<12}{t_o:>9.3f}{n / t_o:>12.3e}{ho:>13.3f}{yo:>17.3f}")
    print(f"{'python-ins':<12}{t_p:>9.3f}{n / t_p:>12.3e}{hp:>13.3f}{yp:>17.3f}")
    print(f"speed-up {t_p / t_o:.0f}x (target >= 3x)")

if __name__ == "__main__":
    main()

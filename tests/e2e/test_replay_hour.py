"""A 1 h drive replayed from files plots in Chromium (issue 14).

An hour at 200 Hz (720,001 samples, 1 Hz RMC + GGA) is uploaded as a capture CSV
and an NMEA log (POST /api/replays/upload, as the page's form sends them), runs
as a background job, and its page draws the trajectory, attitude and uncertainty
figures: every line at most MAX_POINTS points (the page's ?max_points) spanning
the whole hour, the attitude lines holding the served data's extremes. Times are
printed by bench/replay_upload_browser.py, not asserted here.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from imulab.core import capture_csv, drives

from .test_browser import _context, _watch

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

MAX_POINTS = 4000  # views/replay.js


def _hour():
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.0)]
    segs += [drives.Segment(60.0, yaw_rate_deg_s=3.0 if i % 2 else -3.0) for i in range(59)]
    segs += [drives.Segment(10.0, accel=-1.0), drives.Segment(20.0)]
    return drives.simulate_drive(segs, fs=200.0, seed=7, yaw_deg=40.0)


def test_an_hour_long_replay_plots(live_server, browser, tmp_path):
    drive = _hour()
    csv = tmp_path / "hour.csv"
    with open(csv, "w") as f:
        capture_csv.write(f, np.column_stack([drive.t, drive.accel, drive.gyro]))
    nmea = "\n".join(f"{t:.3f},{s}" for t, s in drive.nmea).encode()
    init = drive.initial
    with live_server.client() as c, open(csv, "rb") as fh:
        r = c.post("/api/replays/upload", files={"imu": ("hour.csv", fh, "text/csv"),
                                                   "nmea": ("hour.nmea", nmea, "text/plain")},
                   data={"lat_deg": init["lat_deg"], "lon_deg": init["lon_deg"], "alt_m": init["alt_m"],
                         "yaw_deg": init["yaw_deg"], "static_s": drive.static_s, "name": "one hour"}, timeout=600)
        assert r.status_code == 202, r.text
        rid = r.json()["id"]
        deadline = time.monotonic() + 900
        while (got := c.get(f"/api/replays/{rid}", params={"max_points": MAX_POINTS}).json())["status"] != "done":
            assert got["status"] in ("queued", "running"), got.get("error")
            assert time.monotonic() < deadline, "the 1 h replay did not finish"
            time.sleep(1.0)
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)
    page.goto(f"{live_server.base_url}/#/replays/{rid}")
    for testid in ("trajectory-figure", "attitude-figure", "uncertainty-figure"):
        page.locator(f'[data-testid="{testid}"].js-plotly-plot').wait_for(timeout=120_000)
    att = page.locator('[data-testid="attitude-figure"].js-plotly-plot').evaluate(
        "el => el.data.map(t => ({name: t.name, n: t.x.length, x0: t.x[0], x1: t.x[t.x.length - 1],"
        " ymin: Math.min(...t.y.filter(Number.isFinite)), ymax: Math.max(...t.y.filter(Number.isFinite)),"
        " yaxis: t.yaxis || 'y'}))")
    sol = got["solutions"]["ins_gps"]
    assert len(sol["t"]) <= MAX_POINTS
    for tr in att:
        assert tr["n"] <= MAX_POINTS
        assert tr["x0"] <= drive.t[0] + 1 and tr["x1"] >= drive.t[-1] - 1  # the whole hour
    roll = [tr for tr in att if tr["name"] == "INS/GPS" and tr["yaxis"] == "y"][0]
    served = np.array(sol["rph_deg"])[:, 0]
    assert roll["ymin"] == pytest.approx(served.min()) and roll["ymax"] == pytest.approx(served.max())
    assert seen["errors"] == [], seen["errors"]
    ctx.close()

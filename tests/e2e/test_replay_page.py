"""The navigation replay pages in headless Chromium.

A fixture-style client posts a short simulated drive (as tests/app/test_replays_api.py,
with a mounting misalignment to estimate) with the study's sequence (compare) and the
truth; a technician opens it from the replays list. The trajectory figure must hold
the study's lines (raw, denoised, denoised + mounting, INS/GPS), the GPS fixes and the
truth at the API's coordinates; the drift table must be the API's numbers to the digits
shown; the attitude, error and uncertainty figures must be drawn. Then a longer drive
is uploaded through the form (capture CSV + NMEA log files): it runs as a background
job, the page shows its progress and then the result, decimated for display.
"""

from __future__ import annotations

from playwright.sync_api import expect
import math
import re
import time

import numpy as np
import pytest

from imulab.core import drives

from .conftest import STARTUP_S
from .test_browser import _context, _watch

pytestmark = pytest.mark.e2e

SCREENSHOT = "/tmp/imulab-replay.png"
SCREENSHOT_LIST = "/tmp/imulab-replays.png"
NAME = "E2E short drive"
#: What the page asks for (views/replay.js MAX_POINTS).
MAX_POINTS = 4000
#: Decimals the drift table shows (views/replay.js M_DECIMALS, DEG_DECIMALS).
DECIMALS = {"horizontal_rms_m": 2, "horizontal_final_m": 2, "horizontal_max_m": 2, "heading_rms_deg": 3,
            "vs_gps_rms_m": 2, "vs_gps_max_m": 2}
LABELS = {"raw": "Raw INS", "denoised": "Denoised INS", "denoised_mounting": "Denoised + mounting",
          "ins": "Free INS", "ins_gps": "INS/GPS"}
A, E2 = 6378137.0, 6.69437999014e-3  # WGS-84


def _short_drive():
    # 20 s at rest (19 s before the ramp into the acceleration: the static period), accelerate
    # (the straight run for the mounting yaw), turn, cruise: 60 s at 50 Hz.
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.5), drives.Segment(15.0, yaw_rate_deg_s=6.0),
            drives.Segment(15.0)]
    return drives.simulate_drive(segs, fs=50.0, seed=3, yaw_deg=30.0, mounting_deg=(0.5, -0.3, 1.0))


def _long_drive():
    # 505 s at 200 Hz = 101,001 samples: more than the API replays inside the request
    # (service.INLINE_MAX_SAMPLES = 100,000), so the upload becomes a background job.
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.0), drives.Segment(60.0, yaw_rate_deg_s=6.0),
            drives.Segment(60.0, yaw_rate_deg_s=-6.0), drives.Segment(355.0)]
    return drives.simulate_drive(segs, fs=200.0, seed=5, yaw_deg=-112.0)


def _settled(server, timeout_s: float = 120.0) -> None:
    """Return once no replay is queued or running.

    ``imulab serve`` queues the study's two demo drives on a new database
    (replays/demo.py). They are waited for: they share the two cores, and on SQLite
    every transaction takes the write lock, so the test's drives would queue behind
    them. Each is polled by id (GET /api/replays loads every stored result).
    """
    deadline = time.monotonic() + timeout_s
    with server.client() as c:
        pending = [r["id"] for r in c.get("/api/replays").json() if r["status"] in ("queued", "running")]
        for rid in pending:
            while c.get(f"/api/replays/{rid}", params={"max_points": 100}).json()["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, f"replay {rid} still running after {timeout_s:g} s"
                time.sleep(0.5)


def _post(server, drive) -> dict:
    body = drive.to_request(with_yaw=True)
    body.update(compare=True, truth=drive.truth.to_dict(), name=NAME, mounting={"run_start_s": 20.0, "run_end_s": 30.0})
    with server.client() as c:
        # The replay runs inside this request: on a loaded machine it takes longer than the client's 30 s.
        r = c.post("/api/replays", json=body, timeout=STARTUP_S)
        assert r.status_code == 201, r.text
        return c.get(f"/api/replays/{r.json()['id']}", params={"max_points": MAX_POINTS}).json()


def _local(lat0, lon0, alt0):
    """lat/lon -> (north, east) m about the start on the WGS-84 radii there (plots/nav.js localFrame)."""
    s = math.sin(math.radians(lat0))
    w = math.sqrt(1 - E2 * s * s)
    rn, rm = A / w, A * (1 - E2) / w**3
    return (lambda lat: np.radians(np.asarray(lat) - lat0) * (rm + alt0),
            lambda lon: np.radians(np.asarray(lon) - lon0) * (rn + alt0) * math.cos(math.radians(lat0)))


def _figure(page, testid: str) -> list[dict]:
    plot = page.locator(f'[data-testid="{testid}"].js-plotly-plot')
    plot.wait_for(timeout=20_000)
    return plot.evaluate("el => el.data.map(t => ({name: t.name, meta: t.meta, x: t.x, y: t.y, yaxis: t.yaxis || 'y',"
                         " visible: t.visible === undefined ? true : t.visible}))")


def _assert_drift(page, res):
    """Every drift cell shows the API's number rounded to the decimals the table uses."""
    for key, d in res["drift"].items():
        for field, decimals in DECIMALS.items():
            cell = page.locator(f'[data-testid="drift-{key}-{field}"]')
            if d.get(field) is None:
                assert cell.count() == 0 or cell.inner_text().strip() == "\u2013", (key, field)
                continue
            text = cell.inner_text().strip()
            shown = len(text.split(".")[1]) if "." in text else 0
            assert shown == decimals, (key, field, text)
            assert abs(float(text) - d[field]) <= 0.5 * 10.0**-decimals * (1 + 1e-9), (key, field, text, d[field])


def _assert_started_before_finished(page):
    """Issue 15 "finished_at before created_at": the page head's start and finish (to the ms in their datetime)."""
    started, finished = page.locator(".page-head .meta time").evaluate_all("els => els.map(e => e.dateTime)")
    assert started <= finished, (started, finished)


def _heading_in_words(page, live_server):
    """Issue 15 "predicted heading error 401.1 deg": a drive of commercial MEMS gyros (the demo drives' grade)
    replayed without its heading, the replay checks whether gyrocompassing could find it; the replay page says
    it cannot in words, and quotes no heading error beyond a half turn (that is no heading at all)."""
    segs = [drives.Segment(20.0), drives.Segment(10.0, accel=1.5), drives.Segment(15.0)]
    drive = drives.simulate_drive(segs, fs=50.0, seed=1, yaw_deg=30.0, grade="commercial")  # 315 deg: no heading
    body = drive.to_request()  # no initial yaw: heading "auto"
    body.update(name="E2E drive without a heading")  # not a link named NAME
    with live_server.client() as c:
        r = c.post("/api/replays", json=body, timeout=STARTUP_S)
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        checks = c.get(f"/api/replays/{rid}", params={"max_points": 100}).json()["checks"]
    (check,) = [k for k in checks if k["name"] == "gyrocompass_feasible"]
    page.goto(f"{live_server.base_url}/#/replays/{rid}")
    detail = page.locator('[data-testid="check"][data-name="gyrocompass_feasible"] .detail')
    detail.wait_for(timeout=20_000)
    text = detail.inner_text()
    quoted = [float(v) for v in re.findall(r"heading error ([\d.]+) deg", text)]
    assert all(v <= 180 for v in quoted), text
    assert check["value"] > 180 and not check["passed"], check  # the gyros' bias swamps Earth's rate
    assert not quoted and "cannot sense Earth's rate" in text, text
    _assert_started_before_finished(page)


def _study_page(page, live_server, res):
    """The posted simulated drive: list -> replay page, figures and drift table."""
    assert set(res["variants"]) == {"raw", "denoised", "denoised_mounting"} and res["truth"]
    # List -> replay, by clicking.
    page.goto(f"{live_server.base_url}/#/replays")
    row = page.locator(f'[data-testid="replays-table"] tr[data-replay="{res["id"]}"]')
    row.wait_for()
    assert row.locator('[data-testid="replay-status"]').inner_text().strip().endswith("Done")
    # The list's drift summary: raw INS final error and INS/GPS RMS against the truth.
    cells = row.locator("td.num.mono").all_inner_texts()
    drift = res["drift"]
    assert cells == [f"{drift['raw']['horizontal_final_m']:.2f}", f"{drift['ins_gps']['horizontal_rms_m']:.2f}"]
    page.get_by_role("link", name=NAME).click()
    page.wait_for_selector('[data-testid="drift-table"]')
    assert page.evaluate("location.hash") == f"#/replays/{res['id']}"
    assert page.locator('[data-testid="replay-name"]').inner_text() == NAME
    _assert_started_before_finished(page)

    # Trajectories: the study's lines, the GPS fixes and the truth, at the API's coordinates.
    traj = _figure(page, "trajectory-figure")
    by_name = {t["name"]: t for t in traj}
    assert set(LABELS.values()) | {"GPS fixes", "Truth"} <= set(by_name)
    init = res["params"]["initial"]
    north, east = _local(init["lat_deg"], init["lon_deg"], init["alt_m"])
    for key, label in LABELS.items():
        sol = res["variants"].get(key) or res["solutions"][key]
        t = by_name[label]
        # The same formula in double precision on both sides: equal to rounding (1 um).
        np.testing.assert_allclose(t["x"], east(sol["lon_deg"]), atol=1e-6)
        np.testing.assert_allclose(t["y"], north(sol["lat_deg"]), atol=1e-6)
    assert by_name["Free INS"]["visible"] == "legendonly"  # a variant repeats it; one click shows it
    # Every line fits in one view of this short drive: no "fit" buttons.
    assert page.locator('[data-testid="trajectory-figure"] .updatemenu-button').count() == 0
    assert len(by_name["GPS fixes"]["x"]) == len([f for f in res["gps"] if f[6] is not False]) == len(res["gps"])
    np.testing.assert_allclose(by_name["Truth"]["y"], north(res["truth"]["lat_deg"]), atol=1e-6)
    assert "Every one of the 3,001 IMU samples is drawn" in page.locator('[data-testid="decimation"]').inner_text()

    # Drift table: the API's numbers to the digits shown, one row per solution.
    assert page.locator('[data-testid="drift-table"] tbody tr').count() == len(res["drift"]) == 5
    _assert_drift(page, res)

    # Attitude: roll, pitch, yaw panels, each with the truth and the five solutions.
    att = _figure(page, "attitude-figure")
    assert sorted({t["yaxis"] for t in att}) == ["y", "y2", "y3"]
    assert len(att) == 3 * 6
    aided_roll = next(t for t in att if t["meta"] == "ins_gps" and t["yaxis"] == "y")
    np.testing.assert_allclose(aided_roll["y"], [r[0] for r in res["solutions"]["ins_gps"]["rph_deg"]], atol=1e-12)

    # Errors against the truth: per solution horizontal and heading; the RMS of the
    # drawn INS/GPS error is the table's. The page measures in the local frame on the
    # WGS-84 radii, the API by haversine on a sphere of the equatorial radius: the
    # radii differ by up to 0.2 % at 45 deg, so 0.5 % bounds the difference.
    err = _figure(page, "error-figure")
    horiz = {t["meta"]: t for t in err if t["yaxis"] == "y"}
    assert set(horiz) == set(LABELS)
    y = np.array([v if v is not None else 0.0 for v in horiz["ins_gps"]["y"]])
    assert math.sqrt(np.mean(y**2)) == pytest.approx(res["drift"]["ins_gps"]["horizontal_rms_m"], rel=5e-3)
    assert y[-1] == pytest.approx(res["drift"]["ins_gps"]["horizontal_final_m"], rel=5e-3)

    # Filter uncertainty: the covariance after each GPS update.
    unc = _figure(page, "uncertainty-figure")
    first = next(t for t in unc if t["name"].startswith("horizontal"))
    assert len(first["x"]) == len(res["uncertainty"]["t"])
    names = res["uncertainty"]["state_names"]
    sd = np.asarray(res["uncertainty"]["sd"])
    np.testing.assert_allclose(first["y"], np.hypot(sd[:, names.index("r_n")], sd[:, names.index("r_e")]), rtol=1e-12)

    # Alignment, mounting estimate, checks.
    assert "roll" in page.locator('[data-testid="mounting"]').inner_text()
    assert page.locator('[data-testid="check"]').count() == len(res["checks"])

    page.evaluate("document.activeElement.blur()")
    page.screenshot(path=SCREENSHOT, full_page=True)


def _write_files(drive, tmp_path, *, nmea_shift=0.0):
    rows = np.column_stack([drive.t, drive.accel, drive.gyro])
    csv = tmp_path / "drive.csv"
    csv.write_text("t,ax,ay,az,gx,gy,gz\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n")
    log = tmp_path / "drive.nmea"
    log.write_text("\n".join(f"{t + nmea_shift:.3f},{s}" for t, s in drive.nmea) + "\n")
    return csv, log


def _fill(page, drive, csv, log, name):
    page.set_input_files("#replay-imu", str(csv))
    page.set_input_files("#replay-nmea", str(log))
    init = drive.initial
    page.fill("#replay-lat_deg", f"{init['lat_deg']}")
    page.fill("#replay-lon_deg", f"{init['lon_deg']}")
    page.fill("#replay-alt_m", f"{init['alt_m']}")
    page.fill("#replay-yaw_deg", f"{init['yaw_deg']}")
    page.fill("#replay-static_s", f"{drive.static_s}")
    page.fill("#replay-name", name)


def _upload(page, live_server, tmp_path, short, drive, files, seen):
    """Files through the form: a fixable error each side, then a long drive as a background job."""
    page.goto(f"{live_server.base_url}/#/replays")
    page.wait_for_selector("#replay-imu")  # the form does not wait for the list

    # Fixable input first: a missing rest period is caught in the page, NMEA times off
    # the IMU clock by the API; each message lands under its field.
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    csv, log = _write_files(short, bad_dir, nmea_shift=1000.0)
    _fill(page, short, csv, log, "bad drive")
    page.fill("#replay-static_s", "")
    page.locator('[data-testid="upload-submit"]').click()
    expect(page.locator("#replay-static_s-error")).to_contain_text("rest period")  # waits for the page
    page.fill("#replay-static_s", f"{short.static_s}")
    with page.expect_response(lambda r: r.url.endswith("/api/replays/upload")) as bad:
        page.locator('[data-testid="upload-submit"]').click()
    assert bad.value.status == 422
    page.wait_for_selector('#replay-nmea[aria-invalid="true"]')
    assert "outside the IMU record" in page.locator("#replay-nmea-error").inner_text()
    assert page.evaluate("location.hash") == "#/replays"
    # Chromium logs the refused upload as a failed resource load; that one is expected.
    seen["errors"] = [e for e in seen["errors"] if "status of 422" not in e]

    # A drive longer than the inline limit: queued, replayed in the background.
    csv, log = files
    _fill(page, drive, csv, log, "E2E uploaded drive")
    assert page.locator("#replay-compare").is_checked()
    responses = []
    page.on("response", lambda r: responses.append(r) if re.search(r"/api/replays/\d+\?max_points=", r.url) else None)
    with page.expect_response(lambda r: r.url.endswith("/api/replays/upload"), timeout=30_000) as up:
        page.locator('[data-testid="upload-submit"]').click()
    assert up.value.status == 202, up.value.text()
    rid = up.value.json()["id"]
    page.wait_for_function(f"() => location.hash === '#/replays/{rid}'")
    page.wait_for_selector('[data-testid="drift-table"]', timeout=90_000)
    # The first look found it queued or running: the page showed the progress bar then.
    first = next(r for r in responses if f"/api/replays/{rid}?" in r.url).json()["status"]
    assert first in ("queued", "running", "done")
    if first != "done":
        assert page.evaluate("window.__sawProgress") is True
    assert page.locator('[data-testid="replay-status"]').first.inner_text().strip().endswith("Done")

    # Decimated for display: at most MAX_POINTS per line (every k-th stored sample), the stride stated on the page.
    with live_server.client() as c:
        shown = c.get(f"/api/replays/{rid}", params={"max_points": MAX_POINTS}).json()
    traj = _figure(page, "trajectory-figure")
    lines = {t["name"]: t for t in traj}
    assert {"Raw INS", "Denoised INS", "INS/GPS", "GPS fixes"} <= set(lines)
    assert "Denoised + mounting" not in lines  # the upload gives no mounting option
    assert "Truth" not in lines
    t_shown = shown["solutions"]["ins_gps"]["t"]
    n = len(lines["INS/GPS"]["x"])
    assert n == len(t_shown) <= MAX_POINTS
    stride = round((t_shown[1] - t_shown[0]) * drive.fs)
    assert stride * n >= len(drive.t) - stride  # every stride-th sample over the whole drive
    note = page.locator('[data-testid="decimation"]').inner_text()
    assert f"{n:,} points per line, one every {stride} IMU samples" in note, note
    # The free INS drifts kilometres off: the view opens on the GPS path, a button fits everything.
    fig = page.locator('[data-testid="trajectory-figure"].js-plotly-plot')

    def view():
        return fig.evaluate("el => ({x: el._fullLayout.xaxis.range, y: el._fullLayout.yaxis.range})")

    def inside(v, x, y):
        return v["x"][0] <= x <= v["x"][1] and v["y"][0] <= y <= v["y"][1]

    gps, raw = lines["GPS fixes"], lines["Raw INS"]
    v = view()
    assert all(inside(v, x, y) for x, y in zip(gps["x"], gps["y"]))
    assert not inside(v, raw["x"][-1], raw["y"][-1])
    assert "drift out of it" in page.locator('[data-testid="fit-note"]').inner_text()
    page.locator(".updatemenu-button", has_text="Show all lines").click()
    for _ in range(50):  # Plotly relayouts asynchronously
        if inside(view(), raw["x"][-1], raw["y"][-1]):
            break
        page.wait_for_timeout(100)
    assert inside(view(), raw["x"][-1], raw["y"][-1])
    # A recorded drive has no truth: the table holds the distances to the GPS fixes only.
    assert page.locator('[data-testid="drift-ins_gps-horizontal_rms_m"]').count() == 0
    _assert_drift(page, shown)
    assert page.locator('[data-testid="no-truth"]').is_visible()
    _figure(page, "attitude-figure")
    _figure(page, "uncertainty-figure")

    # Back in the list: done, with its drift summary.
    page.get_by_role("link", name="Replays", exact=True).first.click()
    row = page.locator(f'[data-testid="replays-table"] tr[data-replay="{rid}"]')
    row.wait_for(timeout=60_000)  # GET /api/replays reads every stored result (the demos' too)
    assert row.locator('[data-testid="replay-status"]').inner_text().strip().endswith("Done")
    assert row.locator("td.num.mono").all_inner_texts()[1] == f"{shown['drift']['ins_gps']['vs_gps_rms_m']:.2f}"
    page.screenshot(path=SCREENSHOT_LIST, full_page=True)


def test_replay_pages(live_server, browser, tmp_path):
    # One server for both flows: each new server replays the two demo drives first.
    short, long = _short_drive(), _long_drive()
    files = _write_files(long, tmp_path)  # while the server replays its demo drives
    _settled(live_server)
    res = _post(live_server, short)
    ctx = _context(browser, live_server, live_server.token)
    # Remember whether the replay page ever showed its progress bar (it may be gone by the next look).
    ctx.add_init_script("""
      window.__sawProgress = false;
      new MutationObserver(() => {
        const bar = document.querySelector('[data-testid="pending"] [data-testid="replay-progress"]');
        if (bar) window.__sawProgress = true;
      }).observe(document, { childList: true, subtree: true });
    """)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)

    _heading_in_words(page, live_server)
    _study_page(page, live_server, res)
    _upload(page, live_server, tmp_path, short, long, files, seen)

    assert seen["external"] == [], f"the page asked outside the server: {seen['external']}"
    assert seen["errors"] == [], f"errors in the page: {seen['errors']}"
    ctx.close()

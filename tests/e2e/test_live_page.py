"""The live devices page in headless Chromium, against `imulab serve --simulate`.

The server connects a simulated 3DM-GX3-25 (on a pty, read by the real
driver), a simulated rate table and a simulated GPS at start. The page must
list the three with their status, stream the IMU over the WebSocket into the
Plotly figure (its traces grow), show the stats line and the simulator's truth
as the API reports it, and disconnect a device.
"""

from __future__ import annotations

import re

import pytest

from .conftest import migrated_with_token, running_server
from .test_browser import _context, _watch

pytestmark = pytest.mark.e2e

SCREENSHOT = "/tmp/imulab-live.png"
G0 = 9.80665


@pytest.fixture()
def simulated_server(fresh_database, tmp_path):
    """Like conftest's live_server, with --simulate (and a fixed simulator seed)."""
    token = migrated_with_token(fresh_database)
    with running_server(fresh_database, token, tmp_path, simulate=True,
                        env={"IMULAB_SIMULATE_SEED": "3", "TMPDIR": str(tmp_path),
                             # the bench of this page's test; the flight controller has its own (test_vehicle_page.py)
                             "IMULAB_SIMULATE_AUTOPILOT": "none"}) as server:
        yield server


def _trace_length(page) -> int:
    return page.evaluate("() => { const el = document.querySelector('[data-testid=live-plot]');"
                         " return el && el.data ? el.data[0].x.length : 0; }")


def test_live_page_lists_devices_and_streams_the_imu(simulated_server, browser):
    with simulated_server.client() as c:
        devs = c.get("/api/devices").json()
    assert [d["kind"] for d in devs] == ["imu", "rate-table", "gps", "chamber"]
    imu = devs[0]
    ctx = _context(browser, simulated_server, simulated_server.token)
    page = ctx.new_page()
    seen = _watch(page, simulated_server.base_url)
    page.goto(f"{simulated_server.base_url}/#/units")
    page.get_by_role("link", name="Devices").click()  # the nav entry
    page.wait_for_selector('[data-testid="devices-table"]')
    for d in devs:
        assert page.locator(f'tr[data-device="{d["id"]}"]').count() == 1
    assert page.locator(f'[data-testid="status-{imu["id"]}"]').inner_text() == "streaming"
    assert page.locator('[data-testid="status-rate-table-1"]').inner_text() == "ready"

    # The figure fills from the WebSocket and keeps growing.
    page.wait_for_function("() => { const el = document.querySelector('[data-testid=live-plot]');"
                           " return el && el.data && el.data[0].x.length > 20; }", timeout=10_000)
    n1 = _trace_length(page)
    page.wait_for_function(f"() => document.querySelector('[data-testid=live-plot]').data[0].x.length > {n1 + 25}",
                           timeout=10_000)
    lengths = page.evaluate("() => document.querySelector('[data-testid=live-plot]').data.map(t => t.x.length)")
    assert len(lengths) == 7 and len(set(lengths)) == 1  # accel xyz, gyro xyz, |accel|: drawn together
    norm = page.evaluate("() => { const d = document.querySelector('[data-testid=live-plot]').data[6].y;"
                         " return d.reduce((a, b) => a + b, 0) / d.length; }")
    assert abs(norm - G0) < 0.2  # at rest |accel| is g (bias and scale errors of a few tens of mg)
    page.wait_for_function("() => document.querySelector('[data-testid=live-stats]').textContent.includes('Hz measured')",
                           timeout=5_000)
    stats = page.locator('[data-testid="live-stats"]').inner_text()
    assert "set 200 Hz" in stats and "gaps 0" in stats and "discarded 0 B" in stats
    # Issue 15's "measured rate shown as 0.0, - or 210.7 Hz": a number, near the set rate. The page counts
    # records over >= 2 s of wall time (RATE_MIN_SPAN_S); blocks read up to ~0.2 s late at either end of
    # that span (a loaded machine) move the count by at most 2 x 0.2 s x 200 Hz = 80 of 400: +-20 %.
    page.wait_for_function("() => /[0-9] Hz measured/.test(document.querySelector('[data-testid=live-stats]')"
                           ".textContent)", timeout=10_000)  # a dash until the span is 2 s
    stats = page.locator('[data-testid="live-stats"]').inner_text()
    measured = float(re.search(r"([0-9.]+) Hz measured", stats).group(1))
    assert 160.0 <= measured <= 240.0, stats
    assert page.locator('[data-testid="live-status"]').inner_text() == "streaming"

    # The simulator's truth, as the API reports it (mg, 3 decimals).
    bias_mg = ", ".join(f"{b * 1000 / G0:.3f}" for b in imu["truth"]["accel"]["bias"]).replace("-0.000", "0.000")
    assert page.locator('[data-testid="truth-accel-bias"]').inner_text() == f"bias [{bias_mg}] mg"
    page.wait_for_timeout(800)  # a fuller window for the screenshot
    page.screenshot(path=SCREENSHOT, full_page=True)

    # Disconnect the GPS from the page (a confirm dialog first).
    page.once("dialog", lambda d: d.accept())
    page.locator('tr[data-device="gps-1"] button', has_text="Disconnect").click()
    page.wait_for_selector('tr[data-device="gps-1"]', state="detached", timeout=5_000)
    with simulated_server.client() as c:
        assert [d["id"] for d in c.get("/api/devices").json()] == [imu["id"], "rate-table-1", "chamber-1"]
    assert seen["errors"] == [] and seen["external"] == []
    ctx.close()

"""The thermal run page in headless Chromium against ``imulab serve --simulate`` with a fast chamber.

A technician creates a run on the Thermal page (three temperatures, short
captures), starts it, watches the live temperatures, progress and estimated
end, reloads the page in the middle (it comes back to the same run), and
reads the verdict at the end with the bias-against-temperature figures and a
link to the stored calibration. The simulated chamber runs ``SPEED`` times
faster than real time (``IMULAB_SIMULATE_CHAMBER_SPEED``). Screenshots:
/tmp/imulab-thermal-e2e-*.png.
"""

from __future__ import annotations

import json
import re

import httpx
import pytest

from tests.e2e.conftest import running_server, migrated_with_token

pytestmark = pytest.mark.e2e

SPEED = 900
SHOT = "/tmp/imulab-thermal-e2e-{}.png"
RUN_TIMEOUT_MS = 240_000  # the run takes ~20 s alone; a loaded 2-core box needs far more


@pytest.fixture()
def fast_server(fresh_database, tmp_path):
    token = migrated_with_token(fresh_database, name="Ann Technician")
    with running_server(fresh_database, token, tmp_path, simulate=True,
                        env={"IMULAB_SIMULATE_SEED": "7", "IMULAB_SIMULATE_CHAMBER_SPEED": str(SPEED)}) as server:
        yield server


def test_a_thermal_run_in_the_browser(browser, fast_server):
    serial = "TH-E2E-1"
    r = httpx.post(f"{fast_server.base_url}/api/units", json={"serial": serial, "model": "3DM-GX3-25"},
                   headers=fast_server.headers(), timeout=30)
    assert r.status_code == 201, r.text
    # a loaded machine: the simulated unit may still be reconnecting
    import time

    deadline = time.monotonic() + 120
    while True:
        d = httpx.get(f"{fast_server.base_url}/api/devices/imu-1", headers=fast_server.headers(), timeout=30).json()
        if d.get("status") == "streaming":
            break
        assert time.monotonic() < deadline, f"the simulated IMU does not stream: {d.get('status')} {d.get('message')}"
        time.sleep(0.5)
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(fast_server.token)})")
    page = ctx.new_page()
    page.goto(f"{fast_server.base_url}/#/thermal")
    page.wait_for_selector("[data-testid=start]")
    page.fill("#th-unit", serial)
    page.fill("#th-setpoints", "0, 15, 30")
    page.fill("#th-capture", "3")
    page.fill("#th-ramp", "10")
    # a wrong list of temperatures is refused in words, with nothing created
    page.fill("#th-setpoints", "20, 25")
    page.click("[data-testid=start]")
    err = page.wait_for_selector("[data-testid=error]")
    text = err.inner_text()
    assert "Temperatures" in text and "setpoints_c" not in text and "/api" not in text, text
    page.fill("#th-setpoints", "0, 15, 30")
    page.click("[data-testid=start]")
    page.wait_for_selector("[data-testid=state][data-state=awaiting_operator]")
    assert re.search(r"#/thermal/\d+$", page.url), page.url
    assert "Put the unit in the chamber" in page.inner_text("[data-testid=message]")
    page.click("[data-testid=begin]")
    page.wait_for_selector("[data-testid=state][data-state=positioning], [data-testid=state][data-state=capturing]")
    # live: the unit's temperature, the estimated end, the temperature figure
    page.wait_for_function("() => /unit -?\\d/.test(document.querySelector('[data-testid=imu-temp]')?.textContent || '')")
    assert page.locator("[data-testid=eta]").count() == 1
    page.wait_for_selector("[data-testid=temperature-plot].js-plotly-plot")
    page.screenshot(path=SHOT.format("running"), full_page=True)
    # a reload in the middle (or, on a slow machine, at the end) lands on the same run
    page.wait_for_function("() => /^[123] of 3/.test(document.querySelector('[data-testid=step-count]')?.textContent || '')",
                           timeout=RUN_TIMEOUT_MS)
    page.reload()
    page.wait_for_selector("[data-testid=state]")
    assert page.locator("[data-testid=state]").get_attribute("data-state") in ("positioning", "capturing", "done")
    # the verdict of the morning
    page.wait_for_selector("[data-testid=state][data-state=done]", timeout=RUN_TIMEOUT_MS)
    verdict = page.wait_for_selector("[data-testid=verdict-text]")
    assert verdict.inner_text().startswith("Passed"), page.inner_text("[data-testid=verdict]")
    assert page.locator("[data-testid=calibration-link]").count() == 1
    assert page.inner_text("[data-testid=step-count]").startswith("3 of 3")
    # bias against temperature, three axes, measured points and the fitted curve with its band
    page.wait_for_function("() => (document.querySelector('[data-testid=accel-plot]')?.data || []).length === 9")
    page.wait_for_function("() => (document.querySelector('[data-testid=gyro-plot]')?.data || []).length === 9")
    body = page.inner_text("main") if page.locator("main").count() else page.inner_text("body")
    assert "/api" not in body and "_c" not in body and "setpoint_c" not in body
    page.screenshot(path=SHOT.format("done"), full_page=True)
    # the stored calibration's own page: the curves, the coefficients, the checks
    page.click("[data-testid=calibration-link]")
    page.wait_for_selector("[data-testid=parameters]")
    page.wait_for_function("() => (document.querySelector('[data-testid=accel-plot]')?.data || []).length === 9")
    assert "Thermal calibration" in page.inner_text("h1")
    assert page.locator("[data-testid=accel-poly] tbody tr").count() == 3
    page.screenshot(path=SHOT.format("calibration"), full_page=True)
    ctx.close()

"""The vehicles page in headless Chromium against `imulab serve --simulate` (a simulated PX4 over MAVLink).

A technician sees the vehicle, its three IMUs and its parameters, but no write button; a
supervisor writes an approved calibration of IMU 0 after a confirmation, and the page says
it was written and verified; the vehicle then holds the export's values.
"""

from __future__ import annotations

import numpy as np
import pytest

from imulab.core import earth

from .conftest import migrated_with_token, running_server
from .test_browser import _context, _watch

pytestmark = pytest.mark.e2e

SCREENSHOT = "/tmp/imulab-vehicles.png"


@pytest.fixture()
def vehicle_server(fresh_database, tmp_path):
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker

    token = migrated_with_token(fresh_database)
    eng = make_engine(fresh_database)
    try:
        with make_sessionmaker(eng)() as s:
            _, sup = create_token(s, role="supervisor", name="e2e-supervisor")
            s.commit()
    finally:
        eng.dispose()
    with running_server(fresh_database, token, tmp_path, simulate=True,
                        env={"IMULAB_SIMULATE_SEED": "4", "TMPDIR": str(tmp_path)}) as server:
        yield server, sup


def _approved_calibration(server, sup, imu) -> dict:
    """An accel calibration of the vehicle's IMU from captures made of its truth, approved by the supervisor."""
    rng = np.random.default_rng(0)
    t = imu["truth"]["accel"]
    b, m = np.array(t["bias"]), np.array(t["matrix"])
    faces = {f: (b + m @ (earth.G0 * np.asarray(earth.FACE_UP[f])) + rng.normal(0, 2e-3, (200, 3))).tolist()
             for f in earth.FACES}
    with server.client() as c:
        h = server.headers(sup)
        assert c.post("/api/units", json={"serial": imu["serial"], "model": imu["model"]}, headers=h).status_code == 201
        r = c.post(f"/api/units/{imu['serial']}/accel-calibrations", headers=h,
                   json={"rate_hz": 100.0, "units": "m/s^2", "faces": faces})
        assert r.status_code == 201, r.text
        cal = r.json()
        assert c.post(f"/api/calibrations/{cal['id']}/approve", headers=h).status_code == 200
    return cal


def test_vehicle_page_lists_imus_and_writes_an_approved_calibration(vehicle_server, browser):
    server, sup = vehicle_server
    with server.client() as c:
        imu = c.get("/api/devices/vehicle-1-imu0").json()
    cal = _approved_calibration(server, sup, imu)

    # A technician: the vehicle, its IMUs, its parameters; no write button.
    ctx = _context(browser, server, server.token)
    page = ctx.new_page()
    seen = _watch(page, server.base_url)
    page.goto(f"{server.base_url}/#/units")
    page.get_by_role("link", name="Vehicles").click()
    card = page.locator('[data-testid="vehicle-vehicle-1"]')
    card.wait_for()
    assert card.locator('[data-testid="vehicle-status"]').inner_text() == "connected"
    assert card.locator("tr[data-imu]").count() == 3
    row = card.locator('tr[data-imu="vehicle-1-imu0"]')
    assert imu["serial"] in row.inner_text()
    assert "A supervisor writes" in row.inner_text()
    assert page.locator(f'[data-testid="write-{cal["id"]}"]').count() == 0
    card.locator('[data-testid="vehicle-parameters"] summary').click()
    card.locator('[data-testid="param-filter"]').fill("CAL_ACC0")
    page.wait_for_selector('tr[data-param="CAL_ACC0_XOFF"]')
    assert card.locator('tr[data-param="CAL_ACC0_XOFF"] td.num').inner_text() == "0"
    assert "/api/" not in card.inner_text() and "udpout" not in card.inner_text()  # the address is behind a disclosure
    ctx.close()

    # A supervisor: Write calibration, confirm, written and verified.
    ctx = _context(browser, server, sup)
    page = ctx.new_page()
    seen2 = _watch(page, server.base_url)
    page.goto(f"{server.base_url}/#/vehicles")
    button = page.locator(f'[data-testid="write-{cal["id"]}"]')
    button.wait_for()
    button.click()
    confirm = page.locator(f'[data-testid="confirm-{cal["id"]}"]')
    assert "Write the accelerometer calibration (revision 1)" in confirm.inner_text()
    page.locator(f'[data-testid="confirm-write-{cal["id"]}"]').click()
    result = page.locator('[data-testid="write-result"]')
    result.wait_for(timeout=30_000)
    assert result.get_attribute("data-outcome") == "verified", result.inner_text()
    assert "Written and verified" in result.inner_text()
    page.screenshot(path=SCREENSHOT, full_page=True)
    with server.client() as c:
        params = c.get("/api/devices/vehicle-1/parameters").json()
    assert params["CAL_ACC0_XOFF"] == pytest.approx(cal["bias"][0], rel=1e-6)
    assert params["CAL_ACC0_XSCALE"] == pytest.approx(1.0 / cal["scale"][0], rel=1e-6)
    # The IMUs not registered as units answer 404 to their calibrations (the page says so in words).
    errors = [e for e in seen["errors"] + seen2["errors"] if "status of 404" not in e]
    assert errors == [] and seen["external"] == [] and seen2["external"] == []
    ctx.close()

"""The vehicles page in headless Chromium against `imulab serve --simulate` (a simulated PX4 over MAVLink).

A technician sees the vehicle, its three IMUs and its parameters, but no write button; a
supervisor writes an approved calibration of IMU 0 after a confirmation, and the page says
it was written and verified; the vehicle then holds the export's values; the write is listed
in the vehicle's record, and Undo (confirmed) puts the values from before it back. The vehicle's three
IMUs are calibrated as one six-face batch from the Batch page (one result per IMU).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from imulab.core import earth

from .conftest import migrated_with_token, running_server
from .test_batch_page import STATE_IS, TILES, _at_review, _check, _wait
from .test_browser import _context, _watch
from .test_technician_day import Journey

pytestmark = pytest.mark.e2e

SCREENSHOT = "/tmp/imulab-vehicles.png"
UNDO_SCREENSHOT = "/tmp/imulab-vehicles-undo.png"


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
    _undo_the_write(page, server, cal)
    # The IMUs not registered as units answer 404 to their calibrations (the page says so in words).
    errors = [e for e in seen["errors"] + seen2["errors"] if "status of 404" not in e]
    assert errors == [] and seen["external"] == [] and seen2["external"] == []
    ctx.close()


def _undo_the_write(page, server, cal) -> None:
    """The write listed in the vehicle's record; Undo, confirmed in words, puts the values from before it back."""
    with server.client() as c:
        writes = c.get("/api/devices/vehicle-1/writes").json()
    assert writes[0]["calibration_id"] == cal["id"] and writes[0]["outcome"] == "verified"
    wid = writes[0]["id"]
    row = page.locator(f'tr[data-write="{wid}"]')
    row.wait_for()
    assert "Written and verified" in row.inner_text() and "e2e-supervisor" in row.inner_text()
    row.locator(f'[data-testid="undo-{wid}"]').click()
    confirm = page.locator('[data-testid="confirm-undo"]')
    assert f"Undo write {wid} (accelerometer calibration, revision 1" in confirm.inner_text()
    page.locator(f'[data-testid="confirm-undo-{wid}"]').click()
    result = page.locator('[data-testid="undo-result"]')
    result.wait_for(timeout=30_000)
    assert result.get_attribute("data-outcome") == "verified", result.inner_text()
    assert f"Write {wid} undone and verified" in result.inner_text() and "/api/" not in result.inner_text()
    page.locator(f'tr[data-write="{wid}"] [data-testid="write-outcome"]', has_text="undone by write").wait_for()
    assert page.locator(f'[data-testid="undo-{wid}"]').count() == 0
    page.screenshot(path=UNDO_SCREENSHOT, full_page=True)
    with server.client() as c:
        params = c.get("/api/devices/vehicle-1/parameters").json()
    assert params["CAL_ACC0_XOFF"] == 0 and params["CAL_ACC0_XSCALE"] == 1  # the fresh vehicle's values again


def test_the_vehicles_three_imus_as_a_batch_from_the_batch_page(vehicle_server, browser):
    """Issue 18 in the browser: the vehicle's three IMUs are one batch (they share its fixture). The
    technician puts vehicle-1-imu0..2 in three slots, takes the serials the IMUs report (the autopilot's
    uid and each sensor's id), ticks "register", starts a six-face run of 1 s captures, presses Ready six
    times and sees one result per IMU, each agreeing with its own simulated truth."""
    server, _ = vehicle_server
    t0 = time.monotonic()
    with server.client() as c:
        deadline = time.monotonic() + 60
        while True:
            imus = [d for d in c.get("/api/devices").json() if d["kind"] == "imu" and d.get("vehicle") == "vehicle-1"]
            if len(imus) == 3 and all(d["status"] == "streaming" for d in imus):
                break
            assert time.monotonic() < deadline, [(d["id"], d["status"]) for d in imus]
            time.sleep(0.5)
    ids = [d["id"] for d in sorted(imus, key=lambda d: d["instance"])]
    j = Journey(browser, server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    p = j.page
    p.goto(f"{server.base_url}/#/batch")
    p.wait_for_selector("[data-testid=start]:not([disabled])")
    while p.locator("[data-testid=slots] tbody tr").count() < 3:
        p.click("[data-testid=slot-add]")
    for i, imu_id in enumerate(ids):
        p.select_option(f"#slot-imu-{i}", imu_id)
    p.locator("[data-kind=six-face]").click()
    p.fill("#batch-capture", "1")
    p.fill("#batch-settle", "0.25")
    p.click("[data-testid=use-reported]")
    assert [p.input_value(f"#slot-serial-{i}") for i in range(3)] == [d["serial"] for d in
                                                                      sorted(imus, key=lambda d: d["instance"])]
    p.check("#batch-register")
    _check(j, "vehicle batch start form")
    p.click("[data-testid=start]")
    _wait(p, "start", STATE_IS, ["awaiting_operator", None])
    assert p.locator("[data-testid=slot]").count() == 3
    p.click("[data-testid=action-ready]")
    for k in range(1, 7):
        _at_review(p, k)
        p.click("[data-testid=action-ready]")
    _wait(p, "results", STATE_IS, ["awaiting_acceptance", None])
    assert p.evaluate(TILES) == ["awaiting_acceptance"] * 3
    truths = [t.inner_text() for t in p.locator("[data-testid=slot-truth]").all()]
    assert len(truths) == 3 and all("agrees" in t for t in truths), truths
    p.screenshot(path="/tmp/imulab-vehicle-batch.png", full_page=True)
    _check(j, "vehicle batch results")
    proc_id = int(p.url.rsplit("/", 1)[1])
    with server.client() as c:
        slots = c.get(f"/api/procedures/{proc_id}").json()["slots"]
    assert [s["imu"] for s in slots] == ids and all(s.get("result") for s in slots), slots
    print(f"vehicle batch of 3 IMUs in the browser: {time.monotonic() - t0:.1f} s")
    j.ctx.close()

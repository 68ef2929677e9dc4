"""The workbench in headless Chromium against the real server.

A fixture-style client creates a unit and a six-face accelerometer calibration
through the REST API (simulated GX3-25 data); a technician then finds it in the
browser by clicking from the units list to the unit to the calibration, and the
numbers on the page must be the API's to the digits shown.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from playwright.sync_api import expect

from imulab.core import sim

pytestmark = pytest.mark.e2e

SEED = 20240611
SERIAL = "6225-E2E01"
G0 = 9.80665  # 1 mg = 1e-3 G0 (what the page converts with)
SCREENSHOT = "/tmp/imulab-calibration.png"
FACES = ["+x", "-x", "+y", "-y", "+z", "-z"]
AXES = ["x", "y", "z"]


def _create_calibration(server) -> dict:
    faces = sim.six_face_captures(sim.ImuModel.gx3_25(SEED), fs=100.0, seconds=2.0, rng=np.random.default_rng(SEED))
    with server.client() as c:
        r = c.post("/api/units", json={"serial": SERIAL, "model": "3DM-GX3-25"})
        assert r.status_code == 201, r.text
        r = c.post(f"/api/units/{SERIAL}/accel-calibrations",
                   json={"rate_hz": 100, "units": "m/s^2", "faces": {k: np.asarray(v).tolist() for k, v in faces.items()}})
        assert r.status_code == 201, r.text
        return r.json()


def _kalibr_from_the_shortest_record(page, server):
    """Issue 15 "the Kalibr export error asks for an hour and then accepts 3 minutes": without a noise analysis
    the refusal asks for none of a given length, and a record of the fewest samples an analysis takes
    (analyses.service.MIN_SAMPLES) then gives the file."""
    from imulab.app.analyses.service import MIN_SAMPLES

    page.select_option("#export-format", "kalibr")
    page.locator('[data-testid="export"]').click()
    status = page.locator(".export-status")
    expect(status).to_contain_text("Any static record gives the file")
    assert "/api/" not in status.inner_text() and "an hour or more first" not in status.inner_text()
    a, g = sim.static_capture(sim.ImuModel.gx3_25(SEED), sim.face_attitude("-z"), 100.0, MIN_SAMPLES / 100.0,
                              np.random.default_rng(SEED))
    assert len(a) == MIN_SAMPLES
    with server.client() as c:
        r = c.post(f"/api/units/{SERIAL}/noise-analyses", json={"rate_hz": 100.0, "samples": np.hstack([a, g]).tolist()})
        assert r.status_code == 201, r.text
    with page.expect_download() as dl:
        page.locator('[data-testid="export"]').click()
    assert dl.value.suggested_filename.endswith(".yaml")
    assert "update_rate: 100" in open(dl.value.path(), encoding="utf-8").read()


def _context(browser, server, token):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(token)})")
    return ctx


def _watch(page, base_url):
    """Collect page errors, console errors and any request that leaves the server."""
    seen = {"errors": [], "external": []}
    page.on("pageerror", lambda e: seen["errors"].append(str(e)))
    page.on("console", lambda m: seen["errors"].append(m.text) if m.type == "error" and "401" not in m.text else None)
    page.on("request", lambda r: None if r.url.startswith((base_url, "data:", "blob:")) else seen["external"].append(r.url))
    return seen


def _shown(page, testid: str) -> tuple[float, int, float | None]:
    """(value, decimals shown, sigma) of the quantity element ``data-testid=testid``."""
    el = page.locator(f'[data-testid="{testid}"]')
    text = el.locator(".val").inner_text().strip()
    pm = el.locator(".pm")
    sigma = float(pm.inner_text().replace("\u00b1", "").strip()) if pm.count() else None
    decimals = len(text.split(".")[1]) if "." in text else 0
    return float(text), decimals, sigma


def _assert_shown(page, testid: str, value: float, sigma: float, *, factor: float = 1.0, offset: float = 0.0):
    """The page shows (value - offset) * factor rounded where sigma's second significant digit is."""
    shown, decimals, shown_sigma = _shown(page, testid)
    expected, s = (value - offset) * factor, abs(sigma * factor)
    # Two significant digits of the uncertainty fix the decimals (GUM 7.2.6).
    assert decimals == max(0, 1 - math.floor(math.log10(s))), (testid, shown, s)
    half_ulp = 0.5 * 10.0 ** -decimals
    assert abs(shown - expected) <= half_ulp * (1 + 1e-9), (testid, shown, expected)
    assert shown_sigma is not None and abs(shown_sigma - s) <= half_ulp * (1 + 1e-9), (testid, shown_sigma, s)


def test_technician_finds_the_calibration_the_api_created(live_server, browser):
    cal = _create_calibration(live_server)
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)

    # Units list -> unit -> calibration, by clicking.
    page.goto(f"{live_server.base_url}/")
    page.get_by_test_id("units-table").get_by_role("link", name=SERIAL).click()  # the due list links it too
    page.wait_for_selector('[data-testid="calibrations-table"]')
    assert page.locator('[data-testid="unit-serial"]').inner_text() == SERIAL
    # The row says what the calibration page says: failures and warnings apart, never "Pass, 1 not passed".
    n_fail = sum(not c["passed"] and c.get("severity") != "warning" for c in cal["checks"])
    n_warn = sum(not c["passed"] and c.get("severity") == "warning" for c in cal["checks"])
    note = page.locator('[data-testid="checks-note"]')
    if n_fail or n_warn:
        text = note.inner_text()
        assert ("failed" in text) == bool(n_fail) and ("warning" in text) == bool(n_warn), text
        assert "not passed" not in text
    page.get_by_role("link", name=f"Accelerometer calibration #{cal['id']}").click()
    page.wait_for_selector('[data-testid="parameters"]')
    assert page.evaluate("location.hash") == f"#/calibrations/{cal['id']}"
    assert page.locator('[data-testid="result"]').inner_text().strip().endswith("Pass" if cal["passed"] else "Fail")

    # Parameters: the API's numbers to the digits shown, with their 1-sigma.
    sig = cal["uncertainty"]
    for i, axis in enumerate(AXES):
        _assert_shown(page, f"scale-{axis}", cal["scale"][i], sig["scale"][i])
        _assert_shown(page, f"scale-ppm-{axis}", cal["scale"][i], sig["scale"][i], factor=1e6, offset=1.0)
        _assert_shown(page, f"bias-{axis}", cal["bias"][i], sig["bias"][i])
        _assert_shown(page, f"bias-alt-{axis}", cal["bias"][i], sig["bias"][i], factor=1000.0 / G0)
        for j in range(3):
            _assert_shown(page, f"matrix-{i}-{j}", cal["matrix"][i][j], sig["matrix"][i][j])
            if i != j:
                _assert_shown(page, f"misalignment-{i}-{j}", cal["misalignment"][i][j], sig["misalignment"][i][j])

    # Checks: every one is on the page, grouped by name, with the pass/fail summary.
    items = page.locator('[data-testid="check"]')
    assert items.count() == len(cal["checks"])
    assert sorted(items.evaluate_all("els => els.map(e => e.dataset.name)")) == sorted(c["name"] for c in cal["checks"])
    n_passed = sum(c["passed"] for c in cal["checks"])
    assert f"{n_passed} of {len(cal['checks'])}" in page.locator('[data-testid="checks-summary"]').inner_text()
    page.locator('[data-testid="check-group"][data-name="face_label"] summary').click()
    assert page.locator('[data-testid="check"][data-name="face_label"]').first.is_visible()

    # Figure: Plotly drew the six faces, and its numbers are the API's faces.
    plot = page.locator('[data-testid="faces-figure"].js-plotly-plot')
    plot.wait_for()
    figure = plot.evaluate("el => el.data.map(t => ({x: t.x, y: t.y, name: t.name, yaxis: t.yaxis}))")
    faces = cal["details"]["faces"]
    bars = [t for t in figure if t["yaxis"] == "y" and t["name"].endswith("axis")]
    assert [t["name"] for t in bars] == ["x axis", "y axis", "z axis"]
    for i, trace in enumerate(bars):
        assert trace["x"] == FACES
        want = [(faces[f]["mean"][i] - faces[f]["ideal"][i]) * 1000.0 / G0 for f in FACES]
        np.testing.assert_allclose(trace["y"], want, rtol=1e-12, atol=1e-12)
    residuals = [t for t in figure if t["yaxis"] == "y2"]
    assert len(residuals) == 3
    assert plot.locator(".barlayer .point").count() == 2 * 3 * len(FACES)  # deviation + residual bars

    # Conditions and captures.
    assert page.locator('[data-testid="gravity"]').inner_text().startswith(f"{cal['conditions']['gravity']:.5f}")
    caps = page.locator('[data-testid="captures-table"] tbody tr')
    assert caps.count() == len(cal["captures"]) == 6
    assert cal["captures"][0]["sha256"][:12] in caps.first.inner_text()

    # Export: the file the API writes, fetched with the token and saved as a download.
    with page.expect_download() as dl:
        page.locator('[data-testid="export"]').click()
    download = dl.value
    assert re.fullmatch(rf"{re.escape(SERIAL)}-accel-r{cal['revision']}\.json", download.suggested_filename)
    exported = json.loads(open(download.path(), encoding="utf-8").read())
    assert exported["id"] == cal["id"] and exported["model"]["scale"] == cal["scale"]
    _kalibr_from_the_shortest_record(page, live_server)

    page.screenshot(path=SCREENSHOT, full_page=True)
    assert seen["external"] == [], f"the page asked outside the server: {seen['external']}"
    # The browser logs the 422 of the Kalibr file asked before any noise analysis itself; anything else is a fault.
    errors = [e for e in seen["errors"] if "status of 422" not in e]
    assert errors == [], f"errors in the page: {errors}"
    ctx.close()


def test_bad_token_shows_the_sign_in_box(live_server, browser):
    ctx = _context(browser, live_server, "iml_not-a-real-token")
    page = ctx.new_page()
    page.goto(f"{live_server.base_url}/#/units")
    box = page.locator("#signin")
    box.wait_for(state="visible")
    assert "invalid or revoked token" in page.locator("#signin-message").inner_text()
    assert page.locator("#view").is_hidden()
    assert page.evaluate("localStorage.getItem('imulab.token')") is None

    # Signing in with a good token, by keyboard, brings the page back where it was.
    page.locator("#signin-token").fill(live_server.token)
    page.keyboard.press("Enter")
    page.wait_for_selector('[data-testid="units-table"]')
    assert page.evaluate("location.hash") == "#/units"
    assert page.evaluate("localStorage.getItem('imulab.token')") == live_server.token

    # Signing out removes the token and shows the box again.
    page.get_by_role("button", name="Sign out").click()
    box.wait_for(state="visible")
    assert page.evaluate("localStorage.getItem('imulab.token')") is None
    ctx.close()


def test_unit_page_leads_to_its_calibration(live_server, browser):
    """"Calibrate this unit" opens the Calibrate page with the unit filled in; no API words on the page."""
    with live_server.client() as c:
        assert c.post("/api/units", json={"serial": "6225-E2E02", "model": "3DM-GX3-25"}).status_code == 201
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)
    page.goto(f"{live_server.base_url}/#/units/6225-E2E02")
    page.wait_for_selector('[data-testid="calibrate-unit"]')
    assert "/api/" not in page.locator("main").inner_text()
    page.locator('[data-testid="calibrate-unit"]').click()
    page.wait_for_selector("#proc-unit")
    assert page.evaluate("location.hash") == "#/calibrate/6225-E2E02"
    assert page.locator("#proc-unit").input_value() == "6225-E2E02"
    assert seen["errors"] == [] and seen["external"] == []
    ctx.close()


def test_menu_and_certificate_fit_narrow_screens(live_server, browser):
    """At 900 px the menu takes at most two rows; the certificate fits a phone without sideways scrolling."""
    cal = _create_calibration(live_server)
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    page.set_viewport_size({"width": 900, "height": 800})
    page.goto(f"{live_server.base_url}/#/units")
    page.wait_for_selector("#nav a")
    rows = page.evaluate("new Set([...document.querySelectorAll('#nav a')].map(a => Math.round(a.getBoundingClientRect().top))).size")
    assert rows == 1
    bar = page.evaluate("document.querySelector('.topbar').getBoundingClientRect().height")
    link = page.evaluate("document.querySelector('#nav a').getBoundingClientRect().height")
    assert bar < 3 * link + 30, (bar, link)  # two rows of content, not four
    ctx.close()
    phone = browser.new_context(viewport={"width": 390, "height": 844},
                                extra_http_headers={"Authorization": f"Bearer {live_server.token}"})
    page = phone.new_page()
    page.goto(f"{live_server.base_url}/api/calibrations/{cal['id']}/certificate?format=html")
    page.wait_for_selector("h1")
    assert page.evaluate("document.documentElement.scrollWidth <= document.documentElement.clientWidth + 1")
    phone.close()


#: WCAG 2.1 relative luminance and contrast ratio of two computed colours ("rgb(r, g, b[, a])"), each
#: button's own background, or the first ancestor's that is not transparent.
CONTRAST = """(sel) => [...document.querySelectorAll(sel)].map((el) => {
  const rgb = (c) => c.match(/[\\d.]+/g).map(Number);
  const lum = ([r, g, b]) => [r, g, b].map((v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; })
    .reduce((a, v, i) => a + v * [0.2126, 0.7152, 0.0722][i], 0);
  const ratio = (a, b) => { const [x, y] = [lum(a), lum(b)].sort((p, q) => q - p); return (x + 0.05) / (y + 0.05); };
  const bg = (node) => { for (; node; node = node.parentElement) { const c = rgb(getComputedStyle(node).backgroundColor);
    if (c.length < 4 || c[3] > 0) return c.slice(0, 3); } return [255, 255, 255]; };
  const s = getComputedStyle(el);
  const own = bg(el), around = bg(el.parentElement);
  const edge = parseFloat(s.borderTopWidth) > 0 ? rgb(s.borderTopColor).slice(0, 3) : own;
  return {text: ratio(rgb(s.color).slice(0, 3), own), edge: Math.max(ratio(edge, around), ratio(own, around)),
          label: el.innerText, height: el.getBoundingClientRect().height};
})"""


def test_certificate_buttons_are_readable(live_server, browser):
    """Issue 15 "the certificate HTML/PDF buttons are nearly invisible on light backgrounds": their words
    stand out from their background (WCAG AA, 4.5:1); they are buttons, edged against the card around them
    (WCAG 1.4.11: a control's boundary at 3:1; the grey edge was 1.66:1),
    of a size to aim at (WCAG 2.5.8: 24 px), named in words (they were two small links "HTML", "PDF")."""
    cal = _create_calibration(live_server)
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)
    page.goto(f"{live_server.base_url}/#/calibrations/{cal['id']}")
    page.wait_for_selector("[data-testid=certificate-html]")
    buttons = page.evaluate(CONTRAST, "[data-testid^=certificate-]")
    assert [b["label"] for b in buttons] == ["Certificate (HTML)", "Certificate (PDF)"], buttons
    for b in buttons:
        assert b["text"] >= 4.5 and b["edge"] >= 3.0 and b["height"] >= 24, b
    # The text fields a technician types into are controls too: the same 3:1 edge (they were 1.8:1).
    page.goto(f"{live_server.base_url}/#/units")
    page.wait_for_selector("#unit-filter")
    fields = page.evaluate(CONTRAST, "#unit-serial, #unit-model, #unit-filter")
    assert len(fields) == 3 and all(f["edge"] >= 3.0 for f in fields), fields
    assert seen["errors"] == [] and seen["external"] == []
    ctx.close()

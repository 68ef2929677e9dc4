"""The gyroscope rate-table calibration page in headless Chromium.

A fixture-style client posts the study's 24 rate-table cases (simulated GX3-25,
level / rolled 85 deg / pitched 85 deg, 1 6 12 18 rpm, cw and ccw, whole
revolutions at 48 deg latitude) to the REST API; a technician opens the result
by clicking from the unit page. The page's parameters, study report and case
table must be the API's numbers to the digits shown, and the figures must hold
one point per pair and case.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from imulab.core import ratetable, sim

from .test_browser import _assert_shown, _context, _watch

pytestmark = pytest.mark.e2e

SEED = 20240612
SERIAL = "6225-E2E-GYRO"
LAT = 48.0
#: 60 s per case makes every rate (1, 6, 12, 18 rpm) whole revolutions, so the
#: horizontal Earth rate cancels; 10 Hz keeps the request small (24 x 600 samples).
FS, SECONDS = 10.0, 60.0
RAD_TO_DEG_H = 180.0 / math.pi * 3600.0
SCREENSHOT = "/tmp/imulab-gyro.png"
SCREENSHOT_TABLET = "/tmp/imulab-gyro-tablet.png"
AXES = ["x", "y", "z"]


def _create_calibration(server) -> dict:
    model = sim.ImuModel.gx3_25(SEED)
    rng = np.random.default_rng(SEED)
    cases = []
    for spec in ratetable.standard_cases():
        _, gyro = sim.rate_table_capture(model, spec.roll_deg, spec.pitch_deg, spec.rpm, spec.direction,
                                         fs=FS, seconds=SECONDS, rng=rng, lat_deg=LAT)
        cases.append({"roll_deg": spec.roll_deg, "pitch_deg": spec.pitch_deg, "rpm": spec.rpm,
                      "direction": spec.direction, "samples": gyro.tolist()})
    with server.client() as c:
        r = c.post("/api/units", json={"serial": SERIAL, "model": "3DM-GX3-25"})
        assert r.status_code == 201, r.text
        r = c.post(f"/api/units/{SERIAL}/gyro-calibrations",
                   json={"rate_hz": FS, "units": "rad/s", "latitude_deg": LAT, "cases": cases})
        assert r.status_code == 201, r.text
        return r.json()


def _decimals_for(sigma: float) -> int:
    """Decimals that show sigma to two significant digits (format.js decimalsFor, GUM 7.2.6)."""
    return min(12, max(0, 1 - math.floor(math.log10(abs(sigma)))))


def _assert_cell(page, testid: str, value: float, sigma: float | None, *, factor: float = 1.0, decimals: int | None = None):
    """A table cell shows value * factor rounded at sigma's second significant digit (or to `decimals`)."""
    text = page.locator(f'[data-testid="{testid}"]').inner_text().strip()
    want_dec = decimals if decimals is not None else _decimals_for(sigma * factor)
    shown_dec = len(text.split(".")[1]) if "." in text else 0
    assert shown_dec == want_dec, (testid, text, want_dec)
    assert abs(float(text) - value * factor) <= 0.5 * 10.0 ** -want_dec * (1 + 1e-9), (testid, text, value * factor)


def test_gyro_calibration_page_shows_the_api_numbers(live_server, browser):
    cal = _create_calibration(live_server)
    assert cal["kind"] == "gyro" and len(cal["cases"]) == 24 and len(cal["pairs"]) == 12
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)

    # Unit page -> calibration, by clicking.
    page.goto(f"{live_server.base_url}/#/units/{SERIAL}")
    page.get_by_role("link", name=f"Gyroscope calibration #{cal['id']}").click()
    page.wait_for_selector('[data-testid="cases-table"]')
    assert page.evaluate("location.hash") == f"#/calibrations/{cal['id']}"
    assert page.locator("#view h1").inner_text().startswith(f"Gyroscope calibration #{cal['id']}")

    # Parameters of the full model, to the digits their 1 sigma supports.
    sig = cal["uncertainty"]
    for i, axis in enumerate(AXES):
        _assert_shown(page, f"scale-{axis}", cal["scale"][i], sig["scale"][i])
        _assert_shown(page, f"scale-ppm-{axis}", cal["scale"][i], sig["scale"][i], factor=1e6, offset=1.0)
        _assert_shown(page, f"bias-{axis}", cal["bias"][i], sig["bias"][i])
        _assert_shown(page, f"bias-alt-{axis}", cal["bias"][i], sig["bias"][i], factor=RAD_TO_DEG_H)
        for j in range(3):
            _assert_shown(page, f"matrix-{i}-{j}", cal["matrix"][i][j], sig["matrix"][i][j])
            if i != j:  # misalignment in mrad
                _assert_shown(page, f"misalignment-{i}-{j}", cal["misalignment"][i][j], sig["misalignment"][i][j], factor=1e3)
    # Three mountings put gravity on one plane of up vectors: G is not observable, and the page says why.
    assert cal.get("g_sensitivity") is None
    note = page.locator('[data-testid="g-sensitivity-note"]')
    assert "Not observable" in note.inner_text() and "bias_up" not in note.inner_text()  # words (issue 15)
    assert "bias_up" in note.locator('[data-testid="error-technical"]').text_content()  # the field: in the details

    # Study report (tables 8 and 9): per-axis scale = mean of its four pair gains.
    for axis in AXES:
        pairs = [p for p in cal["pairs"] if p["axis"] == axis]
        assert len(pairs) == 4
        mean = float(np.mean([p["gain"] for p in pairs]))
        # Independent pairs: sigma of the mean = sqrt(sum sigma_i^2) / n.
        sigma = math.sqrt(sum(p["gain_sigma"] ** 2 for p in pairs)) / len(pairs)
        assert mean == pytest.approx(cal["details"]["study"]["scale"][AXES.index(axis)], rel=1e-12)
        _assert_shown(page, f"study-scale-{axis}", mean, sigma)
        for p in pairs:
            _assert_cell(page, f"study-gain-{axis}-{p['rpm']:g}", p["gain"], p["gain_sigma"])
        spread = max(p["gain"] for p in pairs) - min(p["gain"] for p in pairs)
        _assert_cell(page, f"study-spread-{axis}", spread, None, factor=1e6, decimals=0)

    # Case table: a few cells of each kind, with the 24 cases and 12 pairs.
    assert page.locator('[data-testid="cases-table"] tr[data-case]').count() == 24
    for i in (0, 9, 22):
        c = cal["cases"][i]
        for j, axis in enumerate(AXES):
            _assert_cell(page, f"case-{i}-mean-{axis}", c["mean"][j], c["sigma"][j])
            _assert_cell(page, f"case-{i}-res-{axis}", c["residual"][j], c["sigma"][j], factor=RAD_TO_DEG_H)
            ref = page.locator(f'[data-testid="case-{i}-ref-{axis}"]').inner_text()
            assert ref == ("0" if c["reference"][j] == 0 else f"{c['reference'][j]:.8f}"), (i, axis, ref)
    for p in (cal["pairs"][0], cal["pairs"][5], cal["pairs"][11]):
        pid = f"pair-{p['cw']}-{p['ccw']}"
        _assert_cell(page, f"{pid}-gain", p["gain"], p["gain_sigma"])
        for j, axis in enumerate(AXES):
            # Half-sum of two independent case means.
            s = 0.5 * math.hypot(cal["cases"][p["cw"]]["sigma"][j], cal["cases"][p["ccw"]]["sigma"][j])
            _assert_cell(page, f"{pid}-bias-{axis}", p["bias"][j], s)

    # Gain vs rate: per axis 4 pair gains + 4 cw + 4 ccw case gains.
    gain = page.locator('[data-testid="gain-figure"].js-plotly-plot')
    gain.wait_for()
    assert gain.locator(".scatterlayer .point").count() == 3 * (4 + 4 + 4)
    traces = gain.evaluate("el => el.data.filter(t => t.name === 'pair gain').map(t => ({x: t.x, y: t.y}))")
    assert len(traces) == 3
    for axis, t in zip(AXES, traces):
        pairs = sorted((p for p in cal["pairs"] if p["axis"] == axis), key=lambda p: p["rpm"])
        assert t["x"] == [p["rpm"] for p in pairs]
        np.testing.assert_allclose(t["y"], [(p["gain"] - 1) * 1e6 for p in pairs], rtol=1e-12)
    # Residuals: three bars per case.
    resid = page.locator('[data-testid="residual-figure"].js-plotly-plot')
    resid.wait_for()
    assert resid.locator(".barlayer .point").count() == 3 * 24

    # Checks grouped by name, every one on the page.
    items = page.locator('[data-testid="check"]')
    assert items.count() == len(cal["checks"])
    groups = page.locator('[data-testid="check-group"]').evaluate_all("els => els.map(e => e.dataset.name)")
    assert set(groups) == {c["name"] for c in cal["checks"]} >= {"table_steady", "earth_rate_leak", "scale_nonlinearity"}
    # Keyboard: focus a closed group's summary and open it with Enter.
    steady = page.locator('[data-testid="check-group"][data-name="table_steady"]')
    steady.locator("summary").focus()
    page.keyboard.press("Enter")
    assert steady.evaluate("el => el.open") is True
    assert page.locator('[data-testid="check"][data-name="table_steady"]').first.is_visible()

    # Conditions and captures.
    assert page.locator('[data-testid="latitude"]').inner_text() == "48\u00b0"
    assert page.locator('[data-testid="captures-table"] tbody tr').count() == len(cal["captures"]) == 24

    steady.locator("summary").click()  # closed again for the screenshot
    page.evaluate("document.activeElement.blur()")
    page.screenshot(path=SCREENSHOT, full_page=True)

    # Tablet (portrait): the page itself never scrolls sideways; wide tables scroll in their own box.
    page.set_viewport_size({"width": 820, "height": 1180})
    page.reload()  # the figures choose their layout for the width they are drawn at
    page.locator('[data-testid="gain-figure"].js-plotly-plot').wait_for()
    page.locator('[data-testid="residual-figure"].js-plotly-plot').wait_for()
    assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth + 1")
    wrap = page.locator('[data-testid="cases"] .table-wrap')
    assert wrap.evaluate("el => el.scrollWidth > el.clientWidth")
    wrap.focus()
    for _ in range(8):  # a focused scroll region scrolls by keyboard
        page.keyboard.press("ArrowRight")
    page.wait_for_function("el => el.scrollLeft > 200", arg=wrap.element_handle(), timeout=5_000)
    # The case number stays in view while the pair columns scroll in.
    first = page.locator('[data-testid="cases-table"] tr[data-case="0"] th').bounding_box()
    assert abs(first["x"] - wrap.bounding_box()["x"]) < 2
    page.screenshot(path=SCREENSHOT_TABLET, full_page=True)

    # Export: the API's file, saved as a download.
    with page.expect_download(timeout=10_000) as dl:
        page.locator('[data-testid="export"]').click()
    download = dl.value
    assert re.fullmatch(rf"{re.escape(SERIAL)}-gyro-r{cal['revision']}\.json", download.suggested_filename)
    exported = json.loads(open(download.path(), encoding="utf-8").read())
    assert exported["id"] == cal["id"]
    # The ArduPilot file warns that the firmware re-measures gyro offsets at boot (issue 15).
    page.select_option("#export-format", "ardupilot")
    with page.expect_download(timeout=10_000) as dl:
        page.locator('[data-testid="export"]').click()
    assert "set INS_GYRO_CAL = 0 to keep them" in open(dl.value.path(), encoding="utf-8").read()

    assert seen["external"] == [], f"the page asked outside the server: {seen['external']}"
    assert seen["errors"] == [], f"errors in the page: {seen['errors']}"
    ctx.close()

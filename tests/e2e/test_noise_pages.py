"""The noise analysis and denoising pages in headless Chromium.

A technician uploads a simulated static GX3-25 record (imulab.core.sim, written
as ``imulab capture`` writes its CSV) through the noise page; the page posts it,
and the analysis it then shows must be the API's: the Allan curves trace for
trace, the ARW to the digits shown, the grade, the drift table, the Kalibr file.
A record longer than the inline limit runs as a background job, and the page
shows its progress bar before the result. On the denoising page a CSV column is
filtered with the study's Butterworth (the overlay's filtered trace must be
scipy's lfilter of the column) and the wavelet families are compared, with and
without a clean reference.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from playwright.sync_api import expect
from scipy import signal as sps

from imulab.core import sim

from .test_browser import _assert_shown, _context, _watch

pytestmark = pytest.mark.e2e

SEED = 20240613
SERIAL = "6225-E2E-NOISE"
FS = 100.0
SCREENSHOT_NOISE = "/tmp/imulab-noise.png"
SCREENSHOT_DENOISE = "/tmp/imulab-denoise.png"
AXES = ["x", "y", "z"]
G0 = 9.80665
#: SI -> plotted units of the Allan figure: m/s^2 -> mg, rad/s -> deg/h.
FACTOR = {"accel": 1000.0 / G0, "gyro": 180.0 / math.pi * 3600.0}
STUDY_WAVELETS = ["db1", "db4", "db8", "sym1", "sym4", "sym8", "sym10", "coif3", "bior3.5"]


def _write_record(path, seconds: float, seed: int = SEED, fs: float = FS) -> int:
    """A static record (unit level and at rest) as `imulab capture` writes it: t,ax,ay,az,gx,gy,gz."""
    rng = np.random.default_rng(seed)
    a, g = sim.static_capture(sim.ImuModel.gx3_25(seed), sim.face_attitude("-z"), fs, seconds, rng)
    t = np.arange(len(a)) / fs
    np.savetxt(path, np.column_stack([t, a, g]), fmt=["%.6f"] + ["%.9g"] * 6, delimiter=",",
               header="t,ax,ay,az,gx,gy,gz", comments="")
    return len(a)


def _create_unit(server):
    with server.client() as c:
        r = c.post("/api/units", json={"serial": SERIAL, "model": "3DM-GX3-25"})
        assert r.status_code == 201, r.text


def _choose(page, base_url, path):
    page.goto(f"{base_url}/#/noise")
    page.wait_for_selector(f'#noise-unit option[value="{SERIAL}"]', state="attached")
    page.select_option("#noise-unit", SERIAL)
    page.set_input_files("#noise-file", str(path))
    page.wait_for_selector('[data-testid="file-info"] .nz-file-summary', timeout=15_000)


def _upload(page, base_url, path):
    _choose(page, base_url, path)
    # The rate comes from the t column (median step 0.01 s), the units from |a| at rest.
    assert page.input_value("#noise-rate") == "100"
    assert page.input_value("#noise-accel-units") == "m/s^2"


def test_noise_analysis_page_shows_the_api_numbers(live_server, browser, tmp_path):
    _create_unit(live_server)
    csv = tmp_path / "static.csv"
    n = _write_record(csv, 120.0)
    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)

    _upload(page, live_server.base_url, csv)
    assert f"{n:,} samples" in page.locator('[data-testid="file-info"]').inner_text()
    with page.expect_response(lambda r: r.url.endswith(f"/api/units/{SERIAL}/noise-analyses")) as posted:
        page.locator('[data-testid="run-analysis"]').click()
    assert posted.value.status == 201  # 12 000 samples: analysed within the request
    page.wait_for_url("**/#/noise/*")
    aid = page.evaluate("location.hash").split("/")[-1]
    fig = page.locator('[data-testid="allan-figure"].js-plotly-plot')
    fig.wait_for(timeout=60_000)  # the first Allan deviation of a loaded machine
    with live_server.client() as c:
        res = c.get(f"/api/noise-analyses/{aid}").json()
        kalibr = c.get(f"/api/noise-analyses/{aid}/export", params={"format": "kalibr"}).text
    assert res["status"] == "done" and res["n_samples"] == n and res["unit"] == SERIAL

    # Allan plot: six curves (3 accel, 3 gyro), each the API's curve in mg or deg/h, with bands and fitted lines.
    data = fig.evaluate("el => el.data.map(t => ({meta: t.meta, name: t.name, x: t.x, y: t.y, xaxis: t.xaxis}))")
    curves = [t for t in data if t["meta"] == "adev"]
    assert len(curves) == 6
    assert len([t for t in data if t["meta"] == "band"]) == 6
    fits = [t for t in data if t["meta"] == "fit"]
    supported = [p for p in res["parameters"] if p["value"] is not None]
    assert len(fits) == len(supported) >= 6  # at least ARW and VRW on every axis
    for t, (sensor, k) in zip(curves, [("accel", k) for k in range(3)] + [("gyro", k) for k in range(3)]):
        assert t["xaxis"] == ("x" if sensor == "accel" else "x2")
        np.testing.assert_allclose(t["x"], res["taus"], rtol=1e-12)
        np.testing.assert_allclose(t["y"], np.array(res[f"{sensor}_adev"])[:, k] * FACTOR[sensor], rtol=1e-12)
    assert fig.locator(".scatterlayer .trace").count() >= 6 + 6 + 6  # curves, bands, lines drawn as SVG
    # The -1/2 line of a gyro is N / sqrt(tau) (deg/h): at tau = 1 s it equals the ARW (rad/sqrt(s) x 180/pi x 3600).
    arw_x = next(p for p in res["parameters"] if p["sensor"] == "gyro" and p["axis"] == "x" and p["name"] == "arw")
    line = next(t for t in fits if t["xaxis"] == "x2" and t["name"].endswith("white noise")
                and np.allclose(np.array(t["y"]) * np.sqrt(t["x"]), arw_x["value"] * FACTOR["gyro"], rtol=1e-9))
    assert line

    # Noise terms in the units people read; ARW and VRW to the digits their 1 sigma supports.
    for p in res["parameters"]:
        testid = f'param-{p["sensor"]}-{p["name"]}-{p["axis"]}'
        if p["name"] in ("arw", "vrw"):
            assert p["display_unit"] == ("deg/sqrt(h)" if p["sensor"] == "gyro" else "m/s/sqrt(h)")
            _assert_shown(page, testid, p["display_value"], p["display_sigma"])
        elif p["flag"] == "too_short":
            cell = page.locator(f'[data-testid="{testid}"]').inner_text()
            assert "not resolved" in cell and f'needs {math.ceil(p["needs_record_s"]):,} s' in cell, (testid, cell)
    units = page.locator('[data-testid="parameters-table"] td.unit-cell').all_inner_texts()
    assert {"deg/\u221ah", "deg/h", "m/s/\u221ah", "mg"} <= set(units)

    # Grade and drift.
    assert page.locator('[data-testid="grade"]').first.inner_text().lower().startswith(res["grade"])
    assert page.locator('[data-testid="grade-table"] tbody tr').count() == len(res["classification"]["criteria"]) == 4
    drift = page.locator('[data-testid="drift-table"]')
    assert drift.locator("thead th").all_inner_texts() == ["After", "1 s", "10 s", "60 s", "10 min", "1 h"]
    assert drift.locator("tbody tr.own td").count() == 5
    # Beside it the study's published row of each grade, the unit's own grade marked.
    assert drift.locator("tbody tr.own-grade th").inner_text().lower().startswith(res["grade"])
    one_hour = page.locator('[data-testid="drift-3600"]').inner_text()
    assert one_hour.endswith(" km") and float(one_hour[:-3].replace(",", "")) == pytest.approx(
        res["predicted_drift_m"][4] / 1000, rel=5e-3)  # 3 significant digits

    # Kalibr imu.yaml: the API's file, as a download.
    with page.expect_download(timeout=10_000) as dl:
        page.locator('[data-testid="export-kalibr"]').click()
    assert dl.value.suggested_filename == f"{SERIAL}-imu.yaml"
    assert open(dl.value.path(), encoding="utf-8").read() == kalibr
    # Issue 15 "finished_at before created_at": the page's start and finish (to the ms in their datetime).
    started = page.locator(".page-head .meta time").get_attribute("datetime")
    finished = page.locator('[data-testid="record"] time').get_attribute("datetime")
    assert started <= finished, (started, finished)

    page.evaluate("document.activeElement.blur()")
    page.screenshot(path=SCREENSHOT_NOISE, full_page=True)

    # Back on the Noise page the unit's past analyses are listed, and open by a click.
    page.goto(f"{live_server.base_url}/#/noise")
    page.fill("#noise-past-serial", SERIAL)
    page.press("#noise-past-serial", "Enter")
    row = page.locator(f'[data-testid="past-analyses-table"] tr[data-analysis="{aid}"]')
    row.wait_for()
    assert res["grade"] in row.inner_text().lower() and "120 s (2 min) at 100 Hz" in row.inner_text()
    assert "/api/" not in page.locator("main").inner_text()
    row.locator("a").click()
    page.wait_for_url(f"**/#/noise/{aid}")

    _shortest_record_gives_a_kalibr_file(page, live_server.base_url, tmp_path)
    assert seen["external"] == [], f"the page asked outside the server: {seen['external']}"
    # The browser logs the 422 of the record below the minimum itself; anything else is a fault.
    errors = [e for e in seen["errors"] if "status of 422" not in e]
    assert errors == [], f"errors in the page: {errors}"
    ctx.close()


def _shortest_record_gives_a_kalibr_file(page, base_url, tmp_path):
    """Issue 15: a record one sample short of the minimum is refused with the minimum enforced, in words; one of
    the minimum length is analysed and gives a Kalibr file, whose update_rate is the nominal 200 Hz of a 200 Hz
    stream whose clock measured 199.681 Hz (it used to be 199.681)."""
    from imulab.app.analyses.service import MIN_SAMPLES

    fs = 199.681
    for n, status in ((MIN_SAMPLES - 1, 422), (MIN_SAMPLES, 201)):
        csv = tmp_path / f"short-{n}.csv"
        assert _write_record(csv, n / fs, seed=SEED + 2, fs=fs) == n
        _choose(page, base_url, csv)
        page.fill("#noise-rate", f"{fs}")
        with page.expect_response(lambda r: r.url.endswith(f"/api/units/{SERIAL}/noise-analyses")) as posted:
            page.locator('[data-testid="run-analysis"]').click()
        assert posted.value.status == status, posted.value.text()[:300]
        # The refusal (still on the form) names the minimum that the record just above it met.
        if status == 422:
            expect(page.locator("main")).to_contain_text(f"at least {MIN_SAMPLES}")
            assert "/api/" not in page.locator("main").inner_text()
    page.wait_for_url("**/#/noise/*")
    page.locator('[data-testid="export-kalibr"]').wait_for()
    with page.expect_download(timeout=10_000) as dl:
        page.locator('[data-testid="export-kalibr"]').click()
    text = open(dl.value.path(), encoding="utf-8").read()
    assert yaml.safe_load(text)["update_rate"] == 200 and "at 199.681 Hz" in text, text


def test_long_record_shows_the_job_progress_then_the_result(live_server, browser, tmp_path):
    from imulab.app.analyses.service import INLINE_MAX_SAMPLES

    _create_unit(live_server)
    csv = tmp_path / "long.csv"
    n = _write_record(csv, INLINE_MAX_SAMPLES / FS + 10.0, seed=SEED + 1)
    assert n > INLINE_MAX_SAMPLES  # a background job
    ctx = _context(browser, live_server, live_server.token)
    # Record every progress box the page draws (it may be up for only one 0.5 s poll).
    ctx.add_init_script("""
      window.__jobs = [];
      new MutationObserver(() => {
        for (const el of document.querySelectorAll('[data-testid="job-progress"]')) {
          const bar = el.querySelector('[role="progressbar"]');
          window.__jobs.push({status: el.dataset.status, now: bar && bar.getAttribute('aria-valuenow')});
        }
      }).observe(document, {subtree: true, childList: true});
    """)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)
    _upload(page, live_server.base_url, csv)
    with page.expect_response(lambda r: r.url.endswith(f"/api/units/{SERIAL}/noise-analyses"), timeout=30_000) as posted:
        page.locator('[data-testid="run-analysis"]').click()
    assert posted.value.status == 202, posted.value.text()[:500]
    job = posted.value.json()
    assert job["status"] in ("queued", "running") and "taus" not in job
    try:
        page.locator('[data-testid="allan-figure"].js-plotly-plot').wait_for(timeout=60_000)
    except Exception:  # say where it stopped: the page, the job, the page's errors
        with live_server.client() as c:
            state = {k: v for k, v in c.get(f"/api/noise-analyses/{job['id']}").json().items() if not isinstance(v, (list, dict))}
        pytest.fail(f"no result on the page; page: {page.locator('#view').inner_text()[:300]!r}; job: {state}; "
                    f"errors: {seen['errors']}")
    assert page.evaluate("location.hash") == f"#/noise/{job['id']}"
    jobs = page.evaluate("window.__jobs")
    assert jobs and jobs[0]["status"] in ("queued", "running"), jobs
    assert all(0 <= int(j["now"]) <= 100 for j in jobs)
    assert page.locator('[data-testid="job-progress"]').count() == 0
    with live_server.client() as c:
        res = c.get(f"/api/noise-analyses/{job['id']}").json()
    assert res["status"] == "done" and res["n_samples"] == n and res["progress"] == 1.0
    for axis in AXES:
        p = next(q for q in res["parameters"] if q["sensor"] == "gyro" and q["axis"] == axis and q["name"] == "arw")
        _assert_shown(page, f"param-gyro-arw-{axis}", p["display_value"], p["display_sigma"])
    assert seen["external"] == [] and seen["errors"] == [], seen
    ctx.close()


def test_denoise_page_filters_and_compares_wavelets(live_server, browser, tmp_path):
    # The study's setting: 200 Hz, a motion of 1 and 3 Hz, white noise; a clean column for the SNRs.
    fs, n = 200.0, 2000
    t = np.arange(n) / fs
    clean = np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.sin(2 * np.pi * 3.0 * t)
    x = clean + np.random.default_rng(SEED).normal(0.0, 0.5, n)
    csv = tmp_path / "signal.csv"
    np.savetxt(csv, np.column_stack([t, x, clean]), fmt=["%.6f", "%.17g", "%.17g"], delimiter=",",
               header="t,gz,clean", comments="")
    x_file = np.loadtxt(csv, delimiter=",", skiprows=1)[:, 1]  # what the browser reads

    ctx = _context(browser, live_server, live_server.token)
    page = ctx.new_page()
    seen = _watch(page, live_server.base_url)
    page.goto(f"{live_server.base_url}/#/denoise")
    assert "same filter" in page.locator('[data-testid="filter-warning"]').inner_text()
    page.set_input_files("#dn-file", str(csv))
    page.wait_for_selector('[data-testid="dn-file-info"] .nz-file-summary')
    assert page.input_value("#dn-rate") == "200"
    assert page.locator("#dn-column option").all_inner_texts() == ["gz", "clean"]
    page.select_option("#dn-column", "gz")

    # The study's Butterworth: order 2, 10 Hz, causal.
    page.fill("#dn-order", "2")
    page.fill("#dn-cutoff", "10")
    with page.expect_response(lambda r: r.url.endswith("/api/denoise")) as resp:
        page.locator('[data-testid="run-denoise"]').click()
    api_res = resp.value.json()
    overlay = page.locator('[data-testid="overlay-figure"].js-plotly-plot')
    overlay.wait_for()
    traces = overlay.evaluate("el => el.data.map(t => ({name: t.name, x: t.x, y: t.y}))")
    assert len(traces) == 2 and traces[0]["name"] == "raw gz" and traces[1]["name"] == "filtered"
    b, a = sps.butter(2, 10.0, fs=fs)
    np.testing.assert_allclose(traces[0]["y"], x_file, rtol=0, atol=0)
    np.testing.assert_allclose(traces[1]["y"], sps.lfilter(b, a, x_file), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(traces[1]["x"], np.round(t, 6), atol=1e-9)
    spectra = page.locator('[data-testid="spectra-figure"].js-plotly-plot')
    spectra.wait_for()
    sp = spectra.evaluate("el => el.data.map(t => t.y.length)")
    assert sp == [len(api_res["noise_reduction"]["freq_hz"]) - 1] * 2  # the 0 Hz bin is left off the log axis
    delay_ms = float(page.locator('[data-testid="delay"]').inner_text().split()[0])
    assert delay_ms == pytest.approx(api_res["delay_s"] * 1e3, rel=5e-3)  # 3 significant digits
    nr = page.locator('[data-testid="noise-reduction"]').inner_text()
    assert nr == f'{api_res["noise_reduction"]["noise_reduction_db"]:.1f} dB'

    # Wavelet comparison without a reference: one row per family, the measured noise reduction.
    with page.expect_response(lambda r: r.url.endswith("/api/denoise/compare-wavelets")) as resp:
        page.locator('[data-testid="run-compare"]').click()
    page.locator('[data-testid="wavelet-table"] tbody tr').first.wait_for()
    rows = page.locator('[data-testid="wavelet-table"] tbody tr')
    assert rows.evaluate_all("els => els.map(e => e.dataset.wavelet)") == STUDY_WAVELETS
    # Issue 15: a filter removes noise, never adds it (the power transfer is clipped at 1): no negative dB shown.
    shown = rows.evaluate_all("els => els.map(e => Number(e.querySelector('td.strong').innerText))")
    assert all(v >= 0 for v in shown) and all(r["noise_reduction_db"] >= 0 for r in resp.value.json()["rows"]), shown
    page.locator('[data-testid="wavelet-figure"].js-plotly-plot').wait_for()

    # With the clean column: output SNR per wavelet beside the study's.
    page.select_option("#dn-clean", "clean")
    with page.expect_response(lambda r: r.url.endswith("/api/denoise/compare-wavelets")) as resp:
        page.locator('[data-testid="run-compare"]').click()
    cmp = resp.value.json()
    assert cmp["reference"] == "clean"
    page.wait_for_function("() => document.querySelector('[data-testid=\"wavelet-table\"] thead').innerText.includes('Output SNR')")
    assert rows.count() == len(STUDY_WAVELETS)
    for r in cmp["rows"]:
        cells = page.locator(f'[data-testid="wavelet-table"] tr[data-wavelet="{r["wavelet"]}"] td').all_inner_texts()
        assert cells[1] == f'{r["snr_db"]:.2f}'
        assert cells[-1] == (f'{r["study_snr_db"]:.2f}' if r["study_snr_db"] is not None else "\u2013")
    bars = page.locator('[data-testid="wavelet-figure"].js-plotly-plot').evaluate("el => el.data.map(t => t.y)")
    np.testing.assert_allclose(bars[0], [r["snr_db"] for r in cmp["rows"]], rtol=1e-12)

    page.evaluate("document.activeElement.blur(); window.scrollTo(0, 0)")
    page.screenshot(path=SCREENSHOT_DENOISE, full_page=True)

    # Bad input comes back next to its field: a cut-off above Nyquist.
    page.fill("#dn-cutoff", "150")
    page.locator('[data-testid="run-denoise"]').click()
    page.wait_for_selector("#dn-cutoff[aria-invalid='true']")
    assert "Nyquist" in page.locator("#dn-cutoff-error").inner_text()
    page.fill("#dn-cutoff", "10")
    assert page.locator("#dn-cutoff[aria-invalid='true']").count() == 0  # an edited field drops its error
    assert seen["external"] == [], f"the page asked outside the server: {seen['external']}"
    # The browser logs the 422 of the cut-off above Nyquist itself; anything else is a fault.
    errors = [e for e in seen["errors"] if "status of 422" not in e]
    assert errors == [], f"errors in the page: {errors}"
    ctx.close()

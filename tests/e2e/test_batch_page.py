"""A batch in headless Chromium: four units on one simulated six-face fixture
(``imulab serve --simulate --imus 4``), as a technician runs it.

The technician scans the four labels on the Batch page (the serial, then Enter: the cursor goes
on to the next slot by itself), is stopped in words for the one serial that is not registered,
registers it with a tick, and starts. On the run page: one tile per slot with a live trace, the
step's instruction once; Ready moves every unit; at the first step one slot is retaken alone; at
the second, slot 3 is dropped (the confirmation is first declined, then given with a reason);
the other three go through the six faces and are accepted. The summary and the printable work
order list each unit's verdict and calibration; the print style keeps only the order.

It fails on any console error, failed request or HTTP error answer, and on API jargon in the
visible text (tests/e2e/test_technician_day.py's watch). Captures are 1 s, settling 0.25 s.
Screenshots: /tmp/imulab-batch-e2e-*.png.
"""

from __future__ import annotations

import contextlib
import json

import httpx
import pytest

from tests.conftest import empty_database
from tests.e2e.conftest import WATCH, migrated_with_token, running_server
from tests.e2e.test_technician_day import Journey

pytestmark = pytest.mark.e2e

SEED = 17
N = 4
SERIALS = [f"BT-{k:04d}" for k in range(1, N + 1)]
DROPPED = 2  # slot 3 (0-based index 2)
STEP_TIMEOUT_MS = 60_000  # a step of four units on a loaded 2-core box
SHOT = "/tmp/imulab-batch-e2e-{}.png"


@contextlib.contextmanager
def _bench(database, workdir, imus: int, **env):
    """``imulab serve --simulate --imus <imus>`` with the seed and any other IMULAB_* settings."""
    token = migrated_with_token(database, name="Ann Technician")
    with running_server(database, token, workdir, simulate=True, args=["--imus", str(imus)],
                        env={"IMULAB_SIMULATE_SEED": str(SEED), **env}) as server:
        yield server


@pytest.fixture()
def batch_server(fresh_database, tmp_path):
    with _bench(fresh_database, tmp_path, N) as server:
        yield server


def _streaming(server, n=N):
    """Every simulated IMU streams (a loaded machine may still be connecting them)."""
    import time

    deadline = time.monotonic() + 120
    with server.client() as c:
        while True:
            imus = [d for d in c.get("/api/devices").json() if d["kind"] == "imu" and not d.get("vehicle")]
            if len(imus) == n and all(d["status"] == "streaming" for d in imus):
                return imus
            assert time.monotonic() < deadline, [(d["id"], d["status"]) for d in imus]
            time.sleep(0.5)


def _check(j, where):
    """The day's watch (no console error, failed request or jargon), and no half-made text."""
    j.check(where)
    text = j.page.inner_text("body")
    for bad in ("[object", "undefined", "NaN"):
        assert bad not in text, f"{where}: {bad!r} in the visible text"


def _wait(page, where, fn, arg=None, timeout=STEP_TIMEOUT_MS):
    try:
        page.wait_for_function(fn, arg=arg, timeout=timeout)
    except Exception as exc:
        page.screenshot(path=SHOT.format(f"failed-{where}"), full_page=True)
        raise AssertionError(f"{where}: {exc}; the browser reported: {WATCH['problems'][:5]}") from exc


STATE_IS = """([state, text]) => {
  const s = document.querySelector('[data-testid=state]');
  const c = document.querySelector('[data-testid=step-count]');
  return s && s.dataset.state === state && (!text || (c && c.innerText === text)); }"""
TILES = "() => [...document.querySelectorAll('[data-testid=slot]')].map((t) => t.dataset.state)"


def _at_review(page, k, total=6):
    """Reviewing step k (1-based) with no slot failed: a failed one is retaken (the simulator may knock one)."""
    for _ in range(3):
        _wait(page, f"step-{k}", STATE_IS, ["reviewing", f"Step {k} of {total}"])
        failed = [i for i, s in enumerate(page.evaluate(TILES)) if s == "failed"]
        if not failed:
            return
        assert "failed" in page.inner_text("[data-testid=hint]")
        page.locator("[data-testid=action-retake]").click()
        _wait(page, f"retake-{k}", "() => document.querySelector('[data-testid=state]').dataset.state !== 'reviewing'")
    raise AssertionError(f"step {k}: slots still fail after three retakes: {page.evaluate(TILES)}")


def test_a_four_unit_six_face_batch(browser, batch_server):
    server = batch_server
    imus = _streaming(server)
    with server.client() as c:
        for serial in SERIALS[:-1]:  # the last one is new: registered from the form
            assert c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201
    j = Journey(browser, server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    p = j.page

    # ---- the start form: scanned label after label
    p.goto(f"{server.base_url}/#/batch")
    p.wait_for_selector("[data-testid=start]:not([disabled])")
    assert p.locator("[data-testid=slots] tbody tr").count() == N
    assert [p.input_value(f"#slot-imu-{i}") for i in range(N)] == [d["id"] for d in imus]
    p.locator("[data-kind=six-face]").click()
    p.fill("#batch-capture", "1")
    p.fill("#batch-settle", "0.25")
    p.locator("#slot-serial-0").click()
    for serial in SERIALS:  # a scanner: the characters, then Enter
        p.keyboard.type(serial)
        p.keyboard.press("Enter")
    assert p.evaluate("document.activeElement.dataset.testid") == "start"
    assert [p.input_value(f"#slot-serial-{i}") for i in range(N)] == SERIALS
    assert "Not registered yet" in p.inner_text(f"[data-testid=slot-note-{N - 1}]")
    assert "check the label" in p.inner_text("[data-testid=slot-note-0]")  # the IMU reports its own serial
    _check(j, "batch start form")
    p.click("[data-testid=start]")
    refused = p.wait_for_selector("[data-testid=not-registered]").inner_text()
    assert SERIALS[-1] in refused and "Register these serials" in refused, refused
    with server.client() as c:
        assert c.get(f"/api/units/{SERIALS[-1]}").status_code == 404
        assert c.get("/api/procedures", params={"active": True}).json() == []
    p.check("#batch-register")
    p.click("[data-testid=start]")

    # ---- the run page: one tile per slot, the instruction once
    _wait(p, "start", STATE_IS, ["awaiting_operator", None])
    proc_id = int(p.url.rsplit("/", 1)[1])
    assert p.locator("[data-testid=slot]").count() == N
    assert p.locator("[data-testid=instruction]").count() == 1
    assert [t.inner_text() for t in p.locator("[data-testid=slot-serial]").all()] == SERIALS
    # readable from a step away: large serials and state words (CSS px at the page's 1280 px width)
    sizes = p.evaluate("""() => ['slot-serial', 'slot-word'].map((t) =>
        parseFloat(getComputedStyle(document.querySelector(`[data-testid=${t}]`)).fontSize))""")
    assert sizes[0] >= 24 and sizes[1] >= 28, sizes
    # every tile draws its own unit's live trace
    _wait(p, "live", "(n) => [...document.querySelectorAll('[data-testid=slot-live]')]"
                     ".filter((el) => el.data && el.data[0] && el.data[0].x.length > 0).length === n", N)
    p.screenshot(path=SHOT.format("ready"), full_page=True)
    _check(j, "batch, first step")
    p.click("[data-testid=action-ready]")

    # step 1: every unit captured; slot 2 is retaken alone, the others keep their capture
    _at_review(p, 1)
    assert p.evaluate(TILES) == ["captured"] * N
    p.screenshot(path=SHOT.format("reviewing"), full_page=True)
    _check(j, "batch, step 1 reviewed")
    p.locator("[data-testid=slot][data-slot='1'] [data-testid=slot-retake]").click()
    _wait(p, "retake-slot", "() => document.querySelector('[data-testid=state]').dataset.state !== 'reviewing'")
    _at_review(p, 1)
    with server.client() as c:
        slots = c.get(f"/api/procedures/{proc_id}").json()["slots"]
    attempts = [s["steps"][0]["attempts"] for s in slots]
    assert attempts[1] >= 2 and attempts[0] == attempts[2] == attempts[3] == 1, attempts
    p.click("[data-testid=action-ready]")

    # step 2: slot 3 is dropped (asked first; "Keep it" keeps it)
    _at_review(p, 2)
    tile = p.locator(f"[data-testid=slot][data-slot='{DROPPED}']")
    tile.locator("[data-testid=slot-drop]").click()
    p.wait_for_selector("[data-testid=confirm-dialog][open]")
    assert SERIALS[DROPPED] in p.inner_text("[data-testid=confirm-dialog]")
    p.click("[data-testid=keep-going]")
    assert tile.get_attribute("data-state") == "captured"
    tile.locator("[data-testid=slot-drop]").click()
    p.fill("[data-testid=confirm-reason]", "cracked case")
    p.click("[data-testid=confirm-drop]")
    p.wait_for_selector(f"[data-testid=slot][data-slot='{DROPPED}'][data-state=dropped]")
    assert "Dropped" in tile.locator("[data-testid=slot-word]").inner_text()
    assert "cracked case" in tile.inner_text()
    assert "3 of 4 units" in p.inner_text(".page-head .meta")
    p.screenshot(path=SHOT.format("dropped"), full_page=True)
    _check(j, "batch, slot dropped")
    # a reload lands on the same step, the dropped slot still dropped
    p.reload()
    _wait(p, "reload", STATE_IS, ["reviewing", "Step 2 of 6"])
    p.wait_for_selector(f"[data-testid=slot][data-slot='{DROPPED}'][data-state=dropped]")
    p.click("[data-testid=action-ready]")

    for k in range(3, 7):
        _at_review(p, k)
        p.keyboard.press("Enter") if k == 3 else p.click("[data-testid=action-ready]")  # Enter is Next step too

    # ---- the results: three units, each against its own simulated truth
    _wait(p, "results", STATE_IS, ["awaiting_acceptance", None])
    states = p.evaluate(TILES)
    assert states == ["awaiting_acceptance"] * DROPPED + ["dropped"] + ["awaiting_acceptance"] * (N - DROPPED - 1), states
    truths = [t.inner_text() for t in p.locator("[data-testid=slot-truth]").all()]
    if not (len(truths) == N - 1 and all("agrees" in t for t in truths)):
        with server.client() as c:
            got = [(s["index"], (s.get("result") or {}).get("simulator_truth"), [st["attempts"] for st in s["steps"]])
                   for s in c.get(f"/api/procedures/{proc_id}").json()["slots"]]
        raise AssertionError(f"{truths}: {got}; browser: {j.problems[:5]} {WATCH['problems'][:5]}")
    p.screenshot(path=SHOT.format("results"), full_page=True)
    _check(j, "batch results")
    p.click("[data-testid=action-accept]")
    _wait(p, "done", STATE_IS, ["done", None])
    summary = p.wait_for_selector("[data-testid=summary]")
    assert "3 of 4 units calibrated" in summary.inner_text()
    p.screenshot(path=SHOT.format("done"), full_page=True)
    _check(j, "batch summary")

    # ---- stored: one calibration per unit, with the batch and the slot recorded
    with server.client() as c:
        slots = c.get(f"/api/procedures/{proc_id}").json()["slots"]
        cal_ids = {}
        for s in slots:
            if s["index"] == DROPPED:
                assert s["state"] == "dropped" and s["calibration_id"] is None
                assert c.get(f"/api/units/{s['serial']}/calibrations").json() == []
                continue
            cal = c.get(f"/api/calibrations/{s['calibration_id']}").json()
            assert cal["unit"] == s["serial"] == SERIALS[s["index"]], (cal["unit"], s["serial"])
            assert cal["conditions"]["batch"]["slot"] == s["index"]
            cal_ids[s["serial"]] = cal["id"]

    # ---- the work order: each unit's verdict and calibration, printable
    p.click("[data-testid=work-order-link]")
    order = p.wait_for_selector("[data-testid=work-order]")
    rows = p.locator("[data-testid=work-order] tbody tr")
    assert rows.count() == N
    for i, serial in enumerate(SERIALS):
        row = p.locator(f"[data-testid=work-order] tr[data-serial='{serial}']")
        text = row.inner_text()
        if i == DROPPED:
            assert "Dropped" in text and "not calibrated" in text and "cracked case" in text, text
        else:
            assert "Pass" in text and f"#{cal_ids[serial]}" in text, text
    _check(j, "work order")
    p.emulate_media(media="print")
    assert order.is_visible()
    for hidden in ("[data-testid=print]", ".topbar", ".breadcrumbs"):
        assert not p.locator(hidden).first.is_visible(), f"{hidden} prints"
    p.screenshot(path=SHOT.format("work-order-print"), full_page=True)
    p.emulate_media(media="screen")
    _check(j, "work order, printed")
    j.ctx.close()


@pytest.fixture(scope="module")
def hot_server(tmp_path_factory):
    """Two units, a fast chamber: one server for the rate-table batch and then the thermal one (their own
    serials; the thermal batch runs last, so the table's units are at 25 C for their gyro truth)."""
    tmp = tmp_path_factory.mktemp("batch-hot")
    with empty_database(tmp, "imulab_b", "hot.db") as url, \
            _bench(url, tmp, 2, IMULAB_SIMULATE_CHAMBER_SPEED="900") as server:
        yield server


def _start_form(browser, server, serials, kind):
    """The units registered, a signed-in page on the Batch start form with the procedure's kind chosen."""
    with server.client() as c:
        for serial in serials:
            assert c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201
    j = Journey(browser, server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    j.page.goto(f"{server.base_url}/#/batch")
    j.page.wait_for_selector("[data-testid=start]:not([disabled])")
    j.page.locator(f"[data-kind={kind}]").click()
    return j, j.page


def _scan_and_start(p, serials):
    """A scanner types each label's serial and Enter (the cursor moves on by itself); Enter on Start."""
    p.locator("#slot-serial-0").click()
    for serial in serials:
        p.keyboard.type(serial)
        p.keyboard.press("Enter")
    p.keyboard.press("Enter")  # on Start


def _stored_and_ordered(j, server, imus, kind):
    """A done batch: every slot's calibration stored for its unit and IMU, then its work order of one row a slot."""
    p = j.page
    with server.client() as c:
        slots = c.get(f"/api/procedures/{p.url.rsplit('/', 1)[1]}").json()["slots"]
        for s, imu in zip(slots, imus):
            cal = c.get(f"/api/calibrations/{s['calibration_id']}").json()
            assert cal["kind"] == kind and cal["unit"] == s["serial"] and s["imu"] == imu["id"]
    p.click("[data-testid=work-order-link]")
    p.wait_for_selector("[data-testid=work-order]")
    assert p.locator("[data-testid=work-order] tbody tr").count() == len(imus)


KNOCKED = 2  # slot 3 (imu-3) rattles the first time it is turned +z up: step 2's capture of it fails
EIGHT = [f"B8-{k:04d}" for k in range(1, 9)]


@pytest.fixture()
def eight_server(fresh_database, tmp_path):
    with _bench(fresh_database, tmp_path, 8, IMULAB_SIMULATE_KNOCK=f"imu-{KNOCKED + 1}:+z") as server:
        yield server


def _attempts(server, proc_id, step):
    with server.client() as c:
        return [s["steps"][step]["attempts"] for s in c.get(f"/api/procedures/{proc_id}").json()["slots"]]


def test_eight_tiles_a_step_retaken_for_all_and_a_knocked_unit(browser, eight_server):
    """Eight units on one fixture at 1280 px: eight tiles side by side and readable, each live figure inside
    its tile, nothing cut off. Then (three of the units, so that the steps stay short on a loaded machine)
    step 1 is retaken for every slot ("Retake the step"); at step 2 the knocked unit fails alone, in words on
    its tile, and its own retake passes while the others keep their capture; the batch is aborted."""
    server = eight_server
    imus = _streaming(server, 8)
    j = Journey(browser, server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    p = j.page
    with server.client() as c:
        for serial in EIGHT:
            assert c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201

        def start(n):
            r = c.post("/api/procedures", json={"kind": "six-face", "capture_s": 1, "settle_s": 0.25, "slots": [
                {"serial": s, "imu": d["id"]} for s, d in zip(EIGHT[:n], imus[:n])]})
            assert r.status_code == 201, r.text
            p.goto(f"{server.base_url}/#/batches/{r.json()['id']}")
            _wait(p, "start", STATE_IS, ["awaiting_operator", None])
            return r.json()["id"]

        # ---- eight tiles at 1280 px: no sideways scrolling, no overlap, nothing (a figure, a word) cut off
        proc_id = start(8)
        assert [t.inner_text() for t in p.locator("[data-testid=slot-serial]").all()] == EIGHT
        _wait(p, "figures", "(n) => document.querySelectorAll('[data-testid=slot-live] .main-svg').length >= n", 8)
        layout = p.evaluate("""() => {
          const tiles = [...document.querySelectorAll('[data-testid=slot]')];
          const box = (el) => el.getBoundingClientRect();
          const cut = tiles.flatMap((t) => [...t.querySelectorAll('[data-testid=slot-serial], [data-testid=slot-word], '
                                                                  + '[data-testid=slot-live] .main-svg')]
            .filter((el) => el.scrollWidth > el.clientWidth + 1 || box(el).right > box(t).right + 1)).length;
          const r = tiles.map(box);
          const overlap = r.some((a, i) => r.some((b, k) => k > i && a.left < b.right - 1 && b.left < a.right - 1
                                                          && a.top < b.bottom - 1 && b.top < a.bottom - 1));
          return {scroll: document.documentElement.scrollWidth, view: window.innerWidth, cut, overlap,
                  widths: r.map((t) => Math.round(t.width)), rows: new Set(r.map((t) => Math.round(t.top))).size,
                  sizes: ['slot-serial', 'slot-word'].map((t) =>
                    parseFloat(getComputedStyle(document.querySelector(`[data-testid=${t}]`)).fontSize))};
        }""")
        assert layout["view"] == 1280 and layout["scroll"] <= layout["view"], layout
        assert not layout["overlap"] and layout["cut"] == 0, layout
        assert min(layout["widths"]) >= 280 and layout["rows"] <= 4, layout  # >= 2 tiles a row, each wide enough
        assert layout["sizes"][0] >= 24 and layout["sizes"][1] >= 28, layout
        p.screenshot(path=SHOT.format("eight"), full_page=True)
        _check(j, "eight tiles")
        assert c.post(f"/api/procedures/{proc_id}/actions", json={"action": "abort"}).status_code == 200
        proc_id = start(KNOCKED + 1)
    p.click("[data-testid=action-ready]")

    # ---- step 1: "Retake the step" captures every slot again (nothing failed)
    _at_review(p, 1)
    before = _attempts(server, proc_id, 0)
    p.click("[data-testid=action-retake-all]")
    _wait(p, "retake-all", "() => document.querySelector('[data-testid=state]').dataset.state !== 'reviewing'")
    _at_review(p, 1)
    after = _attempts(server, proc_id, 0)
    assert all(a > b for a, b in zip(after, before)), (before, after)
    p.click("[data-testid=action-ready]")

    # ---- step 2: the knocked unit fails alone; its own retake passes, the others keep their capture
    _wait(p, "step-2", STATE_IS, ["reviewing", "Step 2 of 6"])
    states = p.evaluate(TILES)
    assert states[KNOCKED] == "failed", states
    tile = p.locator(f"[data-testid=slot][data-slot='{KNOCKED}']")
    assert "Failed" in tile.locator("[data-testid=slot-word]").inner_text()
    assert "failed" in tile.locator("[data-testid=slot-checks]").inner_text().lower()
    assert "1 slot failed" in p.inner_text("[data-testid=hint]")
    assert p.inner_text("[data-testid=action-retake]") == "Retake the 1 failed slot"
    p.screenshot(path=SHOT.format("knocked"), full_page=True)
    _check(j, "a knocked unit")
    others = [i for i, st in enumerate(states) if st != "failed"]
    tile.locator("[data-testid=slot-retake]").click()
    _wait(p, "retake-knocked", "() => document.querySelector('[data-testid=state]').dataset.state !== 'reviewing'")
    _at_review(p, 2)
    attempts = _attempts(server, proc_id, 1)
    assert attempts[KNOCKED] >= 2 and all(attempts[i] == 1 for i in others), attempts
    assert p.evaluate(TILES) == ["captured"] * (KNOCKED + 1)

    # ---- abort: asked first, then every tile says so
    p.click("[data-testid=action-abort]")
    p.click("[data-testid=confirm-abort]")
    _wait(p, "aborted", STATE_IS, ["aborted", None])
    assert p.evaluate(TILES) == ["aborted"] * (KNOCKED + 1)
    _check(j, "batch aborted")
    j.ctx.close()


@pytest.mark.slow  # 24 cases (~1-2 min); the page is the six-face one's, a rate-table batch is tests/app/test_batches.py's
def test_a_two_unit_rate_table_batch(browser, hot_server):
    """Two units on the one simulated rate table, 1 s captures: the table's instruction once, every case by
    Ready, a gyro calibration per unit against its own truth, the work order."""
    server = hot_server
    serials = ["RT-0001", "RT-0002"]
    imus = _streaming(server, 2)
    j, p = _start_form(browser, server, serials, "rate-table")
    assert p.is_visible("#batch-table") and not p.is_visible("#batch-chamber")
    p.fill("#batch-capture", "1")
    p.fill("#batch-settle", "0.25")
    _scan_and_start(p, serials)
    _wait(p, "table-start", STATE_IS, ["awaiting_operator", "Step 1 of 24"])
    assert p.locator("[data-testid=slot]").count() == 2 and p.locator("[data-testid=instruction]").count() == 1
    _check(j, "rate-table batch, ready")
    p.click("[data-testid=action-ready]")
    for k in range(1, 25):
        _at_review(p, k, total=24)
        if k == 12:
            p.screenshot(path=SHOT.format("table"), full_page=True)
            _check(j, "rate-table batch, half-way")
        p.click("[data-testid=action-ready]")  # Next step / See the results
    _wait(p, "table-results", STATE_IS, ["awaiting_acceptance", None])
    truths = [t.inner_text() for t in p.locator("[data-testid=slot-truth]").all()]
    assert len(truths) == 2 and all("agrees" in t for t in truths), truths
    p.click("[data-testid=action-accept]")
    _wait(p, "table-done", STATE_IS, ["done", None])
    assert "2 of 2 units calibrated" in p.inner_text("[data-testid=summary]")
    _check(j, "rate-table batch, done")
    _stored_and_ordered(j, server, imus, "gyro")
    _check(j, "rate-table work order")
    j.ctx.close()


def test_a_two_unit_thermal_batch(browser, hot_server):
    """A chamber with two units, from the Batch page: Ready, the run goes on by itself to one fit per unit."""
    server = hot_server
    serials = ["TB-0001", "TB-0002"]
    imus = [d for d in _streaming(server, 2)]
    j, p = _start_form(browser, server, serials, "thermal")
    assert p.is_visible("#batch-chamber") and not p.is_visible("#batch-table")
    p.fill("#batch-setpoints", "0, 15, 30")
    p.fill("#batch-capture", "3")
    p.fill("#batch-settle", "0.5")
    _scan_and_start(p, serials)
    _wait(p, "thermal-start", STATE_IS, ["awaiting_operator", None])
    assert "/batches/" in p.url and p.locator("[data-testid=slot]").count() == 2
    _check(j, "thermal batch, ready")
    p.click("[data-testid=action-ready]")
    _wait(p, "thermal-done", STATE_IS, ["done", None], timeout=240_000)
    assert p.evaluate(TILES) == ["done", "done"]
    assert "2 of 2 units calibrated" in p.inner_text("[data-testid=summary]")
    p.screenshot(path=SHOT.format("thermal-done"), full_page=True)
    _check(j, "thermal batch, done")
    _stored_and_ordered(j, server, imus, "thermal")
    assert "Thermal" in p.inner_text(".page-head")
    _check(j, "thermal work order")
    j.ctx.close()

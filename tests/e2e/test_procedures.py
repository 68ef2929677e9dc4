"""Guided procedures in headless Chromium against ``imulab serve --simulate``, by clicking.

A technician starts each procedure from the Calibrate page, presses Ready (by
mouse and by Enter), retakes a step, reloads the page in the middle (the page
comes back at the same step and state), and accepts the result; the stored
calibration must agree with the simulator's truth. Captures are 1 s and the
settle window 0.25 s so that a run stays under a minute (the simulated unit
streams in real time at 200 Hz). Screenshots: /tmp/imulab-procedure-e2e-*.png.
"""

from __future__ import annotations

import json
import re
import uuid

import numpy as np
import pytest

from tests.conftest import empty_database
from tests.e2e.conftest import migrated_with_token, running_server
from tests.test_message_words import JARGON

pytestmark = pytest.mark.e2e

SEED = 4242
SHOT = "/tmp/imulab-procedure-e2e-{}.png"
STEP_TIMEOUT_MS = 20_000


@pytest.fixture(scope="module")
def sim_server(tmp_path_factory):
    """``imulab serve --simulate`` (seeded) on a fresh database, one technician token."""
    tmp = tmp_path_factory.mktemp("procedures-e2e")
    with empty_database(tmp, "imulab_p", "e2e.db") as url:
        token = migrated_with_token(url, name="Ann Technician")
        with running_server(url, token, tmp, simulate=True, env={"IMULAB_SIMULATE_SEED": str(SEED)}) as server:
            yield server


def _page(browser, server, width=1280, height=800):
    ctx = browser.new_context(viewport={"width": width, "height": height})
    ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    page = ctx.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    return ctx, page, errors


def _state(page, state, timeout=STEP_TIMEOUT_MS):
    try:
        page.wait_for_selector(f"[data-testid=state][data-state={state}]", timeout=timeout)
    except Exception:
        page.screenshot(path=SHOT.format(f"failed-waiting-for-{state}"), full_page=True)
        raise


def _step(page) -> str:
    return page.locator("[data-testid=step-count]").inner_text()


def _start(page, server, kind, serial):
    page.goto(f"{server.base_url}/#/calibrate")
    try:
        page.wait_for_selector("[data-testid=start]:not([disabled])", timeout=STEP_TIMEOUT_MS)
    except Exception:
        page.screenshot(path=SHOT.format("start-failed"))
        raise
    page.locator(f"[data-kind={kind}]").click()
    page.locator("#proc-capture").fill("1")
    page.locator("details.proc-advanced summary").click()
    page.locator("#proc-settle").fill("0.25")
    # As a barcode scanner does: the serial, then Enter. A new serial is never
    # registered silently, and the simulated IMU reports another serial.
    page.locator("#proc-unit").fill(serial)
    page.locator("#proc-unit").press("Enter")
    page.wait_for_selector("[data-testid=not-registered]")
    with server.client() as c:
        assert c.get(f"/api/units/{serial}").status_code == 404
    page.locator("#proc-register").check()
    page.locator("[data-testid=start]").click()
    page.wait_for_selector("[data-testid=mismatch-stop]")
    assert "reports serial" in page.locator("[data-testid=serial-mismatch]").inner_text()
    page.locator("#proc-mismatch-ok").check()
    page.locator("[data-testid=start]").click()
    _state(page, "awaiting_operator")


def _next(page, k, total, *, keyboard=False, shot=None):
    """In reviewing of step k (1-based): go on to step k + 1 (or the result). Few round trips to the browser."""
    seen = page.evaluate("""() => [document.querySelector('[data-testid=step-count]').innerText,
                                   document.querySelector('[data-testid=verdict]').innerText]""")
    assert seen[0] == f"Step {k} of {total}" and seen[1].startswith("\u2713"), seen
    if keyboard:
        page.keyboard.press("Enter")
    else:
        page.locator("[data-testid=action-ready]").click()
    if shot:  # the page shows the capture (a 1 s state) with its countdown
        _state(page, "capturing")
        # A 1 s capture may end before its countdown is drawn on a loaded machine: then no countdown to show.
        page.wait_for_selector("[data-testid=time-left], [data-testid=state]:not([data-state=capturing])")
        page.screenshot(path=SHOT.format(shot))
    want = (f"Step {k + 1} of {total}", "reviewing") if k < total else (f"Step {k} of {total}", "awaiting_acceptance")
    try:
        page.wait_for_function("""([text, state]) => {
            const c = document.querySelector('[data-testid=step-count]');
            const s = document.querySelector('[data-testid=state]');
            return c && s && c.innerText === text && s.dataset.state === state; }""", arg=list(want),
                               timeout=STEP_TIMEOUT_MS)
    except Exception:
        page.screenshot(path=SHOT.format(f"failed-step-{k}"), full_page=True)
        raise


def _truth_ok(page):
    note = page.locator("[data-testid=truth-check]").inner_text()
    assert "agrees with" in note, note


def _no_overflow(page):
    assert page.evaluate("document.documentElement.scrollWidth <= document.documentElement.clientWidth + 1")


def test_six_face_by_clicking_with_a_retake_and_a_reload(browser, sim_server):
    ctx, page, errors = _page(browser, sim_server)
    serial = f"E2E-6F-{uuid.uuid4().hex[:6]}"
    _start(page, sim_server, "six-face", serial)
    assert _step(page) == "Step 1 of 6"
    assert page.locator("[data-testid=picture] svg [data-face='-z'].face-up").count() == 1
    assert "Ready" in page.locator("[data-testid=action-ready]").inner_text()
    page.screenshot(path=SHOT.format("sixface-start"))
    page.locator("[data-testid=action-ready]").click()
    _state(page, "reviewing")
    page.screenshot(path=SHOT.format("sixface-review"))
    assert page.locator("[data-testid=checks] [data-passed=true]").count() >= 3
    # Retake step 1 (the R key), then go on by Enter.
    page.keyboard.press("r")
    page.wait_for_selector("[data-testid=state]:not([data-state=reviewing])", timeout=STEP_TIMEOUT_MS)
    _state(page, "reviewing")
    assert "attempt 2" in page.locator("[data-testid=procedure]").inner_text()
    _next(page, 1, 6, keyboard=True)
    _next(page, 2, 6)
    # Esc asks before aborting; "Keep going" leaves it running.
    page.keyboard.press("Escape")
    page.wait_for_selector("[data-testid=abort-dialog][open]")
    page.locator("[data-testid=keep-going]").click()
    page.wait_for_selector("[data-testid=abort-dialog]:not([open])", state="attached")
    # A reload in the middle comes back at the same step and state.
    url = page.url
    page.reload()
    _state(page, "reviewing")
    assert page.url == url and _step(page) == "Step 3 of 6"
    assert page.locator("[data-testid=picture] svg [data-face='+y'].face-up").count() == 1
    _next(page, 3, 6)
    _next(page, 4, 6, keyboard=True)
    _next(page, 5, 6)
    _next(page, 6, 6)
    _truth_ok(page)
    page.screenshot(path=SHOT.format("sixface-result"), full_page=True)
    page.locator("[data-testid=action-accept]").click()
    _state(page, "done")
    assert "Stored as calibration #" in page.locator("[data-testid=verdict]").inner_text()
    page.screenshot(path=SHOT.format("sixface-done"))
    page.locator("[data-testid=open-calibration]").click()
    page.wait_for_selector("[data-testid=result]", timeout=STEP_TIMEOUT_MS)
    # The stored calibration (via the API) agrees with the simulator's truth within the bound that the
    # sigma's degrees of freedom give (about 5 for six faces: Student-t tails; procedures.service.agreement_bound).
    with sim_server.client() as c:
        cal = c.get(f"/api/units/{serial}/calibrations").json()[0]
        truth = c.get("/api/devices/imu-1").json()["truth"]["accel"]
        procs = c.get(f"/api/units/{serial}/procedures").json()
        bound = c.get(f"/api/procedures/{procs[0]['id']}").json()["result"]["simulator_truth"]["bound"]
    assert cal["kind"] == "accel" and cal["created_by"] == "Ann Technician"
    assert 3.5 < bound < 12, bound
    for key in ("bias", "matrix"):
        err = np.array(cal[key]) - np.array(truth[key])
        assert np.all(np.abs(err) <= bound * np.array(cal["uncertainty"][key])), (key, err, bound)
    assert procs[0]["state"] == "done" and procs[0]["calibration_id"] == cal["id"]
    assert errors == [], errors
    ctx.close()


#: "case 6", "case 6 (level, 12 rpm cw)" in the words of a check (the label is optional).
CASE_WORDS = re.compile(r"\bcase (\d+)(?: \(([^)]+)\))?")


def _case_numbers_of_step(page, k: int, total: int) -> str:
    """Reviewing step k (1-based): the step's number, its message and the next step say k (and k + 1), and a
    check naming a case names case k. Returns the step's label as the message gives it."""
    seen = page.evaluate("""() => Object.fromEntries(['step-count', 'message', 'next-step', 'checks'].map((t) => {
        const el = document.querySelector(`[data-testid=${t}]`); return [t, el ? el.innerText : '']; })
        .concat([['num', document.querySelector('.proc-stepnum').innerText]]))""")
    assert seen["num"] == str(k) and seen["step-count"] == f"Step {k} of {total}", seen
    m = re.match(rf"Step {k} of {total} \(([^)]+)\) captured", seen["message"])
    assert m, seen
    if k < total:
        nxt = seen["next-step"].removeprefix("Next: ").removeprefix("re-mount the unit, ")
        assert f"step {k + 1}," in seen["message"] and nxt.startswith(f"{k + 1}. "), seen
    assert all(int(n) == k for n, _ in CASE_WORDS.findall(seen["checks"])), seen
    return m.group(1)


def _case_numbers_of_result(page, labels: dict[int, str]) -> None:
    """The summary before acceptance: every case a check names is 1..24 with the label of that step, a
    check line's subject and its words name the same case, and the steps to retake count from 1."""
    page.locator("details.proc-allchecks summary").click()
    lines = page.locator("[data-testid=all-checks] li").all_inner_texts()
    named = [(int(n), label) for line in lines for n, label in CASE_WORDS.findall(line)]
    assert len(named) >= 2 * 24, lines  # table_steady of every case: its subject and its words
    for n, label in named:
        # The words may give the whole label or its rate alone ("case 20 (6 rpm)").
        assert 1 <= n <= 24 and re.search(rf"(^|, ){re.escape(label)}", labels[n]), (n, label, labels.get(n))
    for line in lines:
        assert len({n for n, _ in CASE_WORDS.findall(line)}) <= 1, line
    assert not [rx.pattern for rx in JARGON for line in lines if rx.search(line)], lines  # no "cases[3]"
    picks = page.locator("#retake-step option").all_inner_texts()
    assert picks == [f"{n}. {labels[n]}" for n in range(1, 25)], picks


def test_rate_table_by_clicking_with_a_retake_and_a_reload(browser, sim_server):
    """Also issue 15 "case numbers 0-based in one message and 1-based in the steps": step titles, messages,
    the summary's checks and the calibration page count the 24 cases 1..24, in agreement."""
    ctx, page, errors = _page(browser, sim_server)
    serial = f"E2E-RT-{uuid.uuid4().hex[:6]}"
    _start(page, sim_server, "rate-table", serial)
    assert _step(page) == "Step 1 of 24"
    assert "1 rpm counter-clockwise" in page.locator("[data-testid=step-label]").inner_text()
    page.locator("[data-testid=action-ready]").click()
    _state(page, "reviewing")
    assert {"Mounting", "Rate", "Steady"} <= set(page.locator("[data-testid=checks] strong").all_inner_texts())
    page.locator("[data-testid=action-retake]").click()  # retake the first case
    page.wait_for_selector("[data-testid=state]:not([data-state=reviewing])", timeout=STEP_TIMEOUT_MS)
    _state(page, "reviewing")
    labels = {}
    for k in range(1, 24):
        labels[k] = _case_numbers_of_step(page, k, 24)
        if k == 8:
            assert "re-mount" in page.locator("[data-testid=next-step]").inner_text()
            page.screenshot(path=SHOT.format("ratetable-remount"))
        if k == 12:
            page.reload()
            _state(page, "reviewing")
            assert _step(page) == "Step 12 of 24"
        _next(page, k, 24, keyboard=k % 2 == 0, shot="ratetable-capturing" if k == 2 else None)
    labels[24] = _case_numbers_of_step(page, 24, 24)
    _next(page, 24, 24)
    _truth_ok(page)
    _case_numbers_of_result(page, labels)
    page.screenshot(path=SHOT.format("ratetable-result"), full_page=True)
    page.keyboard.press("Enter")  # accept
    _state(page, "done")
    with sim_server.client() as c:
        cal = c.get(f"/api/units/{serial}/calibrations").json()[0]
    assert cal["kind"] == "gyro" and len(cal["cases"]) == 24 and len(cal["captures"]) == 24
    # The calibration page: the case table's numbers and the checks' subjects count from 1 too.
    page.locator("[data-testid=open-calibration]").click()
    page.wait_for_selector("[data-testid=cases-table]", timeout=STEP_TIMEOUT_MS)
    ids = page.evaluate("""() => [...document.querySelectorAll('[data-testid=cases-table] tr[data-case]')].map(
        (tr) => [Number(tr.dataset.case), tr.querySelector('th').innerText])""")
    assert sorted(int(shown) for _, shown in ids) == list(range(1, 25)) and all(int(t) == i + 1 for i, t in ids), ids
    for line in page.locator("[data-testid=check]").all_text_contents():
        named = CASE_WORDS.findall(line)
        assert len({n for n, _ in named}) <= 1 and all(1 <= int(n) <= 24 for n, _ in named), line
    assert errors == [], errors
    ctx.close()


def test_orientation_pictures_are_right_handed(browser, sim_server):
    """The cube is drawn as the unit really is (not a mirror image), with the asked face up."""
    ctx, page, errors = _page(browser, sim_server)
    page.goto(f"{sim_server.base_url}/#/calibrate")
    page.wait_for_selector("[data-testid=start]")
    out = page.evaluate("""async () => {
      const m = await import('/static/js/plots/orientation.js');
      const det = ({x, y, z}) => x[0] * (y[1] * z[2] - y[2] * z[1]) - x[1] * (y[0] * z[2] - y[2] * z[0])
                                 + x[2] * (y[0] * z[1] - y[1] * z[0]);
      const res = {};
      for (const [face, [r, p]] of Object.entries(m.FACE_ATTITUDE)) {
        const a = m.screenAxes(r, p);
        const up = {'+x': a.x, '-x': a.x.map((c) => -c), '+y': a.y, '-y': a.y.map((c) => -c),
                    '+z': a.z, '-z': a.z.map((c) => -c)}[face];
        const svg = m.facePicture(face);
        res[face] = [det(a), up[1], svg.querySelectorAll(`[data-face="${face}"].face-up`).length];
      }
      for (const [r, p] of [[85, 0], [0, 85]]) res[`table ${r} ${p}`] = [det(m.screenAxes(r, p)), null, 1];
      return res;
    }""")
    for name, (det, up_screen, highlighted) in out.items():
        assert det == pytest.approx(1.0), (name, det)
        assert highlighted == 1, name
        if up_screen is not None:  # the face that must point up is drawn pointing up (screen "up" component)
            assert up_screen == pytest.approx(np.sqrt(2.0 / 3.0)), (name, up_screen)
    assert errors == [], errors
    ctx.close()


def test_tablet_layout(browser, sim_server):
    """A tablet in portrait: one column, nothing wider than the screen, the actions reachable."""
    ctx, page, errors = _page(browser, sim_server, width=820, height=1180)
    _start(page, sim_server, "six-face", f"E2E-TAB-{uuid.uuid4().hex[:6]}")
    _no_overflow(page)
    box = page.locator("[data-testid=action-ready]").bounding_box()
    assert box["y"] + box["height"] < 1180 and box["height"] >= 44  # a finger-sized target above the fold
    page.locator("[data-testid=action-ready]").click()
    _state(page, "reviewing")
    _no_overflow(page)
    page.screenshot(path=SHOT.format("tablet"), full_page=True)
    page.keyboard.press("Escape")
    page.locator("[data-testid=confirm-abort]").click()
    _state(page, "aborted")
    assert errors == [], errors
    ctx.close()

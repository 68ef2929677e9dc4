"""The frontend's shared helpers in the browser: the error notice's disclosure and
the polling backoff (docs/frontend.md).

* A failed request shows a sentence a technician reads; what was asked and answered
  (the API path, the status) sits in a closed "Technical details" disclosure, out of
  the page's visible text until opened.
* ``poll.js``: a failing look is retried after min(base * 2^n, 15 s) up to the miss
  limit, then reported once; STOP and a left page end the loop. Checked on the waits
  the helper announces (no clock is read).
"""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.e2e


def _page(browser, server):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    return ctx, ctx.new_page()


def test_error_details_sit_behind_a_disclosure_and_polls_back_off(live_server, browser):
    ctx, page = _page(browser, live_server)
    page.goto(f"{live_server.base_url}/#/noise/987654")
    notice = page.locator('[data-testid="error"]')
    notice.wait_for()
    assert "Not found" in notice.inner_text()
    disclosure = notice.locator('[data-testid="error-technical"]')
    assert disclosure.evaluate("(d) => d.open") is False
    assert "/api/" not in page.locator("main").inner_text()
    disclosure.locator("summary").click()
    assert "GET /api/noise-analyses/987654 \u2192 HTTP 404" in disclosure.inner_text()

    out = page.evaluate("""async () => {
      const { poll, STOP } = await import('/static/js/poll.js');
      const { BACKOFF } = await import('/static/js/constants.js');
      const cleanups = [];
      let current = true;
      const ctx = { isCurrent: () => current, onCleanup: (fn) => cleanups.push(fn) };
      const busy = Object.assign(new Error('busy'), { status: 503 });
      // Fails until told otherwise: every miss is announced with its wait, then the error once.
      const waits = [];
      const errors = [];
      await new Promise((done) => poll(async () => { throw busy; }, {
        ctx, intervalMs: 1, onMiss: (e, wait) => waits.push(wait), onError: (e) => { errors.push(e.status); done(); } }));
      // A 404 is not worth another look: reported at once.
      const at404 = [];
      await new Promise((done) => poll(async () => { throw Object.assign(new Error('gone'), { status: 404 }); }, {
        ctx, intervalMs: 1, onMiss: () => at404.push('miss'), onError: () => { at404.push('error'); done(); } }));
      // Two good looks, then STOP.
      let looks = 0;
      await new Promise((done) => poll(async () => { looks += 1; if (looks === 3) { setTimeout(done, 20); return STOP; } }, { ctx, intervalMs: 1 }));
      // A left page ends the loop: no look after the cleanups ran.
      let after = 0;
      const p = poll(async () => { after += 1; }, { ctx, intervalMs: 5, delayMs: 5 });
      current = false;
      cleanups.forEach((fn) => fn());
      await new Promise((r) => setTimeout(r, 40));
      return { waits, errors, at404, looks, after, max: BACKOFF.MAX_MISSES, stopped: typeof p.stop };
    }""")
    assert out["waits"] == [2 ** n for n in range(1, out["max"] + 1)]
    assert out["errors"] == [503]
    assert out["at404"] == ["error"]
    assert out["looks"] == 3
    assert out["after"] == 0
    ctx.close()


def test_check_details_and_server_notes_show_words_with_the_jargon_behind_the_disclosure(live_server, browser):
    """Issue 15: a check's detail, shown as the server wrote it, may name a field or a route; the checks
    widget (calibration pages) and the procedure page show its words, the full text in a closed
    "Technical details" disclosure. A detail without jargon shows as it is, with no disclosure."""
    ctx, page = _page(browser, live_server)
    page.goto(f"{live_server.base_url}/#/units")
    page.wait_for_selector("main")
    out = page.evaluate("""async () => {
      const { checksCard } = await import('/static/js/widgets/checks.js');
      const el = checksCard({ checks: [
        { name: "gravity", passed: false, severity: "error",
          detail: "accelerometer magnitude off by 12 %; otherwise check accel_units (POST /api/units/X/thermal)" },
        { name: "table_steady", passed: true, detail: "table rate steady within 0.1 % of 6 rpm" }] });
      document.querySelector('main').append(el);
      const details = [...el.querySelectorAll('[data-testid=check] .detail')];
      return details.map((d) => ({ visible: d.innerText, disclosures: d.querySelectorAll('[data-testid=error-technical]').length,
                                   hidden: d.textContent }));
    }""")
    words, summary = out[0]["visible"].strip().split("\n")  # the disclosure shows only its summary, closed
    assert words.strip() == "Accelerometer magnitude off by 12 %." and summary.strip() == "Technical details"
    assert out[0]["disclosures"] == 1 and "accel_units" in out[0]["hidden"] and "POST /api/units" in out[0]["hidden"]
    assert out[1]["hidden"].strip() == "table rate steady within 0.1 % of 6 rpm" and out[1]["disclosures"] == 0
    ctx.close()

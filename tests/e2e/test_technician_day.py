"""The technician's day in one browser journey (issue 15), against ``imulab serve --simulate`` with
the four-eyes rule on (the product's default):

first start (the first admin is created in the browser) -> users and lab branding on the Admin
page (the logo too) -> the technician signs in, registers the unit, runs the six-face procedure by clicking and
accepts it -> a supervisor (the second person) approves -> the certificate names the lab, the procedure
and its devices and says SIMULATED DATA -> the approved export verifies as intact and in force.

It fails on any console error, any failed request or HTTP error answer, and on any API jargon
(a route, a file name, a field path, JSON) in the visible text of a page it passes through.
"""

from __future__ import annotations

import base64
import re
import time

import httpx
import pytest

from tests.conftest import empty_database
from tests.e2e.conftest import migrated_with_token, running_server
from tests.e2e.test_procedures import STEP_TIMEOUT_MS, _next, _state

pytestmark = pytest.mark.e2e

SEED = 515
#: The lab's logo: a 1 x 1 PNG.
LOGO = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg=="
PASSWORDS = {"ada": "first light at dawn 1", "tina": "turns the tables 2", "sam": "signs it off 3"}
#: The page's own list (frontend/js/plain.js JARGON): what a technician must never read; one copy.
from tests.test_message_words import JARGON  # noqa: E402


@pytest.fixture(scope="module")
def day_server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("technician-day")
    env = {"IMULAB_SIMULATE_SEED": str(SEED), "IMULAB_APPROVAL_FOUR_EYES": "1"}
    with empty_database(tmp, "imulab_d", "day.db") as url:
        token = migrated_with_token(url, name="day-check")  # the test's own look at the API; no user exists
        with running_server(url, token, tmp, simulate=True, env=env) as server:
            yield server


def _on(request, page) -> bool:
    """The request is the page's own (a request of a closed frame or a worker has none)."""
    try:
        return request.frame.page == page
    except Exception:  # noqa: BLE001 - Playwright raises its own error for a frameless request
        return False


class Journey:
    """One browser context with the day's strict watch."""

    def __init__(self, browser, server, *, allow_status=()):
        self.server = server
        self.allow_status = set(allow_status)  # answers a test causes on purpose
        self.ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
        self.problems: list[str] = []
        self.pending: set = set()
        self.ctx.on("page", self._watch)
        self.page = self.ctx.new_page()

    def _watch(self, page):
        page.on("console", lambda m: self.problems.append(f"console {m.type} on {page.url}: {m.text}")
                if m.type == "error" and not any(f"status of {c}" in m.text for c in self.allow_status) else None)
        page.on("pageerror", lambda e: self.problems.append(f"uncaught error on {page.url}: {e}"))
        # ERR_ABORTED: the page cancelled the request itself (a page left behind aborts its fetches).
        page.on("requestfailed", lambda r: self.problems.append(f"request failed: {r.method} {r.url} {r.failure}")
                if "ERR_ABORTED" not in (r.failure or "") else None)
        page.on("response", lambda r: self.problems.append(f"HTTP {r.status}: {r.request.method} {r.url}")
                if r.status >= 400 and r.status not in self.allow_status else None)
        # Requests in flight, long polls left out (a procedure page always has one open).
        page.on("request", lambda r: self.pending.add(r) if "wait_s=" not in r.url else None)
        page.on("requestfinished", self.pending.discard)
        page.on("requestfailed", self.pending.discard)

    def settled(self, page, timeout_s: float = 30.0):
        """The page has loaded what it loads: no request in flight (long polls aside) for 0.3 s.

        Playwright's "networkidle" (no connection for 0.5 s) never comes on a page that long-polls
        with a quarter-second pause between reads, as the procedure and batch pages do.
        """
        page.wait_for_load_state("load")
        deadline = time.monotonic() + timeout_s
        quiet_since = None
        while time.monotonic() < deadline:
            busy = any(_on(r, page) for r in list(self.pending))
            if busy:
                quiet_since = None
            elif quiet_since is None:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since >= 0.3:
                return
            page.wait_for_timeout(50)
        raise AssertionError(f"the page still loads after {timeout_s:.0f} s: "
                             + ", ".join(sorted(r.url for r in self.pending))[:500])

    def check(self, where: str, page=None):
        """No problem so far, and no jargon in what the page shows."""
        page = page or self.page
        self.settled(page)
        # Values shown as values (<code>: a token's first characters, a serial) are data the
        # technician copies, not words addressed to them: they are left out of the jargon watch.
        text = page.evaluate("""() => {
          let t = document.body.innerText;
          for (const c of document.querySelectorAll("body code")) if (c.innerText) t = t.split(c.innerText).join(" ");
          return t; }""")
        jargon = [f"{rx.pattern!r} matches {m.group(0)!r} in ...{text[max(0, m.start() - 60):m.end() + 60]!r}..."
                  for rx in JARGON for m in [rx.search(text)] if m]
        assert not jargon, f"{where}: API jargon in the visible text:\n" + "\n".join(jargon)
        assert not self.problems, f"{where}:\n" + "\n".join(self.problems)

    def sign_in(self, username):
        p = self.page
        p.wait_for_selector("#login-form:not([hidden])")
        p.fill("#signin-username", username)
        p.fill("#signin-password", PASSWORDS[username])
        p.click("#login-submit")
        p.wait_for_function("(name) => document.getElementById('session-state').innerText.includes(name)",
                            arg=username)

    def sign_out(self):
        self.page.click("#signout")
        self.page.wait_for_selector("#login-form:not([hidden])")


def test_the_technicians_day(browser, day_server):
    server = day_server
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        imu = next(d for d in api.get("/api/devices").json() if d["kind"] == "imu")
    serial = imu["serial"]  # the technician scans the label of the unit on the fixture
    j = Journey(browser, server)
    p = j.page

    # First start: no admin yet, so the page offers to create one (no token from the server's log).
    p.goto(server.base_url + "/")
    p.wait_for_selector("#setup-form:not([hidden])")
    j.check("first start")
    p.fill("#setup-username", "ada")
    p.fill("#setup-name", "Ada Admin")
    p.fill("#setup-password", PASSWORDS["ada"])
    p.fill("#setup-password2", PASSWORDS["ada"])
    p.click("#setup-submit")
    p.wait_for_function("() => document.getElementById('session-state').innerText.includes('ada')")

    # Admin: two people (four eyes), and the lab's name on certificates.
    p.goto(server.base_url + "/#/admin")
    p.wait_for_selector("[data-testid=lab-form]")
    for username, role in (("tina", "technician"), ("sam", "supervisor")):
        p.fill("#user-username", username)
        p.fill("#user-display", username.title())
        p.select_option("#user-role", role)
        p.fill("#user-password", PASSWORDS[username])
        p.click("[data-testid=user-create]")
        p.wait_for_selector(f"[data-testid=user-created]:has-text('{username}')")
    p.fill("#lab-lab_name", "Acme Inertial Lab")
    p.fill("#lab-accreditation", "DAkkS D-K-12345-01-00")
    p.fill("#lab-signatory", "Dr. Sam Supervisor")
    assert p.is_checked("#lab-four-eyes")
    p.click("[data-testid=lab-save]")
    p.wait_for_selector("[data-testid=lab-saved]")
    p.set_input_files("#lab-logo", {"name": "logo.png", "mimeType": "image/png", "buffer": base64.b64decode(LOGO)})
    p.wait_for_selector("label[for=lab-logo]:has-text('Logo (set')")
    j.check("admin page")
    j.sign_out()

    # The technician: register the unit, calibrate it from its page.
    j.sign_in("tina")
    p.goto(server.base_url + "/#/units")
    p.fill("#unit-serial", serial)
    p.click("form.register button[type=submit]")
    # Never approved: it is on the due list, and in the batch's printable work order.
    p.wait_for_selector(f"[data-testid=due-table] tr[data-serial='{serial}'][data-state=never]")
    p.click("[data-testid=work-order-link]")
    p.wait_for_selector(f"[data-testid=work-order] tr[data-serial='{serial}']")
    j.check("work order")
    p.go_back()
    p.click(f"[data-testid=units-table] a:has-text('{serial}')")
    p.wait_for_selector("[data-testid=calibrate-unit]")
    j.check("unit page")
    p.click("[data-testid=calibrate-unit]")
    p.wait_for_selector("[data-testid=start]:not([disabled])", timeout=STEP_TIMEOUT_MS)
    p.locator("[data-kind=six-face]").click()
    p.fill("#proc-capture", "1")
    p.locator("details.proc-advanced summary").click()
    p.fill("#proc-settle", "0.25")
    assert p.input_value("#proc-unit") == serial
    j.check("calibrate page")
    p.click("[data-testid=start]")
    _state(p, "awaiting_operator")
    j.check("procedure, first step")
    p.click("[data-testid=action-ready]")
    _state(p, "reviewing")
    # The review names the button under it ("Next step"), not a Ready button that is not there.
    assert p.inner_text("[data-testid=action-ready]").startswith("Next step") and "Press Ready" not in p.inner_text("main")
    for k in range(1, 7):
        _next(p, k, 6)
    j.check("procedure result")
    p.click("[data-testid=action-accept]")
    _state(p, "done")
    cal_id = int(re.search(r"#(\d+)", p.locator("[data-testid=verdict]").inner_text()).group(1))
    p.goto(f"{server.base_url}/#/calibrations/{cal_id}")
    p.wait_for_selector("[data-testid=approval-pending]")
    j.check("calibration page (technician)")
    j.sign_out()

    # The supervisor, a second person, approves; the certificate names the lab.
    j.sign_in("sam")
    p.goto(f"{server.base_url}/#/calibrations/{cal_id}")
    p.click("[data-testid=approve]")
    p.wait_for_selector("[data-testid=status]:has-text('approved')")
    j.check("calibration page (approved)")
    with j.ctx.expect_page() as new:
        p.click("[data-testid=certificate-html]")
    cert = new.value
    cert.wait_for_load_state()
    text = cert.inner_text("body")
    for want in ("Acme Inertial Lab", "DAkkS D-K-12345-01-00", "Dr. Sam Supervisor", "SIMULATED DATA", "APPROVED",
                 serial):
        assert want in text, want
    assert cert.locator("img[src^='data:image/png']").count() == 1  # the lab's logo
    # The guided procedure and its devices by name, serial and firmware, never "not recorded".
    named = cert.evaluate("""() => Object.fromEntries([...document.querySelectorAll('dt')].map(
        (dt) => [dt.innerText.trim(), dt.nextElementSibling ? dt.nextElementSibling.innerText : '']))""")
    assert "six-face" in named["Procedure"].lower(), named["Procedure"]
    assert f"serial {serial}" in named["Equipment"] and "firmware" in named["Equipment"], named["Equipment"]
    assert "SIMULATED" in named["Equipment"] and "not recorded" not in named["Procedure"] + named["Equipment"]
    j.check("certificate", cert)
    cert.close()

    # The approved export, then the Verify page: intact and the revision in force (not a draft).
    p.select_option("#export-format", "json")
    with p.expect_download() as dl:
        p.click("[data-testid=export]")
    exported = dl.value.path()
    p.goto(f"{server.base_url}/#/verify")
    p.set_input_files("#verify-file", exported)
    p.click("[data-testid=verify-submit]")
    result = p.locator("[data-testid=verify-result]")
    result.wait_for()
    assert result.get_attribute("data-code") == "valid" and result.get_attribute("data-standing") not in (
        "draft", "superseded", "unknown"), result.inner_text()
    j.check("verify page")

    # A drive of this unit replayed with its approved calibration applied: the replay names which.
    p.goto(f"{server.base_url}/#/replays")
    rows = "t,ax,ay,az,gx,gy,gz\n" + "".join(f"{k / 50:.2f},0,0,-9.8,0,0,0\n" for k in range(100))
    p.set_input_files("#replay-imu", {"name": "drive.csv", "mimeType": "text/csv", "buffer": rows.encode()})
    for field, value in (("lat_deg", "45.07"), ("lon_deg", "7.69"), ("static_s", "1"), ("yaw_deg", "30"),
                         ("name", "Yard test calibrated"), ("unit", serial)):
        p.fill(f"#replay-{field}", value)
    p.check("#replay-apply-cal")
    p.click("[data-testid=upload-submit]")
    p.wait_for_function("() => /^#\\/replays\\/\\d+$/.test(location.hash)", timeout=STEP_TIMEOUT_MS)
    p.wait_for_selector("[data-testid=inputs]", timeout=STEP_TIMEOUT_MS)
    assert f"accelerometer #{cal_id}" in p.inner_text("[data-testid=inputs]")
    j.check("replay with the calibration applied")
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        cal = api.get(f"/api/calibrations/{cal_id}").json()
    assert cal["status"] == "approved" and cal["created_by"] == "tina" and cal["approved_by"] == "sam"
    j.sign_out()
    j.check("signed out")
    j.ctx.close()


def test_the_calibrate_page_says_it_before_the_start(browser, day_server):
    """Latitude from the GPS, a rate-table capture shorter than one revolution warned before the start,
    and a refused start in words with the technical text behind Details."""
    import json

    server = day_server
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        for _ in range(120):  # a fresh server's simulated GPS gives its first fix within a few seconds
            devices = api.get("/api/devices").json()
            if any(d["kind"] == "gps" and d.get("last_fix") for d in devices):
                break
            time.sleep(0.25)
        imu = next(d for d in devices if d["kind"] == "imu")
        gps = next(d for d in devices if d["kind"] == "gps" and d.get("last_fix"))
        api.post("/api/units", json={"serial": imu["serial"], "model": "3DM-GX3-25"})  # 409 if the day registered it
        busy = api.post(f"/api/units/{imu['serial']}/procedures",
                        json={"kind": "six-face", "imu": imu["id"], "capture_s": 1})
        assert busy.status_code == 201, busy.text
    j = Journey(browser, server, allow_status={409})
    p = j.page
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    try:
        p.goto(f"{server.base_url}/#/calibrate/{imu['serial']}")
        p.wait_for_selector("[data-testid=start]:not([disabled])", timeout=STEP_TIMEOUT_MS)
        p.locator("details.proc-advanced summary").click()
        assert float(p.input_value("#proc-lat")) == pytest.approx(gps["last_fix"]["lat_deg"], abs=1e-6)
        assert f"From the GPS {gps['id']}" in p.inner_text("[data-testid=lat-from-gps]")

        p.locator("[data-kind=rate-table]").click()
        assert not p.is_visible("[data-testid=capture-short]")  # 60 s: a whole turn at 1 rpm
        p.fill("#proc-capture", "20")
        assert "less than one revolution at 1 rpm" in p.inner_text("[data-testid=capture-short]")
        p.locator("[data-kind=six-face]").click()
        assert not p.is_visible("[data-testid=capture-short]")

        with p.expect_response(lambda r: r.url.endswith("/procedures") and r.request.method == "POST") as answer:
            p.click("[data-testid=start]")  # the IMU is busy with the procedure started above
        notice = p.locator("[data-testid=error]")
        notice.wait_for()
        assert f"in use by procedure {busy.json()['id']}" in notice.inner_text()
        # The refusal's words as the server wrote them, with their spaces (the page adds its heading).
        assert not _lost_spaces(notice.inner_text(), answer.value.json()["detail"],
                                "Starting the procedure: not possible now. Technical details"), notice.inner_text()
        j.check("refused start")  # no route in the visible words ...
        p.click(".tech-details summary")
        assert "/procedures" in p.inner_text(".tech-details pre")  # ... the details keep it
    finally:
        with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
            api.post(f"/api/procedures/{busy.json()['id']}/actions", json={"action": "abort"})
        j.ctx.close()


def test_a_recording_goes_to_the_noise_analysis_in_one_step(browser, day_server):
    """Devices -> Record -> Analyse noise: no CSV download and upload in between."""
    import json

    server = day_server
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        imu = next(d for d in api.get("/api/devices").json() if d["kind"] == "imu")
        api.post("/api/units", json={"serial": imu["serial"], "model": "3DM-GX3-25"})  # 409 if registered already
    j = Journey(browser, server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    p = j.page
    p.goto(f"{server.base_url}/#/live")
    p.fill("#rec-unit", imu["serial"])
    p.fill("#rec-seconds", "2")
    p.click("form[aria-label='Record the IMU'] button[type=submit]")
    button = p.locator("[data-testid=analyse-noise]")
    button.wait_for(timeout=STEP_TIMEOUT_MS)
    # The live figure redraws many times a second beside it: on a loaded machine a pointer click can wait
    # for the page's busy main thread longer than the test would; the click event itself is the same.
    button.dispatch_event("click")
    p.wait_for_url(re.compile(r".*#/noise/\d+$"))
    p.wait_for_selector("[data-testid=parameters]", timeout=STEP_TIMEOUT_MS)
    analysis = int(p.url.rsplit("/", 1)[1])
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        a = api.get(f"/api/noise-analyses/{analysis}").json()
    assert a["status"] == "done" and a["unit"] == imu["serial"] and a["n_samples"] >= 300
    j.check("noise analysis of a recording")
    j.ctx.close()


def _lost_spaces(shown: str, *sources: str) -> list[str]:
    """Words of ``shown`` that none of ``sources`` has: two words run together where a space was lost
    ("timestamp" from "time stamp", "Retakeit" from "Retake it")."""
    known = {w.lower() for s in sources for w in re.findall(r"[A-Za-z0-9]+", s)}
    return [w for w in re.findall(r"[A-Za-z0-9]+", shown) if w.lower() not in known]


def _file(name: str, text: str) -> dict:
    return {"name": name, "mimeType": "text/csv", "buffer": text.encode()}


def test_error_messages_keep_their_spaces(browser, day_server):
    """Issue 15 "an error message loses its spaces": the replay form quoted a wrong first line with every
    space taken out ("timestamp,ax,ay..."). Kinds of error on one form, each shown text held word by word
    to what it quotes: a file the page reads, the server's parse error of an upload, the server's 422s (a bad
    serial; no GPS and no heading, which named the API field). Then the drive without GPS counts 0 fixes."""
    import json

    server = day_server
    j = Journey(browser, server, allow_status={422})
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(server.token)})")
    p = j.page
    p.goto(f"{server.base_url}/#/replays")
    p.wait_for_selector("#replay-imu")
    p.fill("#replay-lat_deg", "45.07")
    p.fill("#replay-lon_deg", "7.69")
    p.fill("#replay-static_s", "1")

    # The page's own check of the first line quotes it as written.
    line = "time stamp, ax, ay, az, gx, gy, gz"
    p.set_input_files("#replay-imu", _file("drive.csv", f"{line}\n0,0,0,-9.8,0,0,0\n"))
    p.click("[data-testid=upload-submit]")
    shown = p.locator("#replay-imu-error")
    shown.wait_for()
    assert f"\u201c{line}\u201d" in shown.inner_text()
    assert not _lost_spaces(shown.inner_text(), line, "The first line is expected t ax ay az gx gy gz Export it "
                                                      "with imulab capture")

    def server_says(content: str, unit: str = "") -> str:
        p.set_input_files("#replay-imu", _file("drive.csv", content))
        p.fill("#replay-unit", unit)
        with p.expect_response(lambda r: r.url.endswith("/api/replays/upload")) as answer:
            p.click("[data-testid=upload-submit]")
        assert answer.value.status == 422
        return answer.value.json()["detail"]

    # The server's parse error of the upload, echoing the bad value: under the file field, in words.
    detail = server_says("t,ax,ay,az,gx,gy,gz\n0,0,0,-9.8,0,0,0\n0.01,0,0,nine point eight,0,0,0\n")
    p.wait_for_function("() => document.getElementById('replay-imu-error').innerText.includes('nine point eight')")
    text = shown.inner_text()
    assert not _lost_spaces(text, detail[0]["msg"]), (text, detail)

    # A 422 of the form (a serial with a space): the error notice lists the field in words.
    rows = "t,ax,ay,az,gx,gy,gz\n" + "".join(f"{k / 50:.2f},0,0,-9.8,0,0,0\n" for k in range(100))
    detail = server_says(rows, unit="GX3 0042")
    notice = p.locator("[data-testid=upload-status] [data-testid=error]")
    notice.wait_for()
    text = notice.inner_text()
    assert "GX3 0042" in text
    wrapper = "Uploading the drive: Some input needs fixing Technical details " + " ".join(d["field"] for d in detail)
    assert not _lost_spaces(text, wrapper, *(d["msg"] for d in detail)), (text, detail)

    # No GPS log and no heading: the words go under the GPS field, without the API's field name.
    detail = server_says(rows)
    assert [d["field"] for d in detail] == ["nmea"] and "initial.yaw_deg" in detail[0]["msg"], detail
    nmea = p.locator("#replay-nmea-error")
    p.wait_for_function("() => document.getElementById('replay-nmea-error').innerText.includes('heading')")
    assert "yaw_deg" not in nmea.inner_text() and not _lost_spaces(nmea.inner_text(), detail[0]["msg"])
    j.check("replay form errors")

    # With the heading it replays; without GPS the page counts fixes, not filter updates.
    p.fill("#replay-yaw_deg", "30")
    p.fill("#replay-name", "Yard test without GPS")  # else the file's name, which the jargon watch takes for one
    with p.expect_response(lambda r: r.url.endswith("/api/replays/upload"), timeout=STEP_TIMEOUT_MS) as answer:
        p.click("[data-testid=upload-submit]")
    assert answer.value.status in (201, 202), answer.value.text()
    p.wait_for_function("() => /^#\\/replays\\/\\d+$/.test(location.hash)")
    p.wait_for_function("() => document.body.innerText.includes('fixes reached the filter')", timeout=STEP_TIMEOUT_MS)
    main = p.inner_text("main")
    assert "0 fixes reached the filter" in main and not re.search(r"[1-9]\d* GPS updates", main), main
    j.check("replay without GPS")
    j.ctx.close()


"""Records pages in headless Chromium: password sign-in, approval, admin, fleet, verify.

* A supervisor signs in with a password in the page (session cookie + CSRF
  header), annotates a draft created over REST, approves it by clicking, and
  sees the status turn "approved" with the verdict frozen at approval.
* An admin creates a user and an API token in the admin page; the token is
  shown once (gone after a reload) and works against the API.
* The fleet page of a model with 3 units (one calibrated 3 times) draws the
  spread figure (one trace per unit) and the unit's control chart with limits.
* The verify page says an exported file is intact, and a tampered copy is not.
"""

from __future__ import annotations

import json
import re
from datetime import timedelta

import httpx
import uuid

import numpy as np
import pytest

from imulab.app.lab.service import DEFAULT_RECALIBRATION_DAYS
from imulab.core import sim

from .test_browser import _watch

pytestmark = pytest.mark.e2e

FS, SECONDS = 100.0, 2.0
MODEL = "3DM-GX3-25"
SUP_USER, SUP_PASSWORD = "sam", "a long supervisor passphrase"
SHOTS = "/tmp/imulab-records-{}.png"
#: How long ago the approved draft is dated: more than the lab's default interval (365 days).
OVERDUE_AGE_DAYS = 400


def _token(url: str, role: str, name: str) -> str:
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker

    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            _, token = create_token(s, role=role, name=name)
            s.commit()
    finally:
        engine.dispose()
    return token


def _backdate(url: str, calibration_id: int, *, days: int) -> None:
    """Move a draft calibration's date ``days`` back (before its approval signs it), straight in the database."""
    import sqlalchemy as sa

    from imulab.app.calibrations.models import Calibration
    from imulab.app.db import make_engine, make_sessionmaker, utcnow

    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            s.execute(sa.update(Calibration).where(Calibration.id == calibration_id)
                      .values(created_at=utcnow() - timedelta(days=days)))
            s.commit()
    finally:
        engine.dispose()


def _admin_token(url: str) -> str:
    return _token(url, "admin", "e2e-admin")


def _calibrate(c, serial: str, seed: int) -> dict:
    caps = sim.six_face_captures(sim.ImuModel.gx3_25(seed), fs=FS, seconds=SECONDS, rng=np.random.default_rng(seed))
    r = c.post(f"/api/units/{serial}/accel-calibrations",
               json={"rate_hz": FS, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}})
    assert r.status_code == 201, r.text
    return r.json()


def _fleet(server) -> tuple[list[str], list[dict]]:
    """3 units of MODEL; the first calibrated 3 times (a control chart needs >= 3 points)."""
    serials = [f"FL-{i}-{uuid.uuid4().hex[:6]}" for i in range(3)]
    cals = []
    with server.client() as c:
        for i, serial in enumerate(serials):
            assert c.post("/api/units", json={"serial": serial, "model": MODEL}).status_code == 201
            for k in range(3 if i == 0 else 1):
                cals.append(_calibrate(c, serial, seed=100 + 10 * i + k))
    return serials, cals


def _new_page(browser, server, token: str | None = None):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    if token:
        ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(token)})")
    page = ctx.new_page()
    return ctx, page, _watch(page, server.base_url)


def test_supervisor_signs_in_with_a_password_and_approves(live_server, browser, fresh_database):
    admin = _admin_token(fresh_database)
    with live_server.client() as c:
        r = c.post("/api/users", headers=live_server.headers(admin),
                   json={"username": SUP_USER, "display_name": "Sam Supervisor", "role": "supervisor", "password": SUP_PASSWORD})
        assert r.status_code == 201, r.text
        serial = f"AP-{uuid.uuid4().hex[:6]}"
        assert c.post("/api/units", json={"serial": serial, "model": MODEL}).status_code == 201
        cal = _calibrate(c, serial, seed=7)
    assert cal["status"] == "draft"
    _backdate(fresh_database, cal["id"], days=OVERDUE_AGE_DAYS)  # calibrated long ago: overdue once approved

    ctx, page, seen = _new_page(browser, live_server)
    page.goto(f"{live_server.base_url}/#/calibrations/{cal['id']}")
    page.locator("#signin-username").wait_for(state="visible")
    # A wrong password is refused in plain words, and nothing is shown behind the box.
    page.fill("#signin-username", SUP_USER)
    page.fill("#signin-password", "not the password")
    page.click("#login-submit")
    page.wait_for_selector("#login-error:not([hidden])")
    assert "Wrong username or password" in page.inner_text("#login-error")
    assert page.locator("#view").is_hidden()

    page.fill("#signin-password", SUP_PASSWORD)
    page.keyboard.press("Enter")
    page.wait_for_selector('[data-testid="verdict-card"]')
    assert page.inner_text("#session-state") == f"Signed in as {SUP_USER} (supervisor)"
    # The cookie session keeps no token in local storage; the cookie is HttpOnly.
    assert page.evaluate("localStorage.getItem('imulab.token')") is None
    assert page.evaluate("document.cookie") == ""
    assert page.locator('[data-testid="status"]').inner_text() == "draft"
    verdict = page.locator('[data-testid="verdict"]').inner_text()
    assert verdict.startswith("Verdict: pass"), verdict  # no limits set: the checks decide
    assert "live" in page.locator('[data-testid="verdict-card"] h2').inner_text()

    # Annotate the draft (PATCH with the CSRF header), then approve by clicking.
    page.fill("#annotate-temperature_c", "22.5")
    page.fill("#annotate-equipment", "aluminium cube S/N 12; granite plate")
    page.click('[data-testid="annotate-save"]')
    page.wait_for_selector('[data-testid="annotate-saved"]')
    page.fill("#approve-comment", "six faces within spec")
    page.click('[data-testid="approve"]')
    page.wait_for_function("() => document.querySelector('[data-testid=\"status\"]')?.textContent === 'approved'")
    approval = page.locator('[data-testid="approval"]').inner_text()
    assert "Sam Supervisor (sam)" in approval and "supervisor" in approval and "six faces within spec" in approval
    assert "frozen" in page.locator('[data-testid="verdict-card"] h2').inner_text()
    assert page.locator('[data-testid="approve"]').count() == 0
    assert page.locator('[data-testid="annotate-form"]').count() == 0  # approved: immutable
    assert "22.5" in page.locator('[data-testid="annotations"]').inner_text()
    # With a cookie session the certificate is a plain link.
    assert page.get_attribute('[data-testid="certificate-html"]', "href").endswith(f"/certificate?format=html")
    page.screenshot(path=SHOTS.format("approved"), full_page=True)

    with live_server.client() as c:
        got = c.get(f"/api/calibrations/{cal['id']}").json()
        assert got["status"] == "approved" and got["approved_by"] == SUP_USER
        assert got["conditions"]["temperature_c"] == 22.5
        assert got["approval"]["comment"] == "six faces within spec"

    # The unit page lists the history per kind and the audit trail of both actions.
    page.click(f'a[href="#/units/{serial}"] >> nth=0')
    page.wait_for_selector('[data-testid="history-accel"]')
    assert "in force" in page.locator('[data-testid="history-accel"]').inner_text()
    audit = page.locator('[data-testid="audit-table"]').inner_text()
    assert "Calibration approve" in audit and "Calibration annotate" in audit and SUP_USER in audit
    page.screenshot(path=SHOTS.format("unit"), full_page=True)

    # Issue 15 due dates: calibrated more than the model's interval ago, the unit is listed as overdue, in words.
    page.goto(f"{live_server.base_url}/#/units")
    row = page.locator(f'[data-testid="due-table"] tr[data-serial="{serial}"]')
    row.wait_for()
    cells = row.locator("td").all_inner_texts()
    late = OVERDUE_AGE_DAYS - DEFAULT_RECALIBRATION_DAYS  # 35 days (36 once the clock has moved on)
    assert cells[1] == "Overdue" and re.search(rf"\((?:{late}|{late + 1}) days ago\)", cells[2]), cells

    # Signing out ends the session: the box comes back, a reload stays signed out.
    page.get_by_role("button", name="Sign out").click()
    page.locator("#signin-username").wait_for(state="visible")
    page.reload()
    page.locator("#signin-username").wait_for(state="visible")
    assert page.locator("#view").is_hidden()
    assert not seen["errors"] and not seen["external"], seen
    ctx.close()


def test_admin_users_tokens_fleet_and_verify(live_server, browser, fresh_database, tmp_path):
    admin = _admin_token(fresh_database)
    serials, cals = _fleet(live_server)

    ctx, page, seen = _new_page(browser, live_server, admin)
    page.goto(f"{live_server.base_url}/#/admin")
    page.wait_for_selector('[data-testid="users-table"], [data-testid="users"] .empty')
    assert "Admin" in page.locator("#nav").inner_text()

    # A user.
    page.fill("#user-username", "tina")
    page.fill("#user-display", "Tina Technician")
    page.select_option("#user-role", "technician")
    page.fill("#user-password", "correct horse battery")
    page.click('[data-testid="user-create"]')
    page.wait_for_selector('[data-testid="user-created"]')
    page.wait_for_selector('tr[data-user="tina"]')
    # Choosing another role changes nothing until it is confirmed.
    page.select_option("#role-tina", "supervisor")
    with httpx.Client(base_url=live_server.base_url, headers={"Authorization": f"Bearer {admin}"}) as c:
        tina = lambda: next(u for u in c.get("/api/users").json() if u["username"] == "tina")  # noqa: E731
        assert tina()["role"] == "technician"
        page.click('[data-testid="role-apply-tina"]')
        page.wait_for_selector('tr[data-user="tina"] [data-testid="role-apply-tina"][hidden]', state="attached")
        assert tina()["role"] == "supervisor"

    # A token, shown once.
    page.fill("#token-name", "rig 3 fixture")
    page.select_option("#token-role", "fixture")
    page.click('[data-testid="token-create"]')
    page.wait_for_selector('[data-testid="token-created"]')
    token = page.input_value('[data-testid="token-value"]')
    assert token
    page.wait_for_function("() => document.querySelector('[data-testid=\"tokens-table\"]')?.textContent.includes('rig 3 fixture')")
    page.screenshot(path=SHOTS.format("admin"), full_page=True)
    with live_server.client() as c:
        me = c.get("/api/session", headers=live_server.headers(token)).json()
        assert me["name"] == "rig 3 fixture" and me["role"] == "fixture"
        users = {u["username"]: u for u in c.get("/api/users", headers=live_server.headers(admin)).json()}
        assert users["tina"]["role"] == "supervisor" and users["tina"]["display_name"] == "Tina Technician"
    page.reload()
    page.wait_for_selector('[data-testid="tokens-table"]')
    assert token not in page.content()  # shown once: the list carries only the prefix

    # The fleet: 3 units on the "latest" basis (the calibrations are drafts).
    page.goto(f"{live_server.base_url}/#/fleet/{MODEL}")
    page.wait_for_selector('[data-testid="fleet-empty"]')  # nothing approved yet
    page.click('[data-testid="fleet-basis"] [data-value="latest"]')
    page.wait_for_selector('[data-testid="spread-figure"] .main-svg')
    page.wait_for_selector('[data-testid="control-chart"] .main-svg')
    names = page.evaluate("document.querySelector('[data-testid=\"spread-figure\"]').data.map((t) => t.name)")
    assert set(serials) <= set(names) and "fleet mean \u00b1 3 std" in names
    control = page.evaluate("(() => { const el = document.querySelector('[data-testid=\"control-chart\"]');"
                            " return {n: el.data[0].y.length, shapes: el.layout.shapes.length}; })()")
    assert control == {"n": 3, "shapes": 3}  # the 3-calibration unit, with UCL / centre / LCL
    assert "Centre" in page.inner_text('[data-testid="control-note"]')
    assert page.locator('[data-testid="fleet-table"] tbody tr').count() == 12  # 3 bias + 3 scale + 6 misalignment
    page.screenshot(path=SHOTS.format("fleet"), full_page=True)

    # Verify: the exported JSON is intact; one changed byte is not.
    with live_server.client() as c:
        r = c.get(f"/api/calibrations/{cals[0]['id']}/export?format=json")
        assert r.status_code == 200, r.text
    good = tmp_path / "cal.json"
    good.write_bytes(r.content)
    doc = json.loads(r.content)
    doc["unit"]["serial"] += "X"
    bad = tmp_path / "cal-tampered.json"
    bad.write_text(json.dumps(doc, indent=2))

    page.goto(f"{live_server.base_url}/#/verify")
    page.wait_for_selector('[data-testid="signing-key"]')
    page.set_input_files("#verify-file", str(good))
    page.click('[data-testid="verify-submit"]')
    page.wait_for_selector('[data-testid="verify-result"]')
    result = page.locator('[data-testid="verify-result"]')
    assert result.get_attribute("data-code") == "valid", result.inner_text()
    assert "Intact" in result.inner_text() and serials[0] in result.inner_text()
    # A draft: intact, but the page says it is not for a vehicle.
    assert result.get_attribute("data-standing") == "draft" and "draft" in result.inner_text()
    page.screenshot(path=SHOTS.format("verify-intact"), full_page=True)
    page.set_input_files("#verify-file", str(bad))
    page.click('[data-testid="verify-submit"]')
    page.wait_for_selector('[data-testid="verify-result"][data-code="tampered"]')
    assert "Tampered" in page.locator('[data-testid="verify-result"]').inner_text()
    page.screenshot(path=SHOTS.format("verify-tampered"), full_page=True)
    assert not seen["errors"] and not seen["external"], seen
    ctx.close()


def test_four_eyes_the_supervisor_who_recorded_it_does_not_approve_it(live_server, browser, fresh_database):
    """Issue 15 "the same person may run and approve a calibration": under the lab's four-eyes rule
    the supervisor who recorded a calibration reads, in place of the approve form, that another person
    approves it (the server refuses it too); a second supervisor approves it by clicking."""
    from tests.e2e.test_technician_day import Journey

    recorder, second = (_token(fresh_database, "supervisor", name) for name in ("Sid Recorder", "Sue Second"))
    serial = f"4E-{uuid.uuid4().hex[:6]}"
    with live_server.client() as c:  # the tests' servers start with it off (tests/conftest.py); the lab's admin sets it
        r = c.patch("/api/lab", json={"four_eyes": True}, headers=live_server.headers(_admin_token(fresh_database)))
        assert r.status_code == 200 and r.json()["four_eyes"] is True, r.text
    with httpx.Client(base_url=live_server.base_url, headers=live_server.headers(recorder), timeout=30) as c:
        assert c.post("/api/units", json={"serial": serial, "model": MODEL}).status_code == 201
        cal = _calibrate(c, serial, seed=8)
        assert cal["created_by"] == "Sid Recorder"
        assert c.post(f"/api/calibrations/{cal['id']}/approve", json={}).status_code == 403
    for token, name in ((recorder, "recorder"), (second, "second")):
        j = Journey(browser, live_server)
        j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(token)})")
        p = j.page
        p.goto(f"{live_server.base_url}/#/calibrations/{cal['id']}")
        p.wait_for_selector("[data-testid=approval-card]")
        if name == "recorder":
            p.wait_for_selector("[data-testid=four-eyes]")
            assert "another supervisor or admin" in p.inner_text("[data-testid=four-eyes]")
            assert p.locator("[data-testid=approve]").count() == 0
        else:
            assert p.locator("[data-testid=four-eyes]").count() == 0
            p.click("[data-testid=approve]")
            p.wait_for_selector("[data-testid=status]:has-text('approved')")
        j.check(f"calibration page ({name})")
        j.ctx.close()
    with live_server.client() as c:
        assert c.get(f"/api/calibrations/{cal['id']}").json()["approved_by"] == "Sue Second"

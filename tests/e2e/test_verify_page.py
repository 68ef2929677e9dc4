"""The Verify page and a superseded revision (issue 15: "`imulab verify` and the Verify page report ... a
superseded revision as intact and valid").

A technician downloads the export of a unit's approved calibration; later a newer revision is approved.
The old file, checked on the Verify page, is intact but superseded: the page says so in words and names
the revision in force, whose page is one click away and whose export is the one in force. (A draft export:
tests/e2e/test_records_pages.py; the verdicts of every format, and the CLI's exit codes: tests/app/test_exports.py.)
"""

from __future__ import annotations

import json

import pytest

from tests.e2e.test_records_pages import MODEL, _admin_token, _calibrate
from tests.e2e.test_technician_day import Journey

pytestmark = pytest.mark.e2e

SERIAL = "VER-SUP-1"


def _approved(c, admin: str, seed: int) -> dict:
    """A calibration recorded with the technician's token, approved by another person (four eyes)."""
    cal = _calibrate(c, SERIAL, seed)
    r = c.post(f"/api/calibrations/{cal['id']}/approve", headers={"Authorization": f"Bearer {admin}"}, json={})
    assert r.status_code == 200, r.text
    return r.json()


def _download_export(page, base_url: str, cal_id: int) -> str:
    page.goto(f"{base_url}/#/calibrations/{cal_id}")
    page.wait_for_selector("[data-testid=status]")
    page.select_option("#export-format", "json")
    with page.expect_download() as dl:
        page.click("[data-testid=export]")
    return dl.value.path()


def _verify(page, base_url: str, path: str):
    page.goto(f"{base_url}/#/verify")
    page.set_input_files("#verify-file", path)
    page.click("[data-testid=verify-submit]")
    result = page.locator("[data-testid=verify-result]")
    result.wait_for()
    return result


def test_an_old_export_is_intact_but_superseded(live_server, browser, fresh_database):
    admin = _admin_token(fresh_database)
    with live_server.client() as c:
        assert c.post("/api/units", json={"serial": SERIAL, "model": MODEL}).status_code == 201
        first = _approved(c, admin, seed=31)
    j = Journey(browser, live_server)
    j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(live_server.token)})")
    p = j.page
    old = _download_export(p, live_server.base_url, first["id"])
    with live_server.client() as c:
        second = _approved(c, admin, seed=32)  # revision 2: the first is superseded
    assert (first["revision"], second["revision"]) == (1, 2)

    result = _verify(p, live_server.base_url, old)
    assert result.get_attribute("data-code") == "valid" and result.get_attribute("data-standing") == "superseded"
    text = result.inner_text()
    assert "Intact, but superseded" in text and "use that one" in text, text
    assert "approved and in force" not in text.split("SUPERSEDED")[0], text  # never said of the old revision
    assert f"revision 2 (calibration #{second['id']}) is approved and in force" in text, text
    in_force = p.locator("[data-testid=in-force]")
    assert in_force.inner_text() == f"#{second['id']} (revision 2, approved)"
    j.check("verify page, superseded")

    # One click to the revision in force; its export is the one to use.
    in_force.click()
    p.wait_for_selector("[data-testid=status]:has-text('approved')")
    assert p.evaluate("location.hash") == f"#/calibrations/{second['id']}"
    current = _download_export(p, live_server.base_url, second["id"])
    result = _verify(p, live_server.base_url, current)
    assert result.get_attribute("data-standing") == "current" and "in force" in result.inner_text()
    j.check("verify page, in force")
    j.ctx.close()

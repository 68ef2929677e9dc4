"""A server restart in the middle of a guided procedure, as ``make run`` starts the server (issue 15).

``make run`` is ``imulab serve --simulate`` with no seed: a restart must bring back the same simulated
IMU, else the procedure in progress (started on that unit) could only be aborted. The technician's page
stays open while the server stops and starts again on the same database and address: it says it is
retrying, comes back at the same step, the Calibrate page lists the same IMU (same serial) and offers to
resume the procedure, which goes on capturing from that IMU and can be aborted from the page.
"""

from __future__ import annotations

import json
import re

import httpx
import pytest

from tests.conftest import empty_database
from tests.e2e.conftest import _free_port, migrated_with_token, running_server
from tests.e2e.test_procedures import STEP_TIMEOUT_MS, _next, _state
from tests.e2e.test_technician_day import Journey

pytestmark = [pytest.mark.e2e, pytest.mark.console_errors_expected]  # the outage's refused requests: see OUTAGE

#: What the page may report while no server answers (and no more): refused or cut connections, the live
#: socket's failed reconnects, a 503 of a server shutting down.
OUTAGE = re.compile(r"net::ERR_|WebSocket|HTTP 503")
#: Longest wait for the page to look again after the restart (its back-off reaches 15 s, constants.js BACKOFF).
BACK_MS = 60_000


def _imu_serial(server) -> str:
    with httpx.Client(base_url=server.base_url, headers=server.headers(), timeout=30) as api:
        return next(d for d in api.get("/api/devices").json() if d["kind"] == "imu")["serial"]


def _imu_option(page) -> str:
    """The IMU the Calibrate page offers, as the technician reads it (id, model, serial, simulated, status)."""
    page.wait_for_selector("[data-testid=start]:not([disabled])", timeout=STEP_TIMEOUT_MS)
    return page.locator("#proc-imu option:checked").inner_text()


def test_a_restart_brings_back_the_same_imu_and_the_procedure(browser, tmp_path):
    env = {"IMULAB_SIMULATE_SEED": ""}  # unset, as `make run` leaves it (empty counts as unset)
    port = _free_port()  # the page stays on one address across the restart
    runs = [tmp_path / "first", tmp_path / "second"]
    for d in runs:
        d.mkdir()
    with empty_database(tmp_path, "imulab_r", "run.db") as url:
        token = migrated_with_token(url, name="Rita Restart")
        with running_server(url, token, runs[0], simulate=True, env=env, port=port) as server:
            serial = _imu_serial(server)
            with server.client() as api:
                assert api.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201
            j = Journey(browser, server)
            j.ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {json.dumps(token)})")
            p = j.page
            p.goto(f"{server.base_url}/#/calibrate/{serial}")
            before = _imu_option(p)
            assert f"serial {serial}" in before and "simulated" in before, before
            p.locator("[data-kind=six-face]").click()
            p.fill("#proc-capture", "1")
            p.locator("details.proc-advanced summary").click()
            p.fill("#proc-settle", "0.25")
            p.click("[data-testid=start]")
            _state(p, "awaiting_operator")
            p.click("[data-testid=action-ready]")
            _state(p, "reviewing")
            proc_url = p.url
            j.check("step 1 captured, before the restart")
            outage_from = len(j.problems)
        # The server is gone; the page stays and says it is trying again.
        p.wait_for_selector("[data-testid=error]", timeout=BACK_MS)
        with running_server(url, token, runs[1], simulate=True, env=env, port=port) as server:
            assert _imu_serial(server) == serial  # the same simulated unit, not a new one
            p.wait_for_selector("[data-testid=error]", state="detached", timeout=BACK_MS)
            outage = j.problems[outage_from:]
            assert all(OUTAGE.search(m) for m in outage), "\n".join(outage)
            del j.problems[outage_from:]
            _state(p, "reviewing")
            assert p.url == proc_url and p.inner_text("[data-testid=step-count]") == "Step 1 of 6"
            j.check("the procedure page after the restart")

            # The Calibrate page: the same IMU, and the procedure in progress to resume.
            p.goto(f"{server.base_url}/#/calibrate")
            after = _imu_option(p)
            assert f"serial {serial}" in after, (before, after)
            proc_id = proc_url.rsplit("/", 1)[1]
            resume = p.locator(f"[data-testid=unfinished] a[data-procedure='{proc_id}']")
            assert "step 1 of 6" in p.inner_text("[data-testid=unfinished]")
            j.check("calibrate page after the restart")
            resume.click()
            _state(p, "reviewing")
            assert f"serial {serial}" in p.inner_text("main")
            _next(p, 1, 6)  # step 2 captured from the same IMU
            p.keyboard.press("Escape")
            p.locator("[data-testid=confirm-abort]").click()
            _state(p, "aborted")
            j.check("aborted after the restart")
            with server.client() as api:
                got = api.get(f"/api/procedures/{proc_id}").json()
            assert got["state"] == "aborted" and got["imu_serial"] == serial, got
            j.ctx.close()

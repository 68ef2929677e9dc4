"""SIGTERM to one ``imulab serve`` process (a real subprocess on a fresh SQLite file): the requests in flight
finish, a running job goes back to the queue and the next start runs it again, the process exits 0.

No timed asserts: every wait is bounded generously (``IMULAB_E2E_STARTUP_S``) and only fails when it runs out.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import uuid

import httpx
import numpy as np
import pytest
import sqlalchemy as sa

from imulab.core import sim
from tests.app.test_job_engine import WAIT_S, _wait

#: A stand-in for Chromium that takes its time (so a request is surely in flight when SIGTERM comes).
SLOW_PRINTER = """#!/bin/sh
sleep 4
for a in "$@"; do
  case "$a" in --print-to-pdf=*) printf '%%PDF-1.4 slow printer\\n' > "${a#--print-to-pdf=}";; esac
done
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``imulab serve`` on ``url`` (its log in ``log``), started and stopped by the test."""

    def __init__(self, url: str, tmp, name: str, **env: str):
        self.url, self.log = url, tmp / f"{name}.log"
        self.base = f"http://127.0.0.1:{_port()}"
        cmd = [sys.executable, "-m", "imulab.cli", "serve", "--port", self.base.rsplit(":", 1)[1], "--database", url]
        full_env = {**os.environ, "IMULAB_DEMOS": "0", "PYTHONUNBUFFERED": "1", **env}
        full_env.pop("IMULAB_DATABASE_URL", None)
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=full_env)
        _wait(self._up, f"{name} to answer", logs=[self.log])

    def _up(self) -> bool:
        assert self.proc.poll() is None, self.log.read_text(errors="replace")[-3000:]
        try:
            return httpx.get(f"{self.base}/api/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def terminate(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


@pytest.fixture()
def database(tmp_path):
    """(url, headers) of a fresh migrated SQLite file with a technician's token."""
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    url = f"sqlite:///{tmp_path / 'serve.db'}"
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="technician", name="shutdown-test")
        s.commit()
    eng.dispose()
    return url, {"Authorization": f"Bearer {token}"}


def _scalar(url: str, sql: str, **params):
    eng = sa.create_engine(url)
    try:
        with eng.connect() as c:
            return c.execute(sa.text(sql), params).first()
    finally:
        eng.dispose()


def test_sigterm_lets_the_request_in_flight_finish(database, tmp_path):
    url, headers = database
    printer = tmp_path / "slow-chromium"
    printer.write_text(SLOW_PRINTER)
    printer.chmod(0o755)
    server = Server(url, tmp_path, "serve", IMULAB_CHROMIUM=str(printer))
    try:
        serial = f"STOP-{uuid.uuid4().hex[:6]}"
        assert httpx.post(f"{server.base}/api/units", json={"serial": serial, "model": "3DM-GX3-25"},
                          headers=headers).status_code == 201
        caps = sim.six_face_captures(sim.ImuModel.gx3_25(2), fs=100.0, seconds=2.0, rng=np.random.default_rng(2))
        r = httpx.post(f"{server.base}/api/units/{serial}/accel-calibrations", headers=headers, timeout=WAIT_S,
                       json={"rate_hz": 100.0, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}})
        assert r.status_code == 201, r.text
        cid = r.json()["id"]
        answer = {}
        asking = threading.Thread(daemon=True, target=lambda: answer.update(r=httpx.get(
            f"{server.base}/api/calibrations/{cid}/certificate", params={"format": "pdf"}, headers=headers,
            timeout=3 * WAIT_S)))
        asking.start()
        # In flight: the PDF job is printing (the printer sleeps 4 s), the request waits for it.
        _wait(lambda: _scalar(url, "SELECT status FROM certificate_pdfs WHERE calibration_id = :c", c=cid)
              in (("running",),), "the print to start", logs=[server.log])
        assert "r" not in answer
        code = server.terminate()
    finally:
        if server.proc.poll() is None:
            server.proc.kill()
    asking.join(timeout=WAIT_S)
    assert code == 0, server.log.read_text(errors="replace")[-3000:]
    r = answer["r"]
    assert r.status_code == 200 and r.content == b"%PDF-1.4 slow printer\n", r.text[:300]


def test_sigterm_hands_the_running_job_back_and_the_next_start_runs_it(database, tmp_path):
    url, _ = database
    server = Server(url, tmp_path, "serve-1", IMULAB_DEMOS="1")  # the demo drives: replays run as jobs at start
    try:
        running = _wait(lambda: _scalar(url, "SELECT id, progress FROM replays WHERE status = 'running' "
                                             "AND progress > 0"), "a demo replay to be under way",
                        logs=[server.log])
        code = server.terminate()
    finally:
        if server.proc.poll() is None:
            server.proc.kill()
    assert code == 0, server.log.read_text(errors="replace")[-3000:]
    status, progress = _scalar(url, "SELECT status, progress FROM replays WHERE id = :i", i=running[0])
    if status == "done":
        pytest.skip("the job finished before the stop reached it (a fast machine): nothing to hand back")
    assert (status, progress) == ("queued", 0.0), server.log.read_text(errors="replace")[-3000:]
    log = server.log.read_text(errors="replace")
    assert "handed back to the queue" in log or "queued again, the next start runs it" in log, log[-3000:]
    assert _scalar(url, "SELECT count(*) FROM replays WHERE status = 'running'") == (0,)
    again = Server(url, tmp_path, "serve-2", IMULAB_DEMOS="0")  # the next start resumes it
    try:
        _wait(lambda: _scalar(url, "SELECT status FROM replays WHERE id = :i", i=running[0]) in (("running",), ("done",)),
              "the restarted server to take the job up again", logs=[again.log])
    finally:
        assert again.terminate() == 0, again.log.read_text(errors="replace")[-3000:]

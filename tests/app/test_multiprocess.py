"""Several processes on one PostgreSQL database: a station, two API servers, a job worker.

The kill test of issue 13 part 4: a guided six-face procedure is driven
through API process 1; in the middle of a capture process 1 is killed with
SIGKILL; the same procedure is carried on through API process 2 to the end.
Nothing is lost: every step has its capture, the live data and the progress
reach process 2 (they come from the station, through LISTEN/NOTIFY), and the
calibration is stored once (a retried accept stores nothing). On the way, a
second station asking for the station's devices is refused: one owner each.

PostgreSQL only (multi-process needs it; on SQLite ``serve --workers N`` is
refused, tested below). Tolerant of a loaded machine: every wait is a deadline
of ``IMULAB_E2E_STARTUP_S`` (default 120 s), never a timed assert.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import uuid

import httpx
import pytest

from tests.conftest import is_postgres
from tests.e2e.conftest import STARTUP_S, _free_port, _log_tail, migrated_with_token

pg_only = pytest.mark.skipif(not is_postgres(), reason="several processes need PostgreSQL (IMULAB_TEST_DATABASE)")


def _has_command(name: str) -> bool:
    from imulab.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return name in sub.choices


class Proc:
    """A child process with its log; ``kill()`` is SIGKILL, ``stop()`` SIGTERM then SIGKILL."""

    def __init__(self, name: str, args: list[str], workdir, env: dict):
        self.name = name
        self.log = workdir / f"{name}.log"
        with open(self.log, "wb") as out:
            self.p = subprocess.Popen([sys.executable, "-m", "imulab.cli", *args], stdout=out,
                                      stderr=subprocess.STDOUT, env=env, cwd=workdir)

    def tail(self) -> str:
        return f"--- {self.name} (exit {self.p.poll()}):\n{_log_tail(self.log)}"

    def kill(self):
        self.p.send_signal(signal.SIGKILL)
        self.p.wait(10)

    def stop(self):
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


def _wait(what: str, fn, procs, timeout: float = STARTUP_S, every: float = 0.1):
    deadline = time.monotonic() + timeout
    while True:
        try:
            out = fn()
        except httpx.TransportError:
            out = None
        if out:
            return out
        for p in procs:
            if p.p.poll() is not None and p.name != "api1":
                pytest.fail(f"{p.name} exited while waiting for {what}:\n{p.tail()}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {what} within {timeout:g} s:\n" + "\n".join(p.tail() for p in procs))
        time.sleep(every)


@contextlib.contextmanager
def workbench(url: str, workdir):
    """Station (simulated bench), worker (when the CLI has it), API 1 and API 2 in relay mode."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "IMULAB_DEMOS": "0", "IMULAB_SIMULATE_SEED": "7"}
    env.pop("IMULAB_DATABASE_URL", None)
    procs: list[Proc] = []
    try:
        procs.append(Proc("station", ["station", "--simulate", "--database", url, "--name", "kill-test"], workdir,
                          env))
        if _has_command("worker"):
            procs.append(Proc("worker", ["worker", "--database", url], workdir, env))
        ports = [_free_port(), _free_port()]
        for i, port in enumerate(ports, 1):
            procs.append(Proc(f"api{i}", ["serve", "--relay", "--host", "127.0.0.1", "--port", str(port),
                                          "--database", url], workdir, env))
        bases = [f"http://127.0.0.1:{p}" for p in ports]
        for base in bases:  # four processes start at once on a loaded 2-core box: twice one's allowance
            _wait(f"{base}/api/ready", lambda b=base: httpx.get(f"{b}/api/ready", timeout=5).status_code == 200,
                  procs, timeout=2 * STARTUP_S)
        yield bases, procs
    finally:
        for p in reversed(procs):
            p.stop()


@pg_only
def test_kill_one_api_process_mid_procedure(fresh_database, tmp_path):
    token = migrated_with_token(fresh_database, "kill-test")
    headers = {"Authorization": f"Bearer {token}"}
    with workbench(fresh_database, tmp_path) as (bases, procs):
        api1 = httpx.Client(base_url=bases[0], headers=headers, timeout=30)
        api2 = httpx.Client(base_url=bases[1], headers=headers, timeout=30)
        # Both see the station's devices. The GX3 (200 Hz, the recording below), not the simulated vehicle's
        # IMU (100 Hz), which may stream first.
        imu = _wait("the station's IMU", lambda: next((d for d in api2.get("/api/devices").json()
                                                       if d["kind"] == "imu" and d["model"] == "3DM-GX3-25"
                                                       and d["status"] == "streaming"), None), procs)
        # Each device has one owner: a second station asking for the same ids is refused, naming the owner.
        env = {**os.environ, "IMULAB_SIMULATE_SEED": "7"}
        second = subprocess.run([sys.executable, "-m", "imulab.cli", "station", "--simulate", "--database",
                                 fresh_database, "--name", "bench-b"], capture_output=True, text=True, env=env,
                                timeout=STARTUP_S, cwd=tmp_path)
        assert second.returncode == 2, second.stderr
        assert "owned by station kill-test" in second.stderr
        assert {d["station"] for d in api1.get("/api/devices").json()} == {"kill-test"}

        serial = f"KILL-{uuid.uuid4().hex[:6]}"
        assert api1.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).status_code == 201
        r = api1.post(f"/api/units/{serial}/procedures", json={"kind": "six-face", "imu": imu["id"], "capture_s": 1.0})
        assert r.status_code == 201, r.text
        pid = r.json()["id"]

        def drive(client, until):
            """Press ready whenever the procedure waits for the operator, until ``until(procedure)``."""
            def step():
                p = client.get(f"/api/procedures/{pid}").json()
                if until(p):
                    return p
                if p["state"] in ("awaiting_operator", "reviewing"):
                    assert "ready" in p["actions"], p
                    r = client.post(f"/api/procedures/{pid}/actions", json={"action": "ready"})
                    assert r.status_code == 200, r.text
                return None
            return _wait(f"procedure {pid} to get on", step, procs, every=0.05)

        # Through process 1, into the capture of step 3.
        p = drive(api1, lambda p: p["state"] == "capturing" and p["step"]["index"] == 2)
        procs[[x.name for x in procs].index("api1")].kill()
        with pytest.raises(httpx.TransportError):
            api1.get("/api/health")
        # Process 2 answers for it at once, with the station's live progress.
        p = _wait("live progress through process 2",
                  lambda: (lambda q: q if q.get("live") is not None else None)(api2.get(f"/api/procedures/{pid}").json()),
                  procs)
        assert p["step"]["index"] >= 2
        # The long poll of process 2 wakes on the station's changes.
        known = f"{p['state']}:{p['step']['index']}:{p['step']['attempt']}"
        r = api2.get(f"/api/procedures/{pid}", params={"known": known, "wait_s": 5})
        assert r.status_code == 200
        # Carry on through process 2 to the result.
        p = drive(api2, lambda p: p["state"] == "awaiting_acceptance")
        assert [s["status"] for s in p["steps"]] == ["accepted"] * 6, p["steps"]
        r = api2.post(f"/api/procedures/{pid}/actions", json={"action": "accept"})
        assert r.status_code == 200, r.text
        done = r.json()
        assert done["state"] == "done" and done["calibration_id"]
        # A retry of the accept (as after a lost answer) stores nothing more.
        r = api2.post(f"/api/procedures/{pid}/actions", json={"action": "accept"})
        assert r.status_code == 409
        cals = api2.get(f"/api/units/{serial}/calibrations").json()
        assert [c["id"] for c in cals] == [done["calibration_id"]]
        events = api2.get(f"/api/procedures/{pid}/events").json()
        captured = [e for e in events if e["action"] == "captured"]
        assert sorted({e["step_index"] for e in captured}) == list(range(6))
        assert sum(e["to_state"] == "done" for e in events) == 1
        # The station still streams to the surviving process.
        assert any(d["id"] == imu["id"] and d["status"] == "streaming" for d in api2.get("/api/devices").json())
        # Recordings run on the station too: one to its end, one stopped through the API process.
        r = api2.post(f"/api/units/{serial}/recordings", json={"device": imu["id"], "seconds": 1.0})
        assert r.status_code == 201, r.text
        rec = _wait("the recording's end", lambda: (lambda q: q if q["status"] != "recording" else None)(
            api2.get(f"/api/recordings/{r.json()['id']}").json()), procs)
        assert rec["status"] == "complete" and rec["samples"] == rec["target_samples"] == 200, rec
        r = api2.post(f"/api/units/{serial}/recordings", json={"device": imu["id"], "seconds": 600.0})
        assert r.status_code == 201, r.text
        _wait("a committed chunk", lambda: api2.get(f"/api/recordings/{r.json()['id']}").json()["chunks"] >= 1, procs)
        stopped = api2.post(f"/api/recordings/{r.json()['id']}/stop")
        assert stopped.status_code == 200, stopped.text
        assert stopped.json()["status"] == "complete" and stopped.json()["samples"] > 0, stopped.json()


def test_workers_refused_on_sqlite(tmp_path):
    r = subprocess.run([sys.executable, "-m", "imulab.cli", "serve", "--workers", "2", "--database",
                        f"sqlite:///{tmp_path / 'x.db'}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "--workers 2 needs PostgreSQL" in r.stderr and "SQLite" in r.stderr
    assert not (tmp_path / "x.db").exists()  # refused before anything was created

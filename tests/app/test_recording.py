"""Recording a connected IMU into the database in committed chunks; faults; a real crash.

These tests need real commits from the recorder's thread, so they run on a
database of their own (SQLite file or a new PostgreSQL database, per
IMULAB_TEST_DATABASE), migrated by the migrations, not on the rolled-back
connection of the other app tests. The IMU is a simulator on a pty read by the
real driver.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid

import httpx
import numpy as np
import pytest
import sqlalchemy as sa

from imulab.app.db import make_engine, make_sessionmaker, upgrade
from tests.conftest import empty_database
from tests.e2e.conftest import STARTUP_S

FS = 200.0
#: Liveness bound of every wait below (a condition, not a speed: the wait ends as soon as it holds).
WAIT_S = 20.0


@pytest.fixture(scope="module")
def rec_db(tmp_path_factory):
    with empty_database(tmp_path_factory.mktemp("recdb"), "imulab_rec", "recordings.db") as url:
        upgrade(url)
        yield url


@pytest.fixture(scope="module")
def rec_engine(rec_db):
    eng = make_engine(rec_db)
    yield eng
    eng.dispose()


@pytest.fixture(scope="module")
def rec_tokens(rec_engine) -> dict:
    from imulab.app.auth.service import create_token

    out = {}
    with make_sessionmaker(rec_engine)() as s:
        for role in ("fixture", "technician", "supervisor", "admin"):
            _, out[role] = create_token(s, role=role, name=f"rec-{role}")
        s.commit()
    return out


@pytest.fixture()
def hdr(rec_tokens):
    return lambda role="fixture": {"Authorization": f"Bearer {rec_tokens[role]}"}


@pytest.fixture()
def bench(rec_db, tmp_path):
    """(client, app, ids): the app on the recordings database with a simulated IMU, table and GPS."""
    from fastapi.testclient import TestClient

    from imulab.app.config import Settings
    from imulab.app.main import create_app

    app = create_app(Settings(database_url=rec_db, jobs_mode="inline"))
    app.state.devices.reconnect_s = 0.1
    with TestClient(app) as c:
        devs = app.state.devices.connect_simulated(seed=5, link_dir=str(tmp_path), gps=False)
        yield c, app, {d["kind"]: d["id"] for d in devs}


@pytest.fixture()
def serial(bench, hdr):
    c, _, _ = bench
    s = f"REC-{uuid.uuid4().hex[:8]}"
    assert c.post("/api/units", json={"serial": s, "model": "3DM-GX3-25"}, headers=hdr()).status_code == 201
    return s


def _wait(c, rid, hdr, pred, what):
    end = time.monotonic() + WAIT_S
    while True:
        r = c.get(f"/api/recordings/{rid}", headers=hdr())
        assert r.status_code == 200, r.text
        rec = r.json()
        if pred(rec):
            return rec
        assert time.monotonic() < end, f"recording {rid} never {what}: {rec}"
        time.sleep(0.05)


def _csv(c, rid, hdr) -> np.ndarray:
    r = c.get(f"/api/recordings/{rid}/data", headers=hdr())
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    text = r.text
    assert text.splitlines()[0] == "t,ax,ay,az,gx,gy,gz"
    return np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)


def _chunk_rows(engine, rid) -> list:
    with engine.connect() as conn:
        return list(conn.execute(sa.text(
            "SELECT seq, n_samples, t_first, t_last FROM recording_chunks WHERE recording_id = :r ORDER BY seq"),
            {"r": rid}))


def _assert_contiguous(data: np.ndarray):
    """t from 0 in steps of one 200 Hz period: the 62.5 kHz timer gives 312 or 313 ticks (+-16 us)."""
    assert data[0, 0] == 0.0
    np.testing.assert_allclose(np.diff(data[:, 0]), 1.0 / FS, atol=1.5 / 62500)


# ------------------------------------------------------------------ the normal path
def test_record_complete_data_and_capture_for_noise(bench, hdr, serial, rec_engine):
    c, app, ids = bench
    sim = app.state.devices.simulator(ids["imu"])
    r = c.post(f"/api/units/{serial}/recordings", json={"device": ids["imu"], "seconds": 2.5, "label": "static -z"},
               headers=hdr("fixture"))
    assert r.status_code == 201, r.text
    rec = r.json()
    assert rec["status"] == "recording" and rec["target_samples"] == 500 and rec["rate_hz"] == FS
    assert rec["device_serial"] == sim.serial and rec["device_info"]["truth"]["accel"]["bias"]
    r = c.post(f"/api/recordings/{rec['id']}/capture", headers=hdr())
    assert r.status_code == 409 and "still recording" in r.json()["detail"]
    rec = _wait(c, rec["id"], hdr, lambda x: x["status"] != "recording", "finished")
    assert rec["status"] == "complete" and "requested 500 samples" in rec["end_reason"]
    assert rec["samples"] == 500 and rec["missing"] == 0 and rec["gaps"] == 0 and rec["buffered"] == 0
    # Committed about once a second: 2.5 s of data in 3 (or 4, by phase) chunks, contiguous.
    chunks = _chunk_rows(rec_engine, rec["id"])
    assert rec["chunks"] == len(chunks) and 3 <= len(chunks) <= 4
    assert [ch.seq for ch in chunks] == list(range(len(chunks))) and sum(ch.n_samples for ch in chunks) == 500
    data = _csv(c, rec["id"], hdr)
    assert data.shape == (500, 7)
    _assert_contiguous(data)
    r = c.get(f"/api/recordings/{rec['id']}/data?format=json", headers=hdr("technician"))
    body = r.json()
    assert body["columns"] == ["t", "ax", "ay", "az", "gx", "gy", "gz"] and body["status"] == "complete"
    # CSV prints %.9g (exact for the unit's float32 data); JSON keeps the float64 values.
    np.testing.assert_allclose(np.array(body["samples"]), data, rtol=1e-8, atol=1e-9)
    # The samples are the unit's output: level, z down. Tolerance: 6 sigma of the mean of
    # 500 records (white noise at the output, decimation 5: white * sqrt(1000 / (500 * 5)))
    # plus the unit's bias instability (its Gauss-Markov sigma: a constant over 2.5 s).
    exp = sim.expected_output()
    for cols, key, sensor in ((slice(1, 4), "accel", sim.model.accel), (slice(4, 7), "gyro", sim.model.gyro)):
        sigma = np.sqrt(np.asarray(sensor.white) ** 2 * 1000.0 / (500 * 5) + np.asarray(sensor.bias_instability) ** 2)
        np.testing.assert_allclose(data[:, cols].mean(0), exp[key], atol=float(np.max(6 * sigma)))
    # A 6-channel capture of it feeds the noise analysis.
    r = c.post(f"/api/recordings/{rec['id']}/capture", headers=hdr())
    assert r.status_code == 201, r.text
    cap = r.json()
    assert cap["n_samples"] == 500 and cap["n_channels"] == 6 and cap["units"] == "m/s^2|rad/s"
    again = c.post(f"/api/recordings/{rec['id']}/capture", headers=hdr())
    assert again.status_code == 200 and again.json()["capture_id"] == cap["capture_id"]
    assert c.get(f"/api/recordings/{rec['id']}", headers=hdr()).json()["capture_id"] == cap["capture_id"]
    r = c.post(f"/api/units/{serial}/noise-analyses", json={"capture_id": cap["capture_id"]}, headers=hdr())
    assert r.status_code == 201, r.text
    assert r.json()["n_samples"] == 500 and r.json()["rate_hz"] == FS
    # Or straight from the recording (issue 5: a static log into a noise analysis).
    r = c.post(f"/api/units/{serial}/noise-analyses", json={"recording_id": rec["id"]}, headers=hdr())
    assert r.status_code == 201, r.text
    assert r.json()["capture_id"] == cap["capture_id"] and "gyro" in r.json()
    listed = c.get(f"/api/units/{serial}/recordings", headers=hdr()).json()
    assert [x["id"] for x in listed] == [rec["id"]]


def test_stop_keeps_what_was_recorded(bench, hdr, serial):
    c, _, ids = bench
    rec = c.post(f"/api/units/{serial}/recordings", json={"device": ids["imu"], "seconds": 60}, headers=hdr()).json()
    _wait(c, rec["id"], hdr, lambda x: x["chunks"] >= 1, "committed a chunk")
    r = c.post(f"/api/recordings/{rec['id']}/stop", headers=hdr("technician"))
    assert r.status_code == 200, r.text
    rec = r.json()
    assert rec["status"] == "complete" and rec["end_reason"].startswith("stopped by rec-technician")
    assert 0 < rec["samples"] < rec["target_samples"] and rec["buffered"] == 0
    data = _csv(c, rec["id"], hdr)
    assert len(data) == rec["samples"]
    _assert_contiguous(data)
    r = c.post(f"/api/recordings/{rec['id']}/stop", headers=hdr())
    assert r.status_code == 409 and "complete already" in r.json()["detail"]


def test_bad_requests(bench, hdr, serial):
    c, app, ids = bench
    url = f"/api/units/{serial}/recordings"
    r = c.post(url, json={"device": "imu-77", "seconds": 1}, headers=hdr())
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "device" and ids["imu"] in r.text
    r = c.post(url, json={"device": ids["rate-table"], "seconds": 1}, headers=hdr())
    assert r.status_code == 422 and "rate-table" in r.json()["detail"][0]["msg"]
    r = c.post(url, json={"device": ids["imu"], "seconds": 0}, headers=hdr())
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "seconds"
    r = c.post("/api/units/NOPE/recordings", json={"device": ids["imu"], "seconds": 1}, headers=hdr())
    assert r.status_code == 404
    assert c.get("/api/recordings/999999", headers=hdr()).status_code == 404
    assert c.post(url, json={"device": ids["imu"], "seconds": 1}).status_code == 401
    sim = app.state.devices.simulator(ids["imu"])
    sim.unplug()
    assert app.state.devices.wait_status(ids["imu"], ("disconnected",), 3.0) == "disconnected"
    r = c.post(url, json={"device": ids["imu"], "seconds": 1}, headers=hdr())
    assert r.status_code == 409 and "disconnected" in r.json()["detail"] and "cable" in r.json()["detail"]


# ------------------------------------------------------------------ faults
def test_unplugged_mid_recording_is_interrupted_and_keeps_its_chunks(bench, hdr, serial, rec_engine, rec_tokens):
    c, app, ids = bench
    dm = app.state.devices
    sim = dm.simulator(ids["imu"])
    rec = c.post(f"/api/units/{serial}/recordings", json={"device": ids["imu"], "seconds": 30}, headers=hdr()).json()
    with c.websocket_connect(f"/api/devices/{ids['imu']}/live",
                                headers={"Authorization": f"Bearer {rec_tokens['fixture']}"}) as ws:
        assert ws.receive_json()["type"] == "hello"
        before = _wait(c, rec["id"], hdr, lambda x: x["chunks"] >= 2, "committed two chunks")
        sim.unplug()  # the cable is pulled mid-recording
        for _ in range(400):
            m = ws.receive_json()
            if m["type"] == "status" and m["status"] == "disconnected":
                break
        else:
            raise AssertionError("the WebSocket never said 'disconnected'")
        assert m["device"]["status"] == "disconnected" and m["message"]
    rec = _wait(c, rec["id"], hdr, lambda x: x["status"] != "recording", "ended")
    assert rec["status"] == "interrupted" and "went disconnected" in rec["end_reason"]
    assert rec["chunks"] >= before["chunks"] and rec["samples"] >= before["samples"] > 0
    chunks = _chunk_rows(rec_engine, rec["id"])
    assert len(chunks) == rec["chunks"] and sum(ch.n_samples for ch in chunks) == rec["samples"]
    data = _csv(c, rec["id"], hdr)
    assert len(data) == rec["samples"]
    _assert_contiguous(data)  # one unbroken record up to the unplug
    # Plugged back: the device streams again, the interrupted recording takes nothing more.
    sim.replug()
    assert dm.wait_status(ids["imu"], ("streaming",), 5.0) == "streaming"
    time.sleep(1.2)  # longer than a chunk period: a recorder still running would have committed
    after = c.get(f"/api/recordings/{rec['id']}", headers=hdr()).json()
    assert (after["status"], after["samples"], after["chunks"]) == ("interrupted", rec["samples"], rec["chunks"])
    # An interrupted record still makes a capture (what it holds is contiguous).
    r = c.post(f"/api/recordings/{rec['id']}/capture", headers=hdr())
    assert r.status_code == 201 and r.json()["n_samples"] == rec["samples"] and r.json()["status"] == "interrupted"


def test_device_removed_mid_recording(bench, hdr, serial):
    c, _, ids = bench
    rec = c.post(f"/api/units/{serial}/recordings", json={"device": ids["imu"], "seconds": 30}, headers=hdr()).json()
    _wait(c, rec["id"], hdr, lambda x: x["chunks"] >= 1, "committed a chunk")
    assert c.delete(f"/api/devices/{ids['imu']}", headers=hdr("technician")).status_code == 204
    rec = _wait(c, rec["id"], hdr, lambda x: x["status"] != "recording", "ended")
    assert rec["status"] == "interrupted" and "went stopped" in rec["end_reason"] and rec["samples"] > 0
    assert len(_csv(c, rec["id"], hdr)) == rec["samples"]


def test_server_shutdown_interrupts_and_flushes(rec_db, hdr, tmp_path, rec_engine):
    from fastapi.testclient import TestClient

    from imulab.app.config import Settings
    from imulab.app.main import create_app

    app = create_app(Settings(database_url=rec_db, jobs_mode="inline"))
    with TestClient(app) as c:
        imu = app.state.devices.connect_simulated(seed=6, link_dir=str(tmp_path), gps=False, table=False)[0]["id"]
        s = f"REC-{uuid.uuid4().hex[:8]}"
        c.post("/api/units", json={"serial": s, "model": "3DM-GX3-25"}, headers=hdr())
        rid = c.post(f"/api/units/{s}/recordings", json={"device": imu, "seconds": 30}, headers=hdr()).json()["id"]
        time.sleep(0.5)  # samples in memory, maybe no chunk yet
    with make_sessionmaker(rec_engine)() as ses:
        row = ses.execute(sa.text("SELECT status, n_samples, n_chunks, end_reason FROM recordings WHERE id = :i"),
                          {"i": rid}).one()
    assert row.status == "interrupted" and "server stopped" in row.end_reason
    assert row.n_samples > 0 and row.n_chunks >= 1  # the last samples were written on the way down
    assert sum(ch.n_samples for ch in _chunk_rows(rec_engine, rid)) == row.n_samples


# ------------------------------------------------------------------ a real crash
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(url: str, tmp_path, log_name: str):
    port = _free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "IMULAB_SIMULATE_SEED": "9", "TMPDIR": str(tmp_path)}
    env.pop("IMULAB_DATABASE_URL", None)
    out = open(tmp_path / log_name, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "imulab.cli", "serve", "--simulate", "--host", "127.0.0.1",
                             "--port", str(port), "--database", url], stdout=out, stderr=subprocess.STDOUT,
                            env=env, cwd=tmp_path)
    out.close()
    base = f"http://127.0.0.1:{port}"
    end = time.monotonic() + STARTUP_S  # the imports alone took > 60 s at load 22 on 2 cores (5 s quiet)
    while True:
        assert proc.poll() is None, (tmp_path / log_name).read_text()[-3000:]
        try:
            if httpx.get(f"{base}/api/health", timeout=1.0).status_code == 200:
                return proc, base
        except httpx.TransportError:
            pass
        assert time.monotonic() < end, (tmp_path / log_name).read_text()[-3000:]
        time.sleep(0.1)


def test_sigkill_mid_recording_keeps_committed_chunks_and_marks_interrupted(rec_db, rec_tokens, rec_engine, tmp_path):
    h = {"Authorization": f"Bearer {rec_tokens['fixture']}"}
    proc, base = _serve(rec_db, tmp_path, "server-1.log")
    try:
        with httpx.Client(base_url=base, headers=h, timeout=30) as c:
            imu = [d for d in c.get("/api/devices").json() if d["kind"] == "imu"][0]
            assert imu["simulated"] and imu["status"] == "streaming"
            s = f"CRASH-{uuid.uuid4().hex[:6]}"
            assert c.post("/api/units", json={"serial": s, "model": "3DM-GX3-25"}).status_code == 201
            r = c.post(f"/api/units/{s}/recordings", json={"device": imu["id"], "seconds": 120, "label": "crash"})
            assert r.status_code == 201, r.text
            rid = r.json()["id"]
            end = time.monotonic() + WAIT_S
            while (seen := c.get(f"/api/recordings/{rid}").json())["chunks"] < 2:
                assert time.monotonic() < end, seen
                time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)  # no shutdown, no flush: the process is gone
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    # What the killed server left: still "recording", with the chunks it had committed.
    with rec_engine.connect() as conn:
        row = conn.execute(sa.text("SELECT status, n_chunks, n_samples FROM recordings WHERE id = :i"),
                           {"i": rid}).one()
    chunks = _chunk_rows(rec_engine, rid)
    assert row.status == "recording"
    assert len(chunks) == row.n_chunks >= seen["chunks"] >= 2  # every chunk acknowledged before the kill
    assert sum(ch.n_samples for ch in chunks) == row.n_samples
    # The next start marks it interrupted; its data are the committed chunks, whole.
    proc, base = _serve(rec_db, tmp_path, "server-2.log")
    try:
        with httpx.Client(base_url=base, headers=h, timeout=30) as c:
            rec = c.get(f"/api/recordings/{rid}").json()
            assert rec["status"] == "interrupted" and "server stopped while recording" in rec["end_reason"]
            assert f"{row.n_chunks} committed chunks" in rec["end_reason"]
            assert (rec["chunks"], rec["samples"]) == (row.n_chunks, row.n_samples)
            r = c.get(f"/api/recordings/{rid}/data")
            data = np.loadtxt(io.StringIO(r.text), delimiter=",", skiprows=1, ndmin=2)
            assert data.shape == (row.n_samples, 7)
            _assert_contiguous(data)
            json.dumps(rec)
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


# ------------------------------------------------------------------ the group commit
class _Block:
    """What the recorder reads of a SampleBlock: n samples from t0 at FS, no gaps."""

    def __init__(self, t0: float, n: int):
        self._s = np.column_stack([t0 + np.arange(n) / FS, np.full((n, 6), 0.5)])
        self.gaps, self.restarts, self.discarded_bytes = [], [], 0

    def __len__(self):
        return len(self._s)

    def samples(self):
        return self._s


class _Devices:
    """A DeviceManager as the recorder uses it: a queue subscription per device, no status."""

    def stream(self, device_id):
        return None

    def subscribe_queue(self, device_id):
        import queue
        from types import SimpleNamespace

        return SimpleNamespace(queue=queue.Queue(), close=lambda: None)

    def add_status_listener(self, fn):
        from types import SimpleNamespace

        return SimpleNamespace(close=lambda: None)


def _group_workers(rec_engine, n: int, blocks: int):
    """``n`` recording rows and their (unstarted) workers, each holding ``blocks`` blocks of 20 samples."""
    from imulab.app.recordings import recorder, repository
    from imulab.app.units.models import Unit

    factory = make_sessionmaker(rec_engine)
    with factory() as s:
        unit = Unit(serial=f"GRP-{uuid.uuid4().hex[:8]}", model="3DM-GX3-25")
        s.add(unit)
        s.flush()
        rids = [repository.add(s, unit_id=unit.id, device_id=f"imu-{i}", device_model="3DM-GX3-25", label="g",
                               rate_hz=FS, seconds=10.0, target_samples=2000, status="recording", n_samples=0,
                               n_chunks=0, gaps=0, missing=0, discarded_bytes=0, created_by="test").id
                for i in range(n)]
        s.commit()
    rec = recorder.Recorder(factory, _Devices(), chunk_s=1.0)
    workers = [recorder.RecordingWorker(rec, rid, f"imu-{i}", 2000) for i, rid in enumerate(rids)]
    for w in workers:
        for b in range(blocks):
            w.sub.queue.put(_Block(100.0 + 0.1 * b, 20))
        w._drain(w.sub.queue)
    return rec, workers


def _commit_group(rec, workers) -> list[bool]:
    import threading

    batch = [[w, None, False, threading.Event()] for w in workers]
    rec.group._write(batch)
    return [req[2] for req in batch]


def test_group_commit_writes_every_recording_in_one_transaction(rec_engine):
    rec, workers = _group_workers(rec_engine, 3, blocks=5)
    assert _commit_group(rec, workers) == [True, True, True]
    with rec_engine.connect() as conn:
        rows = list(conn.execute(sa.text(
            "SELECT recording_id, seq, n_samples, t_first, t_last, created_at FROM recording_chunks "
            "WHERE recording_id IN :ids ORDER BY recording_id").bindparams(sa.bindparam("ids", expanding=True)),
            {"ids": [w.recording_id for w in workers]}))
        recs = list(conn.execute(sa.text(
            "SELECT n_chunks, n_samples, t0 FROM recordings WHERE id IN :ids ORDER BY id")
            .bindparams(sa.bindparam("ids", expanding=True)), {"ids": [w.recording_id for w in workers]}))
    # Each recording's 5 blocks are one chunk of 100 samples from its t0, all stamped by one transaction.
    assert [(r.seq, r.n_samples, r.t_first) for r in rows] == [(0, 100, 0.0)] * 3
    assert all(r.t_last == pytest.approx(0.4 + 19 / FS, abs=1e-9) for r in rows)
    assert len({r.created_at for r in rows}) == 1
    assert [(r.n_chunks, r.n_samples, r.t0) for r in recs] == [(1, 100, 100.0)] * 3
    assert [(w.n_chunks, w.buffered) for w in workers] == [(1, 0)] * 3


def test_group_commit_a_failing_recording_does_not_hold_back_the_others(rec_engine):
    rec, workers = _group_workers(rec_engine, 3, blocks=5)
    with rec_engine.begin() as conn:  # its row is gone: its chunk's INSERT breaks the foreign key
        conn.execute(sa.text("DELETE FROM recordings WHERE id = :i"), {"i": workers[1].recording_id})
    assert _commit_group(rec, workers) == [True, False, True]
    assert [(w.n_chunks, w.buffered) for w in workers] == [(1, 0), (0, 100), (1, 0)]  # the failing one keeps its
    assert [len(_chunk_rows(rec_engine, w.recording_id)) for w in workers] == [1, 0, 1]
    for w in workers:  # the next flush: the healthy ones take more, the failing one retries what it holds
        w.sub.queue.put(_Block(100.5, 20))
        w._drain(w.sub.queue)
    assert _commit_group(rec, workers) == [True, False, True]
    assert [(w.n_chunks, w.buffered) for w in workers] == [(2, 0), (0, 120), (2, 0)]
    assert [sum(c.n_samples for c in _chunk_rows(rec_engine, w.recording_id)) for w in workers] == [120, 0, 120]

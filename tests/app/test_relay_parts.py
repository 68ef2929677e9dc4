"""The parts of multi-process mode that run in one process: wire format, bus, readiness, request ids."""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest

from tests.conftest import is_postgres, wait_until_warm


def _block(n=200, seed=3):
    from imulab.devices import gx3

    rng = np.random.default_rng(seed)
    return gx3.SampleBlock(seq=1000, t=np.arange(n) / 200.0, accel=rng.normal(size=(n, 3)),
                           gyro=rng.normal(size=(n, 3)), timer=np.arange(n, dtype=np.uint32) * 310,
                           ticks=np.arange(n, dtype=np.int64), gaps=(gx3.Gap(5, 2, 0.02, 0.035),
                                                                     gx3.Gap(150, 1, 0.7, 0.71)),
                           restarts=(90,), discarded_bytes=7, host_time=123.5)


def test_block_travels_exactly_and_below_the_notify_limit():
    from imulab.app.devices import wire
    from imulab.app.pubsub import MAX_PAYLOAD

    import orjson

    b = _block()
    msgs = wire.block_messages("imu-1", b)
    assert len(msgs) == 3  # 200 samples in pieces of 80
    assert all(len(orjson.dumps(m)) < MAX_PAYLOAD for m in msgs)
    back = [wire.block_from_message(orjson.loads(orjson.dumps(m))) for m in msgs]
    np.testing.assert_array_equal(np.concatenate([x.t for x in back]), b.t)
    np.testing.assert_array_equal(np.concatenate([x.accel for x in back]), b.accel)
    np.testing.assert_array_equal(np.concatenate([x.gyro for x in back]), b.gyro)
    np.testing.assert_array_equal(np.concatenate([x.timer for x in back]), b.timer)
    assert [x.seq for x in back] == [1000, 1080, 1160]
    assert sum(x.missing for x in back) == b.missing == 3
    assert [g.index for g in back[1].gaps] == [150 - 80]
    assert back[1].restarts == (10,)
    assert sum(x.discarded_bytes for x in back) == 7


def test_local_bus_delivers_in_order():
    from imulab.app.pubsub import LocalBus

    bus = LocalBus().start()
    got = []
    unsub = bus.subscribe("imulab_live", got.append)
    for i in range(3):
        bus.publish("imulab_live", {"i": i})
    unsub()
    bus.publish("imulab_live", {"i": 9})
    assert got == [{"i": 0}, {"i": 1}, {"i": 2}]


@pytest.mark.skipif(not is_postgres(), reason="LISTEN/NOTIFY is PostgreSQL's")
def test_pg_bus_round_trip(db_url):
    from imulab.app.pubsub import PgBus

    a, b = PgBus(db_url).start(), PgBus(db_url).start()
    try:
        assert a.connected and b.connected
        got, done = [], threading.Event()

        def on(msg):
            got.append(msg)
            if len(got) == 50:
                done.set()

        b.subscribe("imulab_progress", on)
        for i in range(50):
            assert a.publish("imulab_progress", {"type": "key", "id": i, "key": ["positioning", 0, 1]})
        assert done.wait(60), got
        assert [m["id"] for m in got] == list(range(50))  # in commit order
        assert not a.publish("imulab_progress", {"big": "x" * 9000})  # over NOTIFY's limit: refused, not cut
    finally:
        a.close()
        b.close()


def _ready_once_warm(client):
    """GET /api/ready after the start's kernel warm-up."""
    wait_until_warm(client.app)
    return client.get("/api/ready")


def test_ready_and_request_ids(client, caplog):
    caplog.set_level(logging.INFO, logger="imulab.access")
    r = _ready_once_warm(client)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ready"
    assert body["checks"]["database"]["ok"] and body["checks"]["migrations"]["ok"]
    assert body["checks"]["kernels"] == {"ok": True, "state": "warm"}
    assert body["checks"]["migrations"]["current"] == body["checks"]["migrations"]["head"]
    rid = r.headers["x-request-id"]
    assert len(rid) == 16
    r = client.get("/api/health", headers={"X-Request-ID": "fixture-7.run_2"})
    assert r.headers["x-request-id"] == "fixture-7.run_2"  # a sane caller id is kept
    r = client.get("/api/health", headers={"X-Request-ID": "bad id\twith spaces"})
    assert r.headers["x-request-id"] != "bad id\twith spaces"
    lines = [rec.getMessage() for rec in caplog.records if rec.name == "imulab.access"]
    assert any(line.startswith(f"{rid} ") and '"GET /api/ready" 200' in line for line in lines), lines
    assert any(line.startswith("fixture-7.run_2 ") for line in lines)


def test_not_ready_while_the_kernels_load(client):
    """A balancer keeps requests off a process whose numba kernels are still loading (the start's warm-up);
    a warm-up that failed leaves the process ready (its first requests compile)."""
    assert _ready_once_warm(client).status_code == 200
    client.app.state.kernels = "warming"
    r = client.get("/api/ready")
    assert r.status_code == 503 and r.headers["retry-after"]
    assert r.json()["checks"]["kernels"] == {"ok": False, "state": "warming"}
    client.app.state.kernels = "not warmed"
    r = client.get("/api/ready")
    assert r.status_code == 200 and r.json()["checks"]["kernels"] == {"ok": True, "state": "not warmed"}


def test_an_app_started_again_in_a_warm_process_is_ready_at_once(client):
    """The kernels are the process's: a lifespan entered again (schemathesis' transport does, per call) does
    not go back to "warming" for a thread with nothing left to load."""
    from fastapi.testclient import TestClient

    assert _ready_once_warm(client).status_code == 200
    with TestClient(client.app) as again:
        assert again.app.state.kernels == "warm"
        assert again.get("/api/ready").status_code == 200


def test_not_ready_names_the_failed_check(app, client, monkeypatch):
    from imulab.app import health

    monkeypatch.setattr(health, "_HEAD", ["9999_not_yet"])
    r = client.get("/api/ready")
    assert r.status_code == 503 and r.headers["retry-after"]
    assert r.json()["checks"]["migrations"] == {"ok": False, "head": "9999_not_yet",
                                                 "current": r.json()["checks"]["migrations"]["current"]}


def test_relay_mode_refuses_to_open_ports(db_url, session_factory):
    """An API process in relay mode lists the stations' devices and sends port connections to the station host."""
    if not is_postgres():
        pytest.skip("relay mode is PostgreSQL's")
    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    with session_factory() as s:
        _, token = create_token(s, role="technician", name="relay")
        s.commit()
    app = create_app(Settings(database_url=db_url, relay=True, jobs_mode="inline"), session_factory=session_factory)
    with TestClient(app) as c:
        h = {"Authorization": f"Bearer {token}"}
        assert c.get("/api/devices", headers=h).json() == []
        r = c.post("/api/devices", json={"port": "/dev/ttyUSB7", "kind": "imu"}, headers=h)
        assert r.status_code == 422, r.text
        assert "imulab station" in r.text
        assert c.get("/api/ready").json()["checks"]["pubsub"] == {"ok": True, "kind": "postgresql"}


def test_a_long_station_reply_travels_in_parts_below_the_notify_limit():
    """A vehicle's parameter list (a real PX4: ~1000) is longer than one NOTIFY: parts, joined in order."""
    from imulab.app.devices.relay import StationClient, reply_messages
    from imulab.app.pubsub import MAX_PAYLOAD, LocalBus

    import orjson

    params = {f"PARAM_{i:04d}_\"q\\": i * 0.125 for i in range(1200)}
    reply = {"type": "reply", "request": "r1", "ok": True, "result": {"kind": "value", "value": params}}
    msgs = reply_messages(reply)
    assert len(msgs) > 1
    assert all(len(orjson.dumps(m)) <= MAX_PAYLOAD for m in msgs)
    assert reply_messages({"type": "reply", "request": "r2", "ok": True, "result": {}}) == [
        {"type": "reply", "request": "r2", "ok": True, "result": {}}]
    bus = LocalBus()
    client = StationClient(bus)

    def station(msg):  # answers in reverse order: the client joins by part number
        for m in reversed(reply_messages({**reply, "request": msg["request"]})):
            bus.publish("imulab_progress", m)

    bus.subscribe("imulab_station", station)
    got = client.call("vehicle.parameters", "vehicle-1", timeout=5)
    assert got == reply["result"]
    client.close()

"""Devices over REST and the live WebSocket, against simulators on real ptys (no serial mocks).

The app's DeviceManager runs the real GX3 driver on the simulators' pseudo-terminals;
faults are the simulator's own (silence, another model's ID string, another baud,
cable pulled and plugged back).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture()
def dm(app, tmp_path):
    """The app's DeviceManager, retrying fast (reconnects within ~0.1 s)."""
    m = app.state.devices
    m.reconnect_s = 0.1
    return m


@pytest.fixture()
def sim_ids(client, dm, tmp_path):
    devs = dm.connect_simulated(seed=7, link_dir=str(tmp_path), gps_rate_hz=5.0)
    return {d["kind"]: d["id"] for d in devs}


def _detail(r) -> dict:
    d = r.json()["detail"]
    assert isinstance(d, list) and len(d) == 1, d
    return d[0]


# ------------------------------------------------------------------ REST
def test_no_devices_without_simulate(client, auth):
    r = client.get("/api/devices", headers=auth("fixture"))
    assert r.status_code == 200 and r.json() == []


def test_auth_is_required(client, sim_ids):
    assert client.get("/api/devices").status_code == 401
    assert client.get(f"/api/devices/{sim_ids['imu']}").status_code == 401


def test_simulated_devices_in_the_contract_shape(client, auth, dm, sim_ids):
    r = client.get("/api/devices", headers=auth("fixture"))
    assert r.status_code == 200
    devs = r.json()
    assert [d["kind"] for d in devs] == ["imu", "rate-table", "gps", "chamber"]
    for d in devs:
        assert {"id", "kind", "model", "simulated"} <= set(d) and d["simulated"] is True
    imu = client.get(f"/api/devices/{sim_ids['imu']}", headers=auth("technician")).json()
    assert imu["model"] == "3DM-GX3-25" and imu["status"] == "streaming" and imu["rate_hz"] == 200.0
    assert imu["live"] == f"/api/devices/{sim_ids['imu']}/live"
    truth = dm.simulator(sim_ids["imu"]).truth()
    for sensor in ("accel", "gyro"):
        np.testing.assert_allclose(imu["truth"][sensor]["bias"], truth[sensor]["bias"], rtol=0, atol=0)
        np.testing.assert_allclose(imu["truth"][sensor]["matrix"], truth[sensor]["matrix"], rtol=0, atol=0)
    assert "truth" not in devs[1] and "truth" not in devs[2]  # only the simulated IMU has one
    r = client.get("/api/devices/imu-99", headers=auth())
    assert r.status_code == 404 and "imu-99" in r.json()["detail"]


def test_connect_and_disconnect_a_port(client, auth, make_sim):
    sim = make_sim(31)
    r = client.post("/api/devices", json={"port": sim.port, "rate_hz": 100}, headers=auth("technician"))
    assert r.status_code == 201, r.text
    d = r.json()
    assert d["kind"] == "imu" and d["simulated"] is False and d["status"] == "streaming"
    assert d["serial"] == sim.serial and d["rate_hz"] == 100.0 and "truth" not in d
    assert sim.decimation == 10  # the rate was set on the unit
    assert [x["id"] for x in client.get("/api/devices", headers=auth()).json()] == [d["id"]]
    r = client.post("/api/devices", json={"port": sim.port}, headers=auth("technician"))
    assert r.status_code == 409 and "already connected" in r.json()["detail"]
    assert client.delete(f"/api/devices/{d['id']}", headers=auth("technician")).status_code == 204
    assert client.get("/api/devices", headers=auth()).json() == []
    assert client.delete(f"/api/devices/{d['id']}", headers=auth("technician")).status_code == 404


def test_roles_for_connecting(client, auth, make_sim, sim_ids):
    sim = make_sim(31)
    for role in ("fixture",):
        assert client.post("/api/devices", json={"port": sim.port}, headers=auth(role)).status_code == 403
        assert client.delete(f"/api/devices/{sim_ids['gps']}", headers=auth(role)).status_code == 403
    for role in ("fixture", "technician", "supervisor", "admin"):
        assert client.get("/api/devices", headers=auth(role)).status_code == 200
    r = client.post("/api/devices", json={"port": sim.port}, headers=auth("supervisor"))
    assert r.status_code == 201, r.text
    assert client.delete(f"/api/devices/{r.json()['id']}", headers=auth("admin")).status_code == 204


def test_port_not_found(client, auth, tmp_path):
    port = str(tmp_path / "ttyUSB7")
    r = client.post("/api/devices", json={"port": port}, headers=auth())
    assert r.status_code == 422
    d = _detail(r)
    assert d["field"] == "port" and d["type"] == "port_not_found" and port in d["msg"] and "does not exist" in d["msg"]


def test_not_a_port(client, auth, tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    for port, words in [(str(f), "not a serial device"), ("socket://127.0.0.1:9", "URL"), ("ttyUSB0", "absolute")]:
        r = client.post("/api/devices", json={"port": port}, headers=auth())
        assert r.status_code == 422 and words in _detail(r)["msg"], r.text
    r = client.post("/api/devices", json={"port": "/dev/null", "kind": "rate-table"}, headers=auth())
    assert r.status_code == 422 and _detail(r)["field"] == "kind"


def test_a_unit_that_never_answers(client, auth, make_sim):
    sim = make_sim(31)
    sim.set_silent(True)
    r = client.post("/api/devices", json={"port": sim.port}, headers=auth())
    assert r.status_code == 422
    d = _detail(r)
    assert d["type"] == "device_timeout" and f"no reply from {sim.port}" in d["msg"] and "powered" in d["msg"]
    assert client.get("/api/devices", headers=auth()).json() == []  # nothing half-connected stays


def test_another_device_on_the_port(client, auth, make_sim):
    sim = make_sim(31, model_name="3DM-GX3-45")
    r = client.post("/api/devices", json={"port": sim.port}, headers=auth())
    assert r.status_code == 422
    d = _detail(r)
    assert d["type"] == "device_mismatch" and "answers as 3DM-GX3-45, expected 3DM-GX3-25" in d["msg"]


def test_baud_mismatch_names_the_right_baud(client, auth, make_sim):
    sim = make_sim(31, baud=460800)
    r = client.post("/api/devices", json={"port": sim.port, "baud": 115200}, headers=auth())
    assert r.status_code == 422
    d = _detail(r)
    assert d["field"] == "baud" and d["type"] == "baud_mismatch" and "answers at 460800 baud, not 115200" in d["msg"]
    r = client.post("/api/devices", json={"port": sim.port, "baud": 460800}, headers=auth())
    assert r.status_code == 201 and r.json()["baud"] == 460800


# ------------------------------------------------------------------ WebSocket
def _until(ws, pred, limit=400):
    """Messages up to and including the first one for which pred(msg) holds."""
    seen = []
    for _ in range(limit):
        m = ws.receive_json()
        seen.append(m)
        if pred(m):
            return seen
    raise AssertionError(f"no matching message in {limit}: last {seen[-3:]}")


def test_live_refuses_without_credentials_or_device(client, tokens, sim_ids):
    from starlette.websockets import WebSocketDisconnect

    bearer = {"Authorization": f"Bearer {tokens['fixture']}"}
    for url, headers, status, code in [(f"/api/devices/{sim_ids['imu']}/live", {}, 401, 4401),
                                       (f"/api/devices/{sim_ids['imu']}/live", {"Authorization": "Bearer iml_wrong"},
                                        401, 4401),
                                       # a token in the URL is refused, even a valid one (URLs end up in logs)
                                       (f"/api/devices/{sim_ids['imu']}/live?token={tokens['fixture']}", {}, 401,
                                        4401),
                                       (f"/api/devices/imu-42/live", bearer, 404, 4404)]:
        with client.websocket_connect(url, headers=headers) as ws:
            m = ws.receive_json()
            assert m["type"] == "error" and m["status"] == status and m["detail"]
            with pytest.raises(WebSocketDisconnect) as e:
                ws.receive_json()
            assert e.value.code == code


def test_live_imu_data_is_decimated_contiguous_and_true(client, tokens, dm, sim_ids):
    imu = sim_ids["imu"]
    sim = dm.simulator(imu)
    with client.websocket_connect(f"/api/devices/{imu}/live?hz=50", subprotocols=["imulab", f"imulab.bearer.{tokens['fixture']}"]) as ws:
        assert ws.accepted_subprotocol == "imulab"  # the token is never echoed
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["device"]["id"] == imu and hello["device"]["truth"]
        assert hello["decimation"] == 4 and hello["display_hz"] == 50.0  # 200 Hz shown as 50 points/s
        assert hello["caller"]["role"] == "fixture"
        first = _until(ws, lambda m: m["type"] == "data")[-1]
        msgs = _until(ws, lambda m: m["type"] == "data" and m["seq"] >= first["seq"] + 400)
        data = [first] + [m for m in msgs if m["type"] == "data"]
    assert len(data) >= 10
    # Every raw sample is covered exactly once, in order (no loss, no repeat)...
    for a, b in zip(data, data[1:]):
        assert b["seq"] == a["seq"] + a["n"]
    for m in data:
        assert m["n"] == 4 * len(m["t"]) and len(m["accel"]) == 3 and len(m["gyro"][2]) == len(m["t"])
    t = np.concatenate([m["t"] for m in data])
    np.testing.assert_allclose(np.diff(t), 4 * 0.005, atol=1e-4)  # bucket means 4 records apart
    # ... and the means are the unit's output: level, z down -> accel (0, 0, -g) through the truth.
    a = np.hstack([m["accel"] for m in data]).T
    exp = sim.expected_output()["accel"]
    # Tolerance: 10 sigma of a mean of ~len(a)*4 records of the unit's white noise
    # (conftest's mean_sigma: white * sqrt(1000 / (n * decimation)), decimation 5), plus
    # the 1e-6 rounding of the message; bias instability adds < 1e-3 m/s^2.
    white = np.asarray(sim.model.accel.white) * np.sqrt(1000.0 / (4 * len(a) * 5))
    np.testing.assert_allclose(a.mean(0), exp, atol=float(np.max(10 * white)) + 2e-3)
    norm = np.concatenate([m["norm"] for m in data])
    np.testing.assert_allclose(norm.mean(), np.linalg.norm(exp), atol=float(np.max(10 * white)) + 2e-3)


def test_live_survives_a_pulled_cable_and_pushes_the_status(client, tokens, dm, sim_ids):
    imu = sim_ids["imu"]
    sim = dm.simulator(imu)
    with client.websocket_connect(f"/api/devices/{imu}/live",
                                 headers={"Authorization": f"Bearer {tokens['technician']}"}) as ws:
        _until(ws, lambda m: m["type"] == "data")
        sim.unplug()
        msgs = _until(ws, lambda m: m["type"] == "status" and m["status"] == "disconnected")
        last_seq = max((m["seq"] + m["n"] for m in msgs if m["type"] == "data"), default=0)
        assert msgs[-1]["device"]["status"] == "disconnected" and msgs[-1]["message"]
        sim.replug()
        msgs = _until(ws, lambda m: m["type"] == "status" and m["status"] == "streaming")
        assert msgs[-1]["device"]["stats"]["reconnects"] == 1
        msgs = _until(ws, lambda m: m["type"] == "data")  # data again, on the same socket
        assert msgs[-1]["seq"] >= last_seq
        gap = _until(ws, lambda m: m["type"] == "stats")[-1]
        assert gap["stats"]["missing"] > 0  # the outage shows as missing records, not as data


def test_live_closes_when_the_device_is_removed(client, auth, tokens, dm, sim_ids):
    from starlette.websockets import WebSocketDisconnect

    gps = sim_ids["gps"]
    with client.websocket_connect(f"/api/devices/{gps}/live",
                                 headers={"Authorization": f"Bearer {tokens['fixture']}"}) as ws:
        assert ws.receive_json()["device"]["kind"] == "gps"
        fixes = _until(ws, lambda m: m["type"] == "fixes")[-1]["fixes"]
        assert fixes and fixes[-1]["valid"] and abs(fixes[-1]["lat_deg"] - 46.5197) < 0.01
        assert client.delete(f"/api/devices/{gps}", headers=auth("technician")).status_code == 204
        msgs = _until(ws, lambda m: m["type"] == "status" and m["status"] == "stopped")
        assert msgs[-1]["device"] is None
        with pytest.raises(WebSocketDisconnect) as e:
            for _ in range(50):
                ws.receive_json()
        assert e.value.code == 4410


def test_connect_a_gps(client, auth, tmp_path):
    from imulab.devices.nmea import SimulatedGps

    gps = SimulatedGps(link=str(tmp_path / "gps"), rate_hz=5.0, seed=1).start()
    try:
        r = client.post("/api/devices", json={"port": gps.port, "kind": "gps", "rate_hz": 5}, headers=auth())
        assert r.status_code == 422 and _detail(r)["field"] == "rate_hz"
        r = client.post("/api/devices", json={"port": gps.port, "kind": "gps"}, headers=auth())
        assert r.status_code == 201, r.text
        d = r.json()
        assert d["kind"] == "gps" and d["baud"] == 9600 and d["status"] == "streaming" and d["simulated"] is False
        assert client.delete(f"/api/devices/{d['id']}", headers=auth()).status_code == 204
    finally:
        gps.stop()

"""The MAVLink driver against the simulated flight controller: same bytes, both autopilots, pty and UDP, faults.

Tolerances on IMU means come from the instance's noise: white density N at fs gives a
per-sample sigma N sqrt(fs), so the mean of n samples is within 5 N sqrt(fs / n) (plus the
in-run bias instability, 0.04 mg for the simulated class) with p > 0.999999.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from imulab.core import earth
from imulab.devices import mavlink
from imulab.devices.errors import DeviceDisconnected
from imulab.devices.manager import DeviceManager
from imulab.devices.mavproto import decode, encode, f32, mav, same_value
from imulab.devices.sim_fc import SimulatedFlightController


def test_param_encodings_bytewise_and_cast():
    i32, r32, i8 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8
    for v in (0, 1, -1, 2490378, 2**31 - 1, -(2**31)):
        assert decode(encode(v, i32, True), i32, True) == v  # PX4: the int's bytes in the float
        assert decode(encode(v, i32, False), i32, False) == v  # ArduPilot: the value as a float
    assert encode(1, i32, True) != 1.0 and encode(1, i32, False) == 1.0
    assert decode(encode(-3, i8, True), i8, True) == -3
    assert decode(encode(0.1, r32, True), r32, True) == f32(0.1)
    # REAL32 compares to single precision (2 ulp); integers exactly.
    assert same_value(0.1, f32(0.1), r32) and same_value(1.0, 1.0 + 2**-23, r32)
    assert not same_value(0.123456, 0.12, r32) and not same_value(5, 6, i32)


def test_decode_imu_units():
    g = earth.G0
    m = mav.MAVLink_scaled_imu2_message(1234, 1000, -500, 0, 10, -20, 30, 0, 0, 0, 4150)
    d = mavlink.decode_imu(m)
    assert d["instance"] == 1 and d["t"] == pytest.approx(1.234)
    np.testing.assert_allclose(d["accel"], [g, -g / 2, 0.0])  # mG
    np.testing.assert_allclose(d["gyro"], [0.01, -0.02, 0.03])  # mrad/s
    assert d["temperature_c"] == pytest.approx(41.5)  # cdegC
    m = mav.MAVLink_raw_imu_message(5_000_000, 0, 0, -1000, 0, 0, 1, 0, 0, 0, 2, 0)
    d = mavlink.decode_imu(m)
    assert d["instance"] == 2 and d["t"] == 5.0 and d["accel"][2] == pytest.approx(-g)
    assert d["temperature_c"] is None  # 0 = not sent
    m = mav.MAVLink_highres_imu_message(10, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 35.5, 0x103F, 1)
    d = mavlink.decode_imu(m)
    assert d["instance"] == 1 and d["t"] == pytest.approx(1e-5) and d["accel"][2] == -9.8 and d["temperature_c"] == 35.5


@pytest.mark.parametrize("autopilot,transport", [("px4", "udp"), ("ardupilot", "pty")])
def test_identify_stream_and_truth(autopilot, transport, tmp_path):
    link = str(tmp_path / "fc") if transport == "pty" else None
    with DeviceManager() as dm:
        devs, fc = mavlink.connect_simulated(dm, seed=7, autopilot=autopilot, imus=2, transport=transport, link=link)
        v = devs[0]
        assert v["autopilot"] == autopilot and v["firmware"] in ("1.14.3", "4.5.7")
        assert v["uid"] == f"{fc.uid:016X}" and v["parameter_count"] == len(fc.params)
        if transport == "pty":
            assert os.path.islink(link) and v["port"] == link
        ln = dm.stream(v["id"])
        assert ln.bytewise == (autopilot == "px4")
        ids = [d["sensor_device_id"] for d in devs[1:3]]
        assert ids == [x.devid for x in fc.instances]
        sub = dm.subscribe_queue(devs[2]["id"])
        blocks, n = [], 0
        while n < 150:
            b = sub.queue.get(timeout=10)
            blocks.append(b)
            n += len(b)
        a = np.vstack([b.accel for b in blocks])
        t = np.concatenate([b.t for b in blocks])
        assert np.allclose(np.diff(t), 0.01, atol=1e-6)  # 100 Hz on the vehicle's clock, no gap
        model = fc.instances[1].model
        f, _ = fc.pose.inputs(np.array([0.0]))  # -z up on the fixture, with its placement error
        assert np.allclose(f[0], [0.0, 0.0, -earth.G0], atol=0.01 * earth.G0)
        expected = model.accel.bias + model.accel.matrix @ f[0]
        tol = 5 * model.accel.white * np.sqrt(100.0 / len(a)) + 5 * model.accel.bias_instability
        np.testing.assert_allclose(a.mean(axis=0), expected, atol=tol)


def test_parameters_survive_dropped_packets_and_a_reboot():
    fc = SimulatedFlightController(3, autopilot="ardupilot", imus=3).start()
    fc.drop_rate = 0.3  # a poor radio: one packet in three lost
    ln = mavlink.VehicleLink(fc.url, heartbeat_timeout_s=5.0)
    try:
        ln.connect_once(timeout=20.0)
        assert {k: v for k, (v, _) in ln.params.items()} == pytest.approx({k: v for k, (v, _) in fc.params.items()})
        w = ln.set_param("INS_ACC3OFFS_Z", 0.25)  # retried until the vehicle's PARAM_VALUE gets through
        assert w.ok and fc.value("INS_ACC3OFFS_Z") == f32(0.25)
        fc.drop_rate = 0.0
        ln.heartbeat_timeout_s = 1.0
        fc.reboot(down_s=2.0)
        assert ln.wait_status(("disconnected",), 5.0) == "disconnected"
        with pytest.raises(DeviceDisconnected):
            ln.set_param("INS_ACC3OFFS_Z", 0.5)
        assert ln.wait_status(("streaming",), 10.0) == "streaming"
        assert ln.read_param("INS_ACC3OFFS_Z") == f32(0.25)  # kept across the reboot
        assert ln.reconnects == 1
    finally:
        ln.stop()
        fc.close()


def test_refused_and_rounded_writes_are_reported():
    fc = SimulatedFlightController(4, autopilot="px4", imus=1).start()
    ln = mavlink.VehicleLink(fc.url)
    try:
        ln.connect_once()
        fc.refuse.add("CAL_ACC0_XOFF")
        fc.round_to["CAL_ACC0_YOFF"] = 2
        w = ln.set_param("CAL_ACC0_XOFF", 0.1)
        assert not w.ok and w.got == 0.0
        w = ln.set_param("CAL_ACC0_YOFF", 0.1234)
        assert not w.ok and w.got == pytest.approx(0.12)
        w = ln.set_param("CAL_ACC0_ID", 7)  # INT32, PX4's bytewise encoding
        assert w.ok and fc.value("CAL_ACC0_ID") == 7
        with pytest.raises(KeyError):
            ln.set_param("NO_SUCH_PARAM", 1)
        fc.set_silent(True)
        t0 = time.monotonic()
        ln.heartbeat_timeout_s = 1.0
        assert ln.wait_status(("disconnected",), 5.0) == "disconnected"
        assert time.monotonic() - t0 < 5.0  # a clear state, not a hang
    finally:
        ln.stop()
        fc.close()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_tcp_connect_identify_parameters_stream_and_link_loss(autopilot):
    """Issue 18: MAVLink over TCP (pymavlink ``tcp:127.0.0.1:PORT``, the simulator listening as SITL does).

    Identity, the whole parameter list, a write read back, the IMU stream at 100 Hz on the
    vehicle's clock with the mean within the noise (module docstring), then the link going
    silent is the state "disconnected" (parameter calls fail at once) and comes back.
    """
    fc = SimulatedFlightController(9, autopilot=autopilot, imus=2, transport="tcp").start()
    assert fc.url.startswith("tcp:127.0.0.1:")
    with DeviceManager() as dm:
        ln = mavlink.VehicleLink(fc.url)
        try:
            ln.connect_once(timeout=20.0)
            devs = mavlink.attach(dm, ln, simulated=True, sim=fc)
            v = devs[0]
            assert v["status"] == "streaming" and v["autopilot"] == autopilot and v["port"] == fc.url
            assert v["uid"] == f"{fc.uid:016X}" and v["parameter_count"] == len(fc.params)
            assert {k: val for k, (val, _) in ln.params.items()} == pytest.approx(
                {k: val for k, (val, _) in fc.params.items()})
            name = "CAL_GYRO1_ZOFF" if autopilot == "px4" else "INS_GYR2OFFS_Z"
            w = ln.set_param(name, 0.0125)
            assert w.ok and fc.value(name) == f32(0.0125) and ln.read_param(name) == f32(0.0125)
            sub = dm.subscribe_queue(devs[2]["id"])
            blocks, n = [], 0
            while n < 150:
                b = sub.queue.get(timeout=10)
                blocks.append(b)
                n += len(b)
            t = np.concatenate([b.t for b in blocks])
            assert np.allclose(np.diff(t), 0.01, atol=1e-6)
            a = np.vstack([b.accel for b in blocks])
            model = fc.instances[1].model
            f, _ = fc.pose.inputs(np.array([0.0]))
            tol = 5 * model.accel.white * np.sqrt(100.0 / len(a)) + 5 * model.accel.bias_instability
            np.testing.assert_allclose(a.mean(axis=0), model.accel.bias + model.accel.matrix @ f[0], atol=tol)
            sub.close()
            ln.heartbeat_timeout_s = 1.5
            fc.set_silent(True)
            assert ln.wait_status(("disconnected",), 5.0) == "disconnected"
            assert dm.get(v["id"])["status"] == "disconnected" and dm.get(devs[1]["id"])["status"] == "disconnected"
            with pytest.raises(DeviceDisconnected):
                ln.read_param(name)
            fc.set_silent(False)
            assert ln.wait_status(("streaming",), 10.0) == "streaming"
        finally:
            ln.stop()
            fc.close()

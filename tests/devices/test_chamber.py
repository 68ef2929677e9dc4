"""0xD1 temperatures on the real pty simulator, the simulated chamber (GX3-25s, a vehicle), the SCPI chamber driver."""

from __future__ import annotations

import dataclasses
import socketserver
import threading
import time

import numpy as np
import pytest

from imulab.core import sim as coresim
from imulab.core.errors import InputError
from imulab.devices import gx3, mavlink
from imulab.devices.chamber import ScpiChamber, SimulatedChamber, SoakMonitor, StabilityCriterion
from imulab.devices.manager import DeviceManager

from .conftest import stream


def test_temperature_conversion_is_the_vendors():
    # 0.5 V at 0 C, 10 mV/C, 12-bit codes over 3.3 V
    assert gx3.temperature_c(0.75 * 4096 / 3.3) == pytest.approx(25.0)
    assert gx3.temperature_c(931) - gx3.temperature_c(930) == pytest.approx(0.0806, abs=1e-4)
    c = np.array([-40.0, 0.0, 25.0, 85.0])
    np.testing.assert_allclose(gx3.temperature_c(gx3.temperature_codes(c)), c, atol=0.041)
    codes = np.array([[1000, 931, 931, 932]])
    assert gx3.imu_temperature_c(codes)[0] == pytest.approx(gx3.temperature_c([931, 931, 932]).mean())


def test_read_temperature_polled(make_sim):
    s = make_sim(ambient_c=31.0)
    with gx3.connect(s.port) as drv:
        r = drv.read_temperature()
    assert len(r["codes"]) == 4 and len(r["sensors_c"]) == 4
    assert r["imu_c"] == pytest.approx(31.0, abs=0.2)
    assert r["sensors_c"][0] == pytest.approx(31.8, abs=0.3)  # the mag board sits apart


def test_temperature_polls_do_not_disturb_the_stream(make_sim):
    s = make_sim()
    with gx3.connect(s.port) as drv:
        drv.set_sampling(rate_hz=200)
        drv.start_streaming()
        temps = []

        def during(_):
            if len(temps) < 10 * (_ + 0.01):
                temps.append(drv.read_temperature()["imu_c"])

        blocks = stream(drv, 1.5, during=during)
        drv.stop_streaming()
    assert len(temps) >= 5
    n = sum(len(b) for b in blocks)
    assert n >= 0.9 * 1.5 * 200
    assert drv.decoder.gaps == 0 and drv.decoder.missing == 0
    assert np.ptp(temps) < 0.5


def _strong_thermal():
    a = np.zeros((3, 4))
    g = np.zeros((3, 4))
    a[:, 1] = [2e-3, -1e-3, 3e-3]       # m/s^2 per C
    g[:, 1] = [2e-4, 1e-4, -3e-4]       # rad/s per C
    return coresim.ThermalModel(accel_poly=a, gyro_poly=g, tau_case_s=120.0, tau_sensor_s=30.0)


def test_simulated_chamber_heats_the_unit_and_its_bias_follows(make_sim):
    s = make_sim(model=coresim.ImuModel.gx3_25(3).without_noise(), thermal=_strong_thermal())
    ch = SimulatedChamber([s], speed=600.0, ramp_c_min=20.0, noise_c=0.0)
    with gx3.connect(s.port) as drv:
        before = drv.poll()
        t0 = drv.read_temperature()["imu_c"]
        ch.set_setpoint(45.0, ramp_c_min=20.0)
        time.sleep(2.0)  # 20 thermal minutes: ramp 1 min, then ~10 case time constants
        st = ch.state()
        t1 = drv.read_temperature()["imu_c"]
        after = drv.poll()
    assert st["air_c"] == pytest.approx(45.0) and st["setpoint_c"] == 45.0
    assert t0 == pytest.approx(25.0, abs=0.2) and t1 == pytest.approx(45.0, abs=0.3)
    die = s.temperatures()["sensor_c"]
    da, dg = s.thermal.offsets([die])
    da0, dg0 = s.thermal.offsets([25.0])
    np.testing.assert_allclose(np.array(after["accel"]) - before["accel"], (da - da0)[0], atol=2e-3)
    np.testing.assert_allclose(np.array(after["rate"]) - before["rate"], (dg - dg0)[0], atol=1e-4)
    th = s.truth()["thermal"]
    assert th["reference_c"] == 25.0
    np.testing.assert_allclose(np.array(th["accel_bias_poly"])[:, 1], [2e-3, -1e-3, 3e-3])
    np.testing.assert_allclose(np.array(th["accel_bias_poly"])[:, 0], s.truth()["accel"]["bias"])


def _mean_accel(sub, n_min=100):
    blocks, n = [], 0
    while n < n_min:
        b = sub.queue.get(timeout=10)
        blocks.append(b)
        n += len(b)
    return np.vstack([b.accel for b in blocks]).mean(axis=0), n


def test_simulated_chamber_heats_a_simulated_vehicles_imus_and_their_bias_follows():
    """The chamber holds the simulated flight controller: each IMU instance's die follows the air (plus its
    self-heating) and is what HIGHRES_IMU reports; the bias moves by the truth's polynomial. Tolerance on the
    mean of n samples: 5 N sqrt(fs / n) twice (before and after) plus the in-run bias instability."""
    with DeviceManager() as dm:
        devs, fc = mavlink.connect_simulated(dm, seed=7, imus=2, table=False)
        x = fc.instances[0]
        with fc._lock:
            x.thermal = dataclasses.replace(_strong_thermal(), reference_c=x.thermal.reference_c)
            x.lag.model = x.thermal
        imu = devs[1]["id"]
        th = dm.get(imu)["truth"]["thermal"]
        assert th["reference_c"] == pytest.approx(40.0)  # the die in a 25 C room: 15 C of the board's heat
        np.testing.assert_allclose(np.array(th["accel_bias_poly"])[:, 1], [2e-3, -1e-3, 3e-3])
        ch = SimulatedChamber([], speed=600.0, ramp_c_min=20.0, noise_c=0.0)
        ch.attach(fc)
        assert ch.holds(dm.simulator(imu)) and ch.holds(fc) and not ch.holds(object())
        sub = dm.subscribe_queue(imu)
        before, n0 = _mean_accel(sub)
        t0 = dm.stream(imu).temperature["imu_c"]
        ch.set_setpoint(45.0, ramp_c_min=20.0)
        time.sleep(2.0)  # 20 thermal minutes: ramp 1 min, then ~10 case time constants
        while not sub.queue.empty():
            sub.queue.get_nowait()
        after, n1 = _mean_accel(sub)
        t1 = dm.stream(imu).temperature["imu_c"]
        die = fc.temperatures(0)["sensor_c"]
    assert t0 == pytest.approx(40.0, abs=0.1)
    assert t1 == pytest.approx(60.0, abs=0.3) and die == pytest.approx(60.0, abs=0.3)
    da, _ = x.thermal.offsets([t1])
    m = x.model.accel
    tol = 5 * m.white * np.sqrt(100.0) * (1 / np.sqrt(n0) + 1 / np.sqrt(n1)) + 5 * m.bias_instability
    np.testing.assert_allclose(after - before, da[0], atol=tol)


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def test_simulated_chamber_ramp_and_stability_criterion():
    clk = _Clock()
    ch = SimulatedChamber(speed=1.0, start_c=25.0, ramp_c_min=2.0, noise_c=0.01, clock=clk,
                          criterion=StabilityCriterion(band_c=0.3, ptp_c=0.2, window_s=120.0))
    ch.set_setpoint(-5.0)
    clk.t += 300.0
    assert ch.state()["air_c"] == pytest.approx(15.0, abs=0.1)  # 2 C/min for 5 min
    assert not ch.stable()
    for _ in range(20):  # 15 min later: arrived at 15 min; hold and watch for the window
        clk.t += 60.0
        st = ch.state()
    assert st["air_c"] == pytest.approx(-5.0, abs=0.05) and st["stable"]
    ch.set_setpoint(60.0, ramp_c_min=5.0)
    assert not ch.state()["stable"]
    with pytest.raises(InputError, match="setpoint_c"):
        ch.set_setpoint(500.0)
    with pytest.raises(InputError, match="ramp_c_min"):
        ch.set_setpoint(20.0, ramp_c_min=0.0)


def test_soak_monitor():
    m = SoakMonitor(window_s=600.0, max_rate_c_min=0.05)
    for k in range(61):
        m.add(k * 10.0, 20.0 + 0.2 * k * 10.0 / 60.0)  # 0.2 C/min
    assert m.rate_c_min() == pytest.approx(0.2) and not m.soaked()
    for k in range(61, 130):
        m.add(k * 10.0, 24.0 + 0.01 * np.sin(k))
    assert m.soaked()


class _FakeChamber(socketserver.StreamRequestHandler):
    """The generic SCPI dialect: SOUR:TEMP x, SOUR:TEMP:RAMP r, MEAS:TEMP?, SOUR:TEMP?, OUTP ON/OFF, *IDN?."""

    def handle(self):
        st = self.server.state
        for raw in self.rfile:
            line = raw.decode().strip()
            st["log"].append(line)
            if line == "*IDN?":
                self.wfile.write(b"ACME,TC-100,42,1.0\n")
            elif line == "MEAS:TEMP?":
                self.wfile.write(f"{st['air']:.2f}\n".encode())
            elif line == "SOUR:TEMP?":
                self.wfile.write(f"{st['sp']:.2f}\n".encode())
            elif line.startswith("SOUR:TEMP:RAMP "):
                st["ramp"] = float(line.split()[1])
            elif line.startswith("SOUR:TEMP "):
                st["sp"] = float(line.split()[1])
                st["air"] = st["sp"]  # an instant chamber


def test_scpi_chamber_over_tcp():
    srv = socketserver.ThreadingTCPServer(("127.0.0.1", 0), _FakeChamber)
    srv.daemon_threads = True
    srv.state = {"air": 22.5, "sp": 22.0, "ramp": None, "log": []}
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        ch = ScpiChamber(f"tcp://127.0.0.1:{srv.server_address[1]}",
                         criterion=StabilityCriterion(window_s=0.0))
        assert ch.model == "ACME,TC-100,42,1.0"
        assert ch.air_c() == 22.5
        st = ch.set_setpoint(-20.0, ramp_c_min=1.5)
        assert st["setpoint_c"] == -20.0 and st["air_c"] == -20.0
        assert srv.state["ramp"] == 1.5
        assert "SOUR:TEMP -20.00" in srv.state["log"] and "OUTP ON" in srv.state["log"]
        ch.stop()
        assert srv.state["log"][-3:] == ["OUTP OFF", "MEAS:TEMP?", "SOUR:TEMP?"]
        with pytest.raises(InputError):
            ch.set_setpoint(1000.0)
        ch.close()
    finally:
        srv.shutdown()
        srv.server_close()

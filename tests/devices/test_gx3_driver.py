"""The real GX3Driver against the simulated unit over a pty: identity, settings, data, biases."""

from __future__ import annotations

import numpy as np
import pytest

from imulab.core import earth
from imulab.core.errors import InputError
from imulab.devices import gx3
from imulab.devices.errors import CommandRejected
from imulab.devices.ratetable import SimulatedRateTable

from .conftest import concat, mean_sigma, stream

K = 5.0  # tolerance in sigmas (two-sided 5-sigma: false failure ~6e-7 per axis)


def test_identify(sim, driver):
    info = driver.info
    assert info.firmware == 1127 and info.firmware_version == "1.1.27"
    assert info.model == "3DM-GX3-25"
    assert info.serial == sim.serial
    assert info.model_number and info.lot
    assert driver.id_string(2) == "3DM-GX3-25"


def test_settings_rate_clamping_and_confirm_bytes(driver):
    s = driver.read_settings()
    assert (s.decimation, s.window) == (10, 15) and s.rate_hz == 100.0  # power-up defaults
    s = driver.set_sampling(rate_hz=200, window=8)
    assert (s.decimation, s.window, s.rate_hz) == (5, 8, 200.0)
    # Out-of-range values are clamped by the unit; the reply shows what is in force.
    s = driver.set_sampling(decimation=5000)
    assert s.decimation == 1000
    with pytest.raises(InputError):
        driver.set_sampling(rate_hz=2000)
    # A wrong confirm pair gets 0x21 0x00 0x21.
    with pytest.raises(CommandRejected, match="0x21 0x00 0x21"):
        driver._transact(bytes([0xDB, 0xA8, 0x00]) + bytes(17), 0xDB, "a bad settings command")
    assert driver.read_settings().decimation == 1000  # nothing changed


def test_streaming_200hz_shows_the_truth_on_two_faces(sim, driver):
    driver.set_sampling(rate_hz=200)
    model = sim.model
    for face in ("+z", "-x"):
        sim.fixture.set_face(face)
        driver.start_streaming()
        blocks = stream(driver, 1.0)
        driver.stop_streaming()
        t, a, g = concat(blocks)
        n = len(t)
        assert n >= 150  # ~200 in 1 s of wall time
        assert sum(b.missing for b in blocks) == 0
        np.testing.assert_allclose(np.diff(t), 0.005, atol=1.5 / gx3.TICK_HZ)
        exp = sim.expected_output()
        np.testing.assert_allclose(a.mean(0), exp["accel"], atol=K * mean_sigma(model.accel, n, 5).max())
        np.testing.assert_allclose(g.mean(0), exp["gyro"], atol=K * mean_sigma(model.gyro, n, 5).max())
        up = earth.FACE_UP[face]
        # The face label's axis reads about +g: within 4 sigma of the unit spread of
        # ImuModel.gx3_25 (bias 30 mg, scale 0.4 %).
        assert a.mean(0) @ up == pytest.approx(earth.G0, abs=4 * (0.03 + 0.004) * earth.G0)


def test_onboard_filter_window_sets_the_noise(sim, driver):
    # White accel noise after an M-sample moving average: sigma = white sqrt(1000 / M).
    driver.set_sampling(rate_hz=100)
    white = sim.model.accel.white
    for window in (1, 16):
        driver.set_sampling(window=window)
        driver.start_streaming()
        _, a, _ = concat(stream(driver, 0.8))
        driver.stop_streaming()
        expected = white * np.sqrt(1000.0 / window)
        # std of n ~ 80 samples: relative sigma ~ 1/sqrt(2n) = 8 %; allow 5 of them.
        np.testing.assert_allclose(a.std(0), expected, rtol=0.4)


def test_biases_write_capture_store_and_reset(sim, driver):
    truth0 = sim.truth()
    b_acc = np.array(truth0["accel"]["bias"])
    got = driver.write_accel_bias(b_acc)
    np.testing.assert_allclose(got, b_acc, rtol=1e-6)  # float32 in g
    np.testing.assert_allclose(sim.truth()["accel"]["bias"], 0.0, atol=1e-6)
    driver.set_sampling(rate_hz=200)
    driver.start_streaming()
    _, a, _ = concat(stream(driver, 0.6))
    driver.stop_streaming()
    f = np.array(sim.true_inputs()["specific_force"])
    np.testing.assert_allclose(a.mean(0), np.array(truth0["accel"]["matrix"]) @ f,
                               atol=K * mean_sigma(sim.model.accel, len(a), 5).max())
    # The unit captures its gyro bias while still (0xCD): the mean raw rate over the window.
    cap = driver.capture_gyro_bias(400)
    exp_g = np.array(truth0["gyro"]["bias"]) + np.array(truth0["gyro"]["g_sensitivity"]) @ f
    np.testing.assert_allclose(cap, exp_g, atol=K * mean_sigma(sim.model.gyro, 400, 1).max())
    np.testing.assert_allclose(sim.gyro_bias, cap, rtol=1e-6)
    # Stored biases survive a reset; an unstored write does not.
    driver.store_bias(accel=True, gyro=False)
    driver.reset()
    np.testing.assert_allclose(sim.accel_bias_g * earth.G0, b_acc, rtol=1e-6)
    np.testing.assert_allclose(sim.gyro_bias, 0.0)
    assert driver.read_settings().decimation == 10  # 200 Hz was set, not stored


def test_timer_mode_and_baud(sim, driver):
    t = driver.restart_timer(1000)
    assert 1000 <= t < 1000 + 100
    assert driver.read_timer() >= t
    assert driver.mode() == 1
    assert driver.set_mode(3) == 3
    driver.set_sampling(rate_hz=200)
    assert driver.set_baud(460800) == 460800 and sim.baud == 460800
    driver.start_streaming()
    blocks = stream(driver, 0.4)
    driver.stop_streaming()
    assert sum(len(b) for b in blocks) >= 50 and sum(b.missing for b in blocks) == 0
    assert driver.read_baud() == 460800


def test_little_endian_flag_streams_the_same_data(sim, driver):
    driver.set_sampling(rate_hz=200, little_endian=True)
    assert driver.settings.little_endian and driver.parser.little_endian
    driver.start_streaming()
    _, a, _ = concat(stream(driver, 0.4))
    driver.stop_streaming()
    np.testing.assert_allclose(a.mean(0), sim.expected_output()["accel"],
                               atol=K * mean_sigma(sim.model.accel, len(a), 5).max())


def test_every_data_record_polls(sim, driver):
    sim.fixture.set_attitude(20.0, -10.0, 30.0)
    mat_ns = np.array(sim.true_inputs()["mat_ns"])
    for cmd in gx3.DATA_RECORDS:
        r = driver.poll(cmd)
        assert r["timer"] >= 0, hex(cmd)
    r = driver.poll(0xCE)
    np.testing.assert_allclose(r["euler"], np.deg2rad([20.0, -10.0, 30.0]), atol=1e-6)
    m = driver.poll(0xC5)["matrix"]
    np.testing.assert_allclose(m, mat_ns.T, atol=1e-6)  # v_local = M v_earth
    q = driver.poll(0xDF)["quaternion"]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-6)
    # Delta velocity over one period (decimation 10 ms) ~ specific force * dt.
    dv = driver.poll(0xC3)["delta_velocity"]
    np.testing.assert_allclose(dv, sim.expected_output()["accel"] * 0.010, atol=0.002)
    assert driver.poll(0xD1)["temperature"].shape == (4,)


def test_rate_table_case_through_the_data(sim, driver):
    table = SimulatedRateTable(sim)
    table.set_case(roll_deg=0.0, pitch_deg=90.0, rpm=10.0, direction="cw")
    assert table.state()["unit_on_table"]
    driver.set_sampling(rate_hz=200)
    driver.start_streaming()
    _, a, g = concat(stream(driver, 0.8))
    driver.stop_streaming()
    omega = 2 * np.pi * 10 / 60
    u = earth.up_vector(0.0, 90.0)  # x up
    tr = sim.truth()
    f = earth.G0 * u
    exp = np.array(tr["gyro"]["bias"]) + np.array(tr["gyro"]["matrix"]) @ (-omega * u) \
        + np.array(tr["gyro"]["g_sensitivity"]) @ f
    np.testing.assert_allclose(g.mean(0), exp, atol=K * mean_sigma(sim.model.gyro, len(g), 5).max())
    assert g.mean(0)[0] == pytest.approx(-omega, rel=0.05)
    with pytest.raises(InputError, match="direction"):
        table.set_rate(10, "left")

"""The simulated flight controller applies written calibration parameters as PX4 and ArduPilot do.

The parameters are written through the real driver (PARAM_SET over MAVLink) and the
published HIGHRES_IMU is read back through it; they are the instance's *true* errors, so
what is left is the sensor's noise and what the firmware's model cannot hold (the
off-diagonal terms of the accelerometer's matrix, the relative scale change with
temperature). Tolerance on a mean of n samples: 5 N sqrt(fs / n) + 5 x the in-run bias
instability (tests/devices/test_mavlink.py's rule), the raw error before the write being
many times that. A wrong sign or unit in the simulator's correction (or in the export's
thermal conventions, which the thermal parameters here come from) leaves twice the error.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from imulab.app.exports import thermal as thermal_export
from imulab.devices import mavlink
from imulab.devices.manager import DeviceManager

FS = 100.0
N = 300  # samples per mean (3 s)


def _mean(dm, imu_id: str, n: int = N) -> tuple[np.ndarray, np.ndarray]:
    """Mean accel and gyro of the next ``n`` published samples (a fresh subscription)."""
    sub = dm.subscribe_queue(imu_id)
    try:
        blocks, k = [], 0
        while k < n:
            b = sub.queue.get(timeout=10)
            blocks.append(b)
            k += len(b)
    finally:
        sub.close()
    return np.vstack([b.accel for b in blocks]).mean(axis=0), np.vstack([b.gyro for b in blocks]).mean(axis=0)


def _tol(model):
    """5 sigma of a mean of N samples plus the in-run bias wander (accel, gyro)."""
    return tuple(5 * s.white * np.sqrt(FS / N) + 5 * s.bias_instability for s in (model.accel, model.gyro))


def _write(ln, params: dict):
    for name, value in params.items():
        w = ln.set_param(name, value)
        assert w.ok, (name, value, w.got)


def _static(autopilot: str, x) -> dict:
    """Offsets = the true bias, accel scales = 1 / the matrix's diagonal, in the firmware's names."""
    m = x.model
    sc = 1.0 / np.diag(m.accel.matrix)
    if autopilot == "px4":
        p = {f"CAL_ACC0_{a}OFF": m.accel.bias[i] for i, a in enumerate("XYZ")}
        p |= {f"CAL_ACC0_{a}SCALE": sc[i] for i, a in enumerate("XYZ")}
        p |= {f"CAL_GYRO0_{a}OFF": m.gyro.bias[i] for i, a in enumerate("XYZ")}
        return p
    p = {f"INS_ACCOFFS_{a}": m.accel.bias[i] for i, a in enumerate("XYZ")}
    p |= {f"INS_ACCSCAL_{a}": sc[i] for i, a in enumerate("XYZ")}
    p |= {f"INS_GYROFFS_{a}": m.gyro.bias[i] for i, a in enumerate("XYZ")}
    return p


def _thermal(autopilot: str, x, range_c) -> dict:
    """The truth's bias(T) as the export writes it (TC_* / INS_TCAL1_*), for instance 0."""
    t = x.thermal.bias_poly(x.model)
    th = {"reference_c": t["reference_c"], "range_c": list(range_c), "order": 3,
          "accel": {"bias_poly": t["accel_bias_poly"]}, "gyro": {"bias_poly": t["gyro_bias_poly"]}}
    if autopilot == "px4":
        p = {n: v for n, v, _ in thermal_export.px4_params(th)}
        p["TC_A0_ID"] = p["TC_G0_ID"] = x.devid  # PX4 compensates the sensor whose id is named
        return p
    return dict(thermal_export.ardupilot_params(th))


def _heat(fc, x, air_c: float):
    """The vehicle's air to ``air_c`` at once (the lags run 1e6 times faster), until the die has followed."""
    with fc._lock:  # as a simulated chamber does: the stream thread reads the lag too
        x.lag.at([fc.clock()])  # the old air up to now
        x.lag.ambient = lambda t, _c=float(air_c): _c
        x.lag.speed = 1e6
    time.sleep(0.2)  # past the 0.05 s step the air changed in (interpolated)
    with fc._lock:
        return float(x.die_c([fc.clock()])[0])


def _expected(fc, x, sc, die_c: float, with_bias: bool):
    """Noise-free reading of the bare sensor at ``die_c``, scaled by ``sc``, with or without its bias(T)."""
    f, w = fc.pose.inputs(np.array([fc.device_time()]))
    m, th = x.model, x.thermal
    sa, sg = th.scale_change([die_c])
    a = m.accel.deterministic(f)[0] - m.accel.bias + sa[0] * (m.accel.matrix @ f[0])
    g = m.gyro.deterministic(w, specific_force=f)[0] - m.gyro.bias + sg[0] * (m.gyro.matrix @ w[0])
    if with_bias:
        da, dg = th.offsets([die_c])
        a, g = a + m.accel.bias + da[0], g + m.gyro.bias + dg[0]
    return sc * a, g


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_written_offsets_scales_and_thermal_terms_flatten_the_published_data(autopilot):
    t_start = time.monotonic()
    with DeviceManager() as dm:
        devs, fc = mavlink.connect_simulated(dm, seed=11, autopilot=autopilot, imus=1, table=False)
        ln, imu_id, x = dm.stream(devs[0]["id"]), devs[1]["id"], fc.instances[0]
        tol_a, tol_g = _tol(x.model)
        die0 = fc.temperatures(0)["sensor_c"]
        # Before any write: the bare sensor (its bias is many times the tolerance).
        a, g = _mean(dm, imu_id)
        ea, eg = _expected(fc, x, 1.0, die0, with_bias=True)
        np.testing.assert_allclose(a, ea, atol=tol_a)
        np.testing.assert_allclose(g, eg, atol=tol_g)
        raw_a, raw_g = np.abs(x.model.accel.bias).max(), np.abs(x.model.gyro.bias).max()
        assert raw_a > 10 * tol_a  # (a MEMS gyro's bias is a few noise sigmas of a 3 s mean: see the probe)
        # Sign and unit of the gyro offsets: a known offset on top of the bias shifts the data by minus it.
        static = _static(autopilot, x)
        probe = np.array([0.02, -0.03, 0.05])  # rad/s, 10-25 x the tolerance
        gyro_names = [n for n in static if "GYR" in n]
        _write(ln, {n: static[n] + probe[i] for i, n in enumerate(gyro_names)})
        a, g = _mean(dm, imu_id)
        np.testing.assert_allclose(g, eg - x.model.gyro.bias - probe, atol=tol_g)
        # Static calibration: offsets and accel scales.
        _write(ln, static)
        sc = 1.0 / np.diag(x.model.accel.matrix)
        a, g = _mean(dm, imu_id)
        ea, eg = _expected(fc, x, sc, die0, with_bias=False)
        res_static = (np.abs(a - ea).max(), np.abs(g - eg).max())
        np.testing.assert_allclose(a, ea, atol=tol_a)
        np.testing.assert_allclose(g, eg, atol=tol_g)
        # Thermal compensation: hot, the bias change is there (the static offsets hold the bias at the
        # room's die temperature) until the thermal terms are written; then flat at both ends of the range.
        hot = _heat(fc, x, 45.0)
        a, g = _mean(dm, imu_id)
        da, dg = x.thermal.offsets([hot])
        ea, eg = _expected(fc, x, sc, hot, with_bias=False)
        np.testing.assert_allclose(a, ea + sc * da[0], atol=tol_a)
        np.testing.assert_allclose(g, eg + dg[0], atol=tol_g)
        heat = x.self_heat_c
        _write(ln, _thermal(autopilot, x, (15.0 + heat - 5.0, 45.0 + heat + 5.0)))
        for air in (45.0, 15.0):
            die = _heat(fc, x, air)
            a, g = _mean(dm, imu_id)
            ea, eg = _expected(fc, x, sc, die, with_bias=False)
            np.testing.assert_allclose(a, ea, atol=tol_a, err_msg=f"accel at {die:.1f} C")
            np.testing.assert_allclose(g, eg, atol=tol_g, err_msg=f"gyro at {die:.1f} C")
        change_a, change_g = np.abs(sc * da[0]).max(), np.abs(dg[0]).max()
        print(f"{autopilot}: raw bias {raw_a * 1e3:.1f} mm/s^2, {np.rad2deg(raw_g) * 3600:.0f} deg/h; after the "
              f"static write {res_static[0] * 1e3:.3f} mm/s^2, {np.rad2deg(res_static[1]) * 3600:.1f} deg/h "
              f"(tolerance {tol_a * 1e3:.3f}, {np.rad2deg(tol_g) * 3600:.1f}); thermal change at {hot:.1f} C "
              f"{change_a * 1e3:.2f} mm/s^2, {np.rad2deg(change_g) * 3600:.0f} deg/h flattened; {time.monotonic() - t_start:.1f} s")

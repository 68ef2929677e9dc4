"""Thermal-calibration exports: PX4 ``TC_A0_*``/``TC_G0_*``, ArduPilot ``INS_TCAL1_*``, our JSON.

Our model (docs/contract.md §2.2): ``bias_i(T) = sum_k c_ik (T - T0)^k`` (SI), and the
correction ``corrected = raw - bias(T)``.

PX4 (src/modules/temperature_compensation/TemperatureCompensation.cpp,
``calc_thermal_offsets_3D``): the temperature is clipped to
[TC_x0_TMIN, TC_x0_TMAX], ``dT = T - TC_x0_TREF`` and
``offset_i = X0_i + X1_i dT + X2_i dT^2 + X3_i dT^3``; the sensor driver then
applies ``corrected = (raw - thermal_offset - CAL_x0_OFF) * scale``
(src/lib/sensor_calibration/Accelerometer.hpp / Gyroscope.hpp ``Correct``:
``data - _thermal_offset - _offset``). So ``TC_A0_Xk_i = c_ik``,
``TREF = T0``, with the static CAL offsets left at zero (PX4 keeps the whole
bias in X0 once thermal compensation is on). The compensation is used only
for the sensor whose device id equals ``TC_A0_ID`` and only when
``TC_A_ENABLE`` / ``TC_G_ENABLE`` is 1 (parameter definitions in
src/modules/temperature_compensation/temp_comp_params_accel.c / _gyro.c).

ArduPilot (libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp,
``TCal::polynomial_eval`` and ``TCal::correct_sensor``): with T and the
offsets' calibration temperature ``cal_temp`` (INS_ACC1_CALTEMP /
INS_GYR1_CALTEMP) both clipped to [TMIN, TMAX] and ``tmid = (TMIN + TMAX)/2``,
``v -= P(T - tmid); v += P(cal_temp - tmid)`` with
``P(d) = (ACC1 + (ACC2 + ACC3 d) d) d * 1e-6`` (no constant term; the
parameters are the coefficients times 1e6, SI units); then the offsets
(``accel -= INS_ACCOFFS``, AP_InertialSensor_Backend.cpp
``_rotate_and_correct_accel``). The correction is skipped when
``tmid <= 0``. Hence: our polynomial re-expanded about ``tmid``
(:func:`imulab.core.thermal.reexpand`), ``INS_TCAL1_ACCk = d_k * 1e6``
(k = 1..3), ``CALTEMP = clip(T0)``, ``INS_ACCOFFS = bias(CALTEMP)``.
"""

from __future__ import annotations

import numpy as np

from ...core import thermal as core_thermal
from ...core.errors import InputError
from . import formats

PX4_INT32 = 6  # MAV_PARAM_TYPE_INT32
PX4_REAL32 = formats.PX4_REAL32
AP_SCALE = 1.0e6  # SCALE_FACTOR in AP_InertialSensor_tempcal.cpp


def _thermal(rec) -> dict:
    th = rec.thermal
    if not th:
        raise InputError("format", "this record has no thermal polynomials")
    return th


def _polys(th) -> tuple[np.ndarray, np.ndarray]:
    """(accel, gyro) coefficient arrays padded to order 3, (3, 4) each."""
    out = []
    for s in ("accel", "gyro"):
        c = np.asarray(th[s]["bias_poly"], dtype=float)
        pad = np.zeros((3, 4))
        pad[:, :c.shape[1]] = c
        out.append(pad)
    return out[0], out[1]


# --------------------------------------------------------------------------- PX4
def px4_params(th: dict) -> list[tuple[str, float, int]]:
    """(name, value, type) of PX4's thermal parameters for instance 0."""
    a, g = _polys(th)
    t0 = float(th["reference_c"])
    lo, hi = map(float, th["range_c"])
    out: list[tuple[str, float, int]] = [("TC_A_ENABLE", 1, PX4_INT32), ("TC_A0_ID", 0, PX4_INT32)]
    for k in range(4):
        out += [(f"TC_A0_X{k}_{i}", a[i, k], PX4_REAL32) for i in range(3)]
    out += [("TC_A0_TREF", t0, PX4_REAL32), ("TC_A0_TMIN", lo, PX4_REAL32), ("TC_A0_TMAX", hi, PX4_REAL32)]
    out += [("TC_G_ENABLE", 1, PX4_INT32), ("TC_G0_ID", 0, PX4_INT32)]
    for k in range(4):
        out += [(f"TC_G0_X{k}_{i}", g[i, k], PX4_REAL32) for i in range(3)]
    out += [("TC_G0_TREF", t0, PX4_REAL32), ("TC_G0_TMIN", lo, PX4_REAL32), ("TC_G0_TMAX", hi, PX4_REAL32)]
    out += [(f"CAL_ACC0_{a_}OFF", 0.0, PX4_REAL32) for a_ in "XYZ"]
    out += [(f"CAL_GYRO0_{a_}OFF", 0.0, PX4_REAL32) for a_ in "XYZ"]
    return out


@formats.writer("px4", "thermal")
def render_px4(rec) -> bytes:
    th = _thermal(rec)
    # Free text (serial, model, names) only through the format's own escaping rule.
    lines = formats._comments(formats.escape_px4, "#",
                              formats._header_lines(rec, "PX4 thermal compensation (QGroundControl .params)"))
    lines += [
        "# PX4 (TemperatureCompensation::calc_thermal_offsets_3D) clips T to [TMIN, TMAX], dT = T - TREF,",
        "#   offset = X0 + X1 dT + X2 dT^2 + X3 dT^3 per axis, and the driver applies raw - offset - CAL_x0_OFF:",
        "#   Xk = imulab bias_poly c_k (m/s^2, rad/s), TREF = imulab reference_c; CAL_ACC0/GYRO0 offsets are 0",
        "#   because X0 carries the bias at TREF.",
        f"# Order {th['order']} (higher coefficients 0); calibrated over {th['range_c'][0]:.2f}..{th['range_c'][1]:.2f} C.",
        "# TC_A0_ID / TC_G0_ID are 0: PX4 compensates only the sensor whose device id matches; set them to the",
        "#   device ids of this unit's accelerometer and gyroscope on the vehicle.",
        "#", "# Vehicle-Id\tComponent-Id\tName\tValue\tType",
    ]
    for name, v, typ in px4_params(th):
        val = str(int(v)) if typ == PX4_INT32 else formats._f32(v)
        lines.append(f"1\t1\t{name}\t{val}\t{typ}")
    return ("\n".join(lines) + "\n").encode()


def px4_apply(params: dict, sensor: str, temperature_c, raw) -> np.ndarray:
    """PX4's arithmetic (float32, as on the vehicle): ``raw - offset(T) - CAL offset``."""
    p = "A" if sensor == "accel" else "G"
    cal = "ACC0" if sensor == "accel" else "GYRO0"
    f = np.float32
    tref, tmin, tmax = (f(params[f"TC_{p}0_{n}"]) for n in ("TREF", "TMIN", "TMAX"))
    t = np.asarray(temperature_c, dtype=np.float32)
    dt = np.where(t > tmax, tmax - tref, np.where(t < tmin, tmin - tref, t - tref)).astype(np.float32)
    dt2, dt3 = dt * dt, dt * dt * dt
    out = np.asarray(raw, dtype=np.float32).copy()
    for i in range(3):
        x = [f(params[f"TC_{p}0_X{k}_{i}"]) for k in range(4)]
        off = x[0] + x[1] * dt + x[2] * dt2 + x[3] * dt3
        out[:, i] = out[:, i] - off - f(params.get(f"CAL_{cal}_{'XYZ'[i]}OFF", 0.0))
    return out


# --------------------------------------------------------------------------- ArduPilot
def ardupilot_params(th: dict) -> list[tuple[str, float]]:
    a, g = _polys(th)
    t0 = float(th["reference_c"])
    lo, hi = map(float, th["range_c"])
    tmid = 0.5 * (lo + hi)
    if tmid <= 0:
        raise InputError("format", f"ArduPilot skips its temperature correction when (TMIN + TMAX) / 2 <= 0 C "
                                   f"(its TCal correct sensor step); this calibration covers {lo:.1f}..{hi:.1f} C, middle "
                                   f"{tmid:.1f} C. Extend the range upwards (recalibrate) to use it on ArduPilot")
    da = core_thermal.reexpand(a, t0, tmid)
    dg = core_thermal.reexpand(g, t0, tmid)
    caltemp = float(np.clip(t0, lo, hi))
    offs_a = core_thermal.poly_eval(a, caltemp - t0)[0]
    offs_g = core_thermal.poly_eval(g, caltemp - t0)[0]
    if np.any(np.abs(offs_a) > 3.5):
        raise InputError("format", f"ArduPilot accepts INS_ACCOFFS_* within +-3.5 m/s^2; the bias at {caltemp:.1f} C "
                                   f"is {', '.join(f'{b:.4g}' for b in offs_a)} m/s^2")
    out: list[tuple[str, float]] = [("INS_TCAL1_ENABLE", 1), ("INS_TCAL1_TMIN", lo), ("INS_TCAL1_TMAX", hi)]
    for k in (1, 2, 3):
        out += [(f"INS_TCAL1_ACC{k}_{x}", da[i, k] * AP_SCALE) for i, x in enumerate("XYZ")]
    for k in (1, 2, 3):
        out += [(f"INS_TCAL1_GYR{k}_{x}", dg[i, k] * AP_SCALE) for i, x in enumerate("XYZ")]
    out += [("INS_ACC1_CALTEMP", caltemp), ("INS_GYR1_CALTEMP", caltemp)]
    out += [(f"INS_ACCOFFS_{x}", offs_a[i]) for i, x in enumerate("XYZ")]
    out += [(f"INS_GYROFFS_{x}", offs_g[i]) for i, x in enumerate("XYZ")]
    return out


@formats.writer("ardupilot", "thermal")
def render_ardupilot(rec) -> bytes:
    th = _thermal(rec)
    params = ardupilot_params(th)
    lo, hi = map(float, th["range_c"])
    lines = formats._comments(formats.escape_ardupilot, "#",
                              formats._header_lines(rec, "ArduPilot temperature calibration (.param)"))
    lines += [
        "# ArduPilot (TCal::correct_sensor) clips T and CALTEMP to [TMIN, TMAX], tmid = (TMIN + TMAX) / 2, and",
        "#   applies v -= P(T - tmid) - P(CALTEMP - tmid), P(d) = (C1 + (C2 + C3 d) d) d * 1e-6, then the offsets:",
        f"#   INS_TCAL1_ACCk / GYRk = 1e6 x the imulab polynomial re-expanded about tmid = {0.5 * (lo + hi):.3f} C;",
        "#   INS_ACCOFFS / INS_GYROFFS = the bias at CALTEMP (= imulab reference_c within the range).",
        "# ArduPilot re-measures INS_GYROFFS (and GYR1_CALTEMP) at boot unless INS_GYR_CAL = 0; an accel",
        "#   calibration on the vehicle rewrites INS_ACCOFFS and ACC1_CALTEMP consistently with these terms.",
        "# First IMU (TCAL1); rename to INS_TCAL2_ / INS_ACC2OFFS_ / INS_ACC2_CALTEMP for the second.",
    ]
    lines += [f"{name},{int(v) if name.endswith('ENABLE') else formats._f32(v)}" for name, v in params]
    return ("\n".join(lines) + "\n").encode()


def ardupilot_apply(params: dict, sensor: str, temperature_c, raw) -> np.ndarray:
    """ArduPilot's arithmetic (float32): tcal correction, then the offsets."""
    f = np.float32
    p = "ACC" if sensor == "accel" else "GYR"
    tmin, tmax = f(params["INS_TCAL1_TMIN"]), f(params["INS_TCAL1_TMAX"])
    cal_temp = f(params[f"INS_{'ACC1' if sensor == 'accel' else 'GYR1'}_CALTEMP"])
    offs = "INS_ACCOFFS" if sensor == "accel" else "INS_GYROFFS"
    t = np.clip(np.asarray(temperature_c, dtype=np.float32), tmin, tmax)
    cal_temp = np.clip(cal_temp, tmin, tmax)
    tmid = f((tmax + tmin) * f(0.5))
    out = np.asarray(raw, dtype=np.float32).copy()
    if int(params.get("INS_TCAL1_ENABLE", 0)) != 1 or tmid <= 0:
        return out - np.array([f(params[f"{offs}_{x}"]) for x in "XYZ"], dtype=np.float32)
    for i, x in enumerate("XYZ"):
        c = [f(params[f"INS_TCAL1_{p}{k}_{x}"]) for k in (1, 2, 3)]

        def poly(d):
            return (c[0] + (c[1] + c[2] * d) * d) * d * f(1e-6)
        out[:, i] = out[:, i] - poly(t - tmid) + poly(cal_temp - tmid) - f(params[f"{offs}_{x}"])
    return out


# --------------------------------------------------------------------------- JSON
@formats.document("thermal")
def reference_document(rec) -> dict:
    th = _thermal(rec)
    base = formats.reference_document(rec)
    for k in ("model", "correction", "parameters", "uncertainty"):
        base.pop(k, None)
    base["model"] = ("bias_i(T) = sum_k c_ik (T - reference_c)^k per axis (accel m/s^2, gyro rad/s; gravity of the "
                     "face removed); scale_i(T) likewise where opposite faces were captured")
    base["correction"] = "corrected = raw - bias(clip(T, range_c))"
    base["parameters"] = {k: th[k] for k in ("reference_c", "range_c", "order", "accel", "gyro")}
    base["uncertainty"] = {**rec.uncertainty, "coverage": "1 sigma (k = 1)"}
    base["quantity"] = "acceleration and angular rate bias against temperature"
    base["units"] = {"accel.bias_poly": "m/s^2 per C^k", "gyro.bias_poly": "rad/s per C^k",
                     "accel.scale_poly": "1 per C^k", "reference_c": "C", "range_c": "C"}
    return base

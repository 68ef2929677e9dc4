"""Thermal-calibration exports: PX4 ``TC_A0_*``/``TC_G0_*``, ArduPilot ``INS_TCAL1_*``, our JSON.

Our model (docs/contract.md §2.2): ``bias_i(T) = sum_k c_ik (T - T0)^k`` (SI), and the
correction ``corrected = raw - bias(T)``.

PX4 (src/modules/temperature_compensation/TemperatureCompensation.cpp,
``calc_thermal_offsets_3D``): the temperature is clipped to
[TC_x0_TMIN, TC_x0_TMAX], ``dT = T - TC_x0_TREF`` and
``offset_i = X0_i + X1_i dT + X2_i dT^2 + X3_i dT^3``; the sensor driver then
applies ``corrected = (raw - thermal_offset - CAL_x0_OFF) * scale``
(src/lib/sensor_calibration/Accelerometer.hpp / Gyroscope.hpp ``Correct``:
``data - _thermal_offset - _offset``), and PX4's own accel and gyro
calibrations average ``raw - thermal_offset``, so ``CAL_x0_OFF`` is what remains
after the thermal term. The two add up, so the constant must be in one of them
only: ours is in the static offset (docs/vehicles.md §3.1). So ``TC_A0_Xk_i``
(k >= 1) = our polynomial about ``TREF``, ``X0`` such that the thermal offset is
0 at TREF, and ``CAL_ACC0_xOFF`` = bias(TREF) (or, written into a vehicle that
holds a six-face calibration, its offsets kept: :mod:`imulab.app.vehicles.compose`). The compensation is used only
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
def _zero_at(poly: np.ndarray, t0: float, tref: float, lo: float, hi: float) -> np.ndarray:
    """PX4's X0..X3 (3, 4) of ``poly`` (about ``t0``): ``sum_k X_k (clip(T) - tref)^k = p(clip T) - p(clip tref)``.

    The thermal term is zero at the reference temperature (docs/vehicles.md §3.1: the static
    offset owns the constant), also when ``tref`` lies outside [lo, hi], where PX4 evaluates
    ``dT = clip(tref) - tref`` (TemperatureCompensation's clip is on T, not on TREF).
    """
    x = core_thermal.reexpand(poly, t0, tref)
    x[:, 0] = 0.0
    x[:, 0] = -core_thermal.poly_eval(x, float(np.clip(tref, lo, hi)) - tref)[0]
    return x


def px4_params(th: dict, tref: float | None = None, offsets: bool = True) -> list[tuple[str, float, int]]:
    """(name, value, type) of PX4's thermal parameters for instance 0.

    ``tref``: the reference temperature, where the thermal term is zero (default the fit's
    ``reference_c``). ``offsets``: also write the static offsets ``CAL_ACC0_xOFF`` /
    ``CAL_GYRO0_xOFF`` = bias(clip(tref)), the constant (a vehicle holding no static
    calibration); False when a six-face / rate-table calibration in force owns it.
    """
    a, g = _polys(th)
    t0 = float(th["reference_c"])
    lo, hi = map(float, th["range_c"])
    tref = t0 if tref is None else float(tref)
    out: list[tuple[str, float, int]] = []
    for s, poly in (("A", a), ("G", g)):
        x = _zero_at(poly, t0, tref, lo, hi)
        out += [(f"TC_{s}_ENABLE", 1, PX4_INT32), (f"TC_{s}0_ID", 0, PX4_INT32)]
        for k in range(4):
            out += [(f"TC_{s}0_X{k}_{i}", x[i, k], PX4_REAL32) for i in range(3)]
        out += [(f"TC_{s}0_TREF", tref, PX4_REAL32), (f"TC_{s}0_TMIN", lo, PX4_REAL32),
                (f"TC_{s}0_TMAX", hi, PX4_REAL32)]
    if offsets:
        at = float(np.clip(tref, lo, hi)) - t0
        for cal, poly in (("ACC0", a), ("GYRO0", g)):
            b = core_thermal.poly_eval(poly, at)[0]
            out += [(f"CAL_{cal}_{x_}OFF", b[i], PX4_REAL32) for i, x_ in enumerate("XYZ")]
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
        "#   Xk = imulab bias_poly about TREF = imulab reference_c, X0 such that the thermal offset is 0 at TREF;",
        "#   CAL_ACC0/GYRO0 xOFF = the bias at TREF (the static offset owns the constant).",
        "# On a vehicle that holds a six-face or gyro calibration, let the workbench write this one instead",
        "#   (it keeps those offsets and refers the thermal terms to their temperature); this file replaces them.",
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
def ardupilot_params(th: dict, offsets: bool = True) -> list[tuple[str, float]]:
    """(name, value) of ArduPilot's temperature calibration for the first IMU.

    ``offsets``: also write ``INS_ACC1_CALTEMP`` / ``INS_GYR1_CALTEMP`` = clip(reference_c) and the
    offsets = bias there (a vehicle holding no static calibration). False when a six-face /
    gyro calibration in force owns the constant: its offsets and CALTEMP stay, and ArduPilot's
    ``P(T) - P(CALTEMP)`` refers these terms to them (docs/vehicles.md §3.1).
    """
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
    if offsets and np.any(np.abs(offs_a) > 3.5):
        raise InputError("format", f"ArduPilot accepts INS_ACCOFFS_* within +-3.5 m/s^2; the bias at {caltemp:.1f} C "
                                   f"is {', '.join(f'{b:.4g}' for b in offs_a)} m/s^2")
    out: list[tuple[str, float]] = [("INS_TCAL1_ENABLE", 1), ("INS_TCAL1_TMIN", lo), ("INS_TCAL1_TMAX", hi)]
    for k in (1, 2, 3):
        out += [(f"INS_TCAL1_ACC{k}_{x}", da[i, k] * AP_SCALE) for i, x in enumerate("XYZ")]
    for k in (1, 2, 3):
        out += [(f"INS_TCAL1_GYR{k}_{x}", dg[i, k] * AP_SCALE) for i, x in enumerate("XYZ")]
    if offsets:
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
        "# On a vehicle that holds a six-face or gyro calibration, load only the INS_TCAL1_* lines (its offsets",
        "#   and CALTEMP then stay, and ArduPilot refers these terms to them), or let the workbench write it.",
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

"""How PX4 and ArduPilot apply their IMU calibration parameters to the sensor data (for the simulated FC).

Both firmwares correct each IMU sample as an affine map per axis,
``corrected = s * (raw - c(T))`` (float32 on the vehicle), with ``c`` the
static offset plus, when enabled, a temperature term evaluated at the die
temperature ``T``:

PX4 (src/lib/sensor_calibration/Accelerometer.hpp / Gyroscope.hpp ``Correct``
and src/modules/temperature_compensation ``calc_thermal_offsets_3D``)::

    corrected = (raw - thermal_offset(T) - CAL_ACCn_xOFF) * CAL_ACCn_xSCALE
    thermal_offset_i(T) = X0_i + X1_i dT + X2_i dT^2 + X3_i dT^3,
    dT = clip(T, TMIN, TMAX) - TREF

The static calibration is used for the sensor whose device id is in a slot's
``CAL_ACCs_ID`` / ``CAL_GYROs_ID``, the thermal one when ``TC_A_ENABLE`` /
``TC_G_ENABLE`` is 1 and a slot's ``TC_As_ID`` / ``TC_Gs_ID`` holds the id
(each firmware searches its slots by id). The gyro has no scale.

ArduPilot (libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp
``TCal::correct_sensor``, then AP_InertialSensor_Backend.cpp
``_rotate_and_correct_accel``)::

    v -= P(clip(T) - tmid) - P(clip(CALTEMP) - tmid)   (INS_TCALn_ENABLE = 1, tmid > 0)
    P(d) = (C1 + (C2 + C3 d) d) d * 1e-6,  tmid = (TMIN + TMAX) / 2
    accel = (v - INS_ACCnOFFS) * INS_ACCnSCAL;  gyro = v - INS_GYRnOFFS

Every ArduPilot message (HIGHRES_IMU, SCALED_IMU*, RAW_IMU) carries the
corrected data; PX4's HIGHRES_IMU and SCALED_IMU* do, its RAW_IMU does not.
"""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np

__all__ = ["correction", "px4_thermal_offset"]

_F = np.float32
_AP_INV_SCALE = _F(1e-6)  # ArduPilot stores the TCAL coefficients times 1e6


def _px4_slot(get: Callable, prefix: str, devid: int, slots: int = 4) -> int | None:
    """The slot whose ``{prefix}{s}_ID`` holds ``devid`` (PX4 looks a calibration up by the sensor's id)."""
    for s in range(slots):
        v = get(f"{prefix}{s}_ID")
        if v is not None and int(v) == int(devid):
            return s
    return None


def _px4_thermal(get: Callable, sensor: str, devid: int, die_c: np.ndarray) -> np.ndarray:
    """PX4's thermal offset (n, 3), float32: ``X0 + X1 dT + X2 dT^2 + X3 dT^3`` with T clipped to the range."""
    out = np.zeros((len(die_c), 3), dtype=_F)
    if int(get(f"TC_{sensor}_ENABLE") or 0) != 1:
        return out
    s = _px4_slot(get, f"TC_{sensor}", devid)
    if s is None:
        return out
    p = f"TC_{sensor}{s}_"
    tref, tmin, tmax = (_F(get(p + n)) for n in ("TREF", "TMIN", "TMAX"))
    dt = (np.clip(die_c.astype(_F), tmin, tmax) - tref).astype(_F)
    for i in range(3):
        x = [_F(get(f"{p}X{k}_{i}")) for k in range(4)]
        out[:, i] = x[0] + x[1] * dt + x[2] * dt * dt + x[3] * dt * dt * dt
    return out


def px4_thermal_offset(params: Mapping[str, float], sensor: str, devid: int, die_c) -> np.ndarray:
    """PX4's thermal offset (n, 3) in force for sensor ``devid`` (``sensor`` "A" accel, "G" gyro); 0 when off.

    What PX4's own calibrations subtract from the samples they average, so that
    ``CAL_ACCn_xOFF`` is what remains after it (commander's accelerometer / gyro calibration).
    """
    return _px4_thermal(params.get, sensor, devid, np.atleast_1d(np.asarray(die_c, dtype=float)))


def _px4(get: Callable, index: int, devid: int, die_c: np.ndarray):
    sa = _px4_slot(get, "CAL_ACC", devid)
    sg = _px4_slot(get, "CAL_GYRO", devid)
    off_a = np.array([_F(get(f"CAL_ACC{sa}_{a}OFF")) for a in "XYZ"], dtype=_F) if sa is not None else np.zeros(3, _F)
    sc_a = np.array([_F(get(f"CAL_ACC{sa}_{a}SCALE")) for a in "XYZ"], dtype=_F) if sa is not None else np.ones(3, _F)
    off_g = np.array([_F(get(f"CAL_GYRO{sg}_{a}OFF")) for a in "XYZ"], dtype=_F) if sg is not None else np.zeros(3, _F)
    c_a = _px4_thermal(get, "A", devid, die_c) + off_a
    c_g = _px4_thermal(get, "G", devid, die_c) + off_g
    return c_a, sc_a, c_g


def _ap_tcal(get: Callable, n: int, sensor: str, cal_temp: float, die_c: np.ndarray) -> np.ndarray:
    """What ArduPilot's TCal subtracts (n, 3): ``P(T - tmid) - P(CALTEMP - tmid)``, or 0 when off."""
    out = np.zeros((len(die_c), 3), dtype=_F)
    t = f"INS_TCAL{n}_"
    if int(get(t + "ENABLE") or 0) != 1:
        return out
    tmin, tmax = _F(get(t + "TMIN")), _F(get(t + "TMAX"))
    tmid = _F((tmax + tmin) * _F(0.5))
    if tmid <= 0:  # ArduPilot skips the correction (its TCal::correct_sensor)
        return out
    d = (np.clip(die_c.astype(_F), tmin, tmax) - tmid).astype(_F)
    dc = _F(np.clip(_F(cal_temp), tmin, tmax) - tmid)
    for i, a in enumerate("XYZ"):
        c1, c2, c3 = (_F(get(f"{t}{sensor}{k}_{a}")) for k in (1, 2, 3))
        out[:, i] = ((c1 + (c2 + c3 * d) * d) * d - (c1 + (c2 + c3 * dc) * dc) * dc) * _AP_INV_SCALE
    return out


def _ardupilot(get: Callable, index: int, devid: int, die_c: np.ndarray):
    k = "" if index == 0 else str(index + 1)
    n = index + 1
    off_a = np.array([_F(get(f"INS_ACC{k}OFFS_{a}")) for a in "XYZ"], dtype=_F)
    sc_a = np.array([_F(get(f"INS_ACC{k}SCAL_{a}")) for a in "XYZ"], dtype=_F)
    off_g = np.array([_F(get(f"INS_GYR{k}OFFS_{a}")) for a in "XYZ"], dtype=_F)
    c_a = _ap_tcal(get, n, "ACC", get(f"INS_ACC{n}_CALTEMP"), die_c) + off_a
    c_g = _ap_tcal(get, n, "GYR", get(f"INS_GYR{n}_CALTEMP"), die_c) + off_g
    return c_a, sc_a, c_g


def correction(autopilot: str, params: Mapping[str, float], index: int, devid: int, die_c) -> tuple:
    """The firmware's correction of IMU instance ``index`` at die temperatures ``die_c``.

    Returns ``(c_a, s_a, c_g)``: the accel offset (n, 3), accel scale (3,) and gyro
    offset (n, 3), all float32, so that ``accel = (raw - c_a) * s_a`` and
    ``gyro = raw - c_g`` (module docstring; ``params`` maps name -> value).
    """
    die = np.atleast_1d(np.asarray(die_c, dtype=float))
    fn = _px4 if autopilot == "px4" else _ardupilot
    return fn(params.get, index, devid, die)

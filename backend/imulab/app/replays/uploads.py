"""Replay inputs from files: a capture CSV and an NMEA log with receive times."""

from __future__ import annotations

import numpy as np

from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from ...core import capture_csv
from ...core.errors import InputError
from .schemas import ReplayCreate

def parse_capture_csv(data: bytes) -> np.ndarray:
    """``(n, 7)`` rows t, ax..gz of a capture CSV (:mod:`imulab.core.capture_csv`), errors naming ``imu``."""
    return capture_csv.read(data, field="imu").rows


def parse_nmea_log(data: bytes) -> list[list]:
    out = []
    for i, raw in enumerate(data.decode("ascii", errors="replace").splitlines()):
        line = raw.replace("\x00", "").strip()  # NULs are line noise (a receiver powering up), never a sentence
        if not line or line.startswith("#"):
            continue
        sep = line.find(",") if line.find(",") != -1 and line.find(",") < line.find("$") else line.find(" ")
        if sep <= 0 or "$" not in line:
            raise InputError(f"nmea[{i}]", "each line must be 't,sentence' with t the receive time on the IMU clock")
        try:
            t = float(line[:sep])
        except ValueError:
            raise InputError(f"nmea[{i}]", f"receive time {line[:sep]!r} is not a number") from None
        out.append([t, line[sep + 1:].strip()])
    return out


def body_from_files(imu: bytes, nmea: bytes, *, lat_deg, lon_deg, alt_m, yaw_deg, static_s, compare,
                    name, unit=None, apply_calibration=False) -> tuple[ReplayCreate, np.ndarray]:
    """The request of an upload (its IMU samples apart, already parsed: (n, 7))."""
    rows = parse_capture_csv(imu)
    dt = np.diff(rows[:, 0])
    rate = float(1.0 / np.median(dt)) if len(dt) else None
    initial = {"lat_deg": lat_deg, "lon_deg": lon_deg, "alt_m": alt_m}
    if yaw_deg is not None:
        initial["yaw_deg"] = yaw_deg
    try:
        body = ReplayCreate.model_validate({"imu": {"rate_hz": rate, "samples": []}, "nmea": parse_nmea_log(nmea),
                                            "initial": initial, "static_s": static_s, "compare": compare,
                                            "name": name, "unit": unit,
                                            "apply_calibration": apply_calibration})
    except ValidationError as exc:  # a form field out of range: the same 422 as a bad JSON body
        raise RequestValidationError(exc.errors(include_url=False)) from None
    return body, rows

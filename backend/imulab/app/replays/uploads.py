"""Replay inputs from files: a capture CSV and an NMEA log with receive times."""

from __future__ import annotations

import io

import numpy as np

from ...core.errors import InputError

CSV_HEADER = ["t", "ax", "ay", "az", "gx", "gy", "gz"]


def parse_capture_csv(data: bytes) -> np.ndarray:
    text = data.decode("utf-8", errors="replace")
    first = text.split("\n", 1)[0].strip().lower().replace(" ", "")
    if first.split(",") != CSV_HEADER:
        raise InputError("imu", f"expected the header {','.join(CSV_HEADER)} (as `imulab capture` writes), "
                                f"got {first[:60]!r}")
    try:
        rows = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError("imu", f"could not read the CSV: {exc}") from None
    if rows.shape[1] != 7:
        raise InputError("imu", f"expected 7 columns, got {rows.shape[1]}")
    return rows


def parse_nmea_log(data: bytes) -> list[list]:
    out = []
    for i, raw in enumerate(data.decode("ascii", errors="replace").splitlines()):
        line = raw.strip()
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


def body_from_files(imu: bytes, nmea: bytes, *, lat_deg, lon_deg, alt_m, yaw_deg, static_s, compare, name) -> dict:
    rows = parse_capture_csv(imu)
    dt = np.diff(rows[:, 0])
    rate = float(1.0 / np.median(dt)) if len(dt) else None
    initial = {"lat_deg": lat_deg, "lon_deg": lon_deg, "alt_m": alt_m}
    if yaw_deg is not None:
        initial["yaw_deg"] = yaw_deg
    return {"imu": {"rate_hz": rate, "samples": rows}, "nmea": parse_nmea_log(nmea), "initial": initial,
            "static_s": static_s, "compare": compare, "name": name}

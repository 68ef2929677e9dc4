from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidatorFunctionWrapHandler, WrapValidator

Vector = list[float]
Matrix = list[list[float]]


def _matrix_as_is(value, handler: ValidatorFunctionWrapHandler):
    """A float64 (rows, k) array (a matrix the request parser read straight into numpy,
    :mod:`imulab.app.jsonarrays`) passes as it is; anything else is validated as a list of lists."""
    if isinstance(value, np.ndarray) and value.ndim == 2 and value.dtype == np.float64:
        return value
    return handler(value)


#: ``[[x, y, z], ...]``: in the schema a list of lists of numbers; in Python a list of lists or an array.
Samples = Annotated[list[list[float]], WrapValidator(_matrix_as_is)]


class AccelCalibrationCreate(BaseModel):
    """Six static captures, one per face; labels name the axis that points UP."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"example": {
        "rate_hz": 200.0, "units": "m/s^2", "latitude_deg": 48.1,
        "faces": {"+x": [[9.81, 0.01, 0.02]], "-x": [[-9.80, 0.0, 0.01]], "+y": [[0.0, 9.8, 0.0]],
                  "-y": [[0.0, -9.8, 0.0]], "+z": [[0.0, 0.0, 9.8]], "-z": [[0.0, 0.0, -9.8]]}}})

    rate_hz: float = Field(gt=0, le=100_000, description="Sample rate of every capture, Hz")
    units: Literal["m/s^2", "g", "counts"] = Field(description="Units of the samples as sent; converted once to SI")
    gravity: float | None = Field(None, gt=9.7, lt=9.9, description="Local gravity, m/s^2 (else from latitude, else 9.80665)")
    latitude_deg: float | None = Field(None, ge=-90, le=90)
    altitude_m: float | None = Field(None, ge=-500, le=10_000)
    faces: dict[str, Samples] = Field(description="+x -x +y -y +z -z -> [[ax, ay, az], ...]")
    extra: list[Samples] | None = Field(None, description="Optional further static positions (nine or more in all "
                                                          "enable the ellipsoid fit)")
    temperature_c: float | None = Field(None, ge=-80, le=150, description="The sensor's (die) temperature during "
                                        "the captures, C (optional): written with the offsets into a vehicle "
                                        "(ArduPilot INS_ACCn_CALTEMP) so that a thermal calibration composes with them")


class RateCase(BaseModel):
    """One rate-table case: the unit at roll/pitch on a table turning at ``rpm``."""

    model_config = ConfigDict(extra="forbid")

    roll_deg: float = Field(0.0, ge=-180, le=180)
    pitch_deg: float = Field(0.0, ge=-90, le=90)
    rpm: float = Field(description="Table rate, revolutions per minute (> 0)")
    direction: str = Field(description='"cw" or "ccw" seen from above (ccw = positive about up)')
    samples: Samples = Field(description="[[wx, wy, wz], ...] in `units`")


class GyroCalibrationCreate(BaseModel):
    """Rate-table captures: the study's 24 cases or any set that determines the model."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(gt=0, le=100_000)
    units: Literal["rad/s", "deg/s"]
    latitude_deg: float | None = Field(None, ge=-90, le=90, description="Removes Earth's vertical rate from the reference")
    gravity: float | None = Field(None, gt=9.7, lt=9.9)
    cases: list[RateCase] = Field(min_length=1)
    require_pairs: bool = Field(True, description="The study's report needs every case's cw/ccw partner (a case "
                                                  "without one is refused); false accepts any set that determines "
                                                  "the model and reports only the complete pairs")
    temperature_c: float | None = Field(None, ge=-80, le=150, description="The sensor's (die) temperature during "
                                        "the captures, C (optional): written with the offsets into a vehicle "
                                        "(ArduPilot INS_ACCn_CALTEMP) so that a thermal calibration composes with them")


class ThermalSegmentIn(BaseModel):
    """One capture at rest while the temperature changes: one temperature per sample."""

    model_config = ConfigDict(extra="forbid")

    face: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = Field(
        "-z", description="The sensor axis that points UP during this segment (gravity of the face is removed)")
    temperature_c: list[float] = Field(min_length=2, description="The unit's temperature, C, one per sample")
    samples: Samples = Field(min_length=2, description="[[ax, ay, az, gx, gy, gz], ...] in accel_units / gyro_units")


class ThermalCalibrationCreate(BaseModel):
    """Bias against temperature (and scale, where opposite faces are captured), per axis."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"example": {
        "rate_hz": 10.0, "accel_units": "m/s^2", "gyro_units": "rad/s", "reference_c": 25.0,
        "segments": [{"face": "-z", "temperature_c": [-10.0, -10.0],
                      "samples": [[0.01, -0.02, -9.79, 0.001, 0.002, -0.001]] * 2}]}})

    rate_hz: float = Field(gt=0, le=100_000, description="Sample rate of every segment, Hz")
    accel_units: Literal["m/s^2", "g"] = Field(description="Units of ax, ay, az as sent")
    gyro_units: Literal["rad/s", "deg/s"] = Field(description="Units of gx, gy, gz as sent")
    reference_c: float | None = Field(None, ge=-80, le=150, description="Reference temperature T0 of the "
                                      "polynomials, C (default: the middle of the range covered)")
    gravity: float | None = Field(None, gt=9.7, lt=9.9, description="Local gravity, m/s^2 (else from latitude, "
                                  "else 9.80665)")
    latitude_deg: float | None = Field(None, ge=-90, le=90)
    altitude_m: float | None = Field(None, ge=-500, le=10_000)
    max_order: int = Field(3, ge=0, le=3, description="Highest polynomial order tried (the firmwares store 3)")
    order: int | None = Field(None, ge=0, le=3, description="Force this order instead of cross-validation")
    block_s: float = Field(10.0, gt=0, le=3600, description="Averaging block for the order choice and the checks, s")
    chunk_s: float = Field(1200.0, gt=0, le=86400, description="Chunks whose means are fitted, s")
    segments: list[ThermalSegmentIn] = Field(min_length=1)


class CapturePublic(BaseModel):
    id: int
    label: str
    rate_hz: float
    units: str
    n_samples: int
    n_channels: int
    sha256: str
    status: str


class CalibrationPublic(BaseModel):
    """A stored calibration. ``details`` holds the solver's per-face / per-case report."""

    model_config = ConfigDict(extra="allow")

    id: int
    unit: str
    kind: Literal["accel", "gyro", "thermal"]
    revision: int
    status: str
    method: str
    bias: Vector | None = Field(None, description="accel/gyro (thermal: see accel.bias_poly, gyro.bias_poly)")
    matrix: Matrix | None = None
    scale: Vector | None = None
    misalignment: Matrix | None = None
    uncertainty: dict
    checks: list[dict]
    conditions: dict
    details: dict
    inputs_sha256: str
    captures: list[CapturePublic] = []
    created_by: str
    created_at: datetime
    approved_by: str | None = None
    approved_at: datetime | None = None
    passed: bool = True

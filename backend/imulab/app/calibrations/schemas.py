from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Vector = list[float]
Matrix = list[list[float]]
Samples = list[list[float]]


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
    kind: Literal["accel", "gyro"]
    revision: int
    status: str
    method: str
    bias: Vector
    matrix: Matrix
    scale: Vector
    misalignment: Matrix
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

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RecordingCreate(BaseModel):
    """Record a connected IMU for ``seconds`` (the samples of ``seconds * rate_hz`` records)."""

    model_config = ConfigDict(extra="forbid")

    device: str = Field(..., min_length=1, max_length=64, description="Device id from GET /api/devices (an IMU)")
    seconds: float = Field(..., gt=0, le=86_400, description="Duration, s (at most 24 h)")
    label: str = Field("recording", min_length=1, max_length=64, description="What this record is (e.g. 'static +z')")


class RecordingPublic(BaseModel):
    """A recording and its progress. ``samples``, ``chunks``, ``gaps`` and ``missing`` count committed data."""

    id: int
    unit: str
    device: str
    device_serial: str | None
    device_model: str
    simulated: bool
    label: str
    rate_hz: float
    seconds: float
    target_samples: int
    status: Literal["recording", "complete", "interrupted"]
    end_reason: str | None
    samples: int = Field(description="Samples in committed chunks")
    buffered: int = Field(0, description="Samples received but not committed yet (at most ~1 s)")
    chunks: int
    gaps: int = Field(description="Places where records are missing (timer steps, unit restarts)")
    missing: int = Field(description="Records missing inside the recording (from the device timer)")
    discarded_bytes: int
    duration_s: float = Field(description="samples / rate_hz")
    progress: float = Field(description="samples / target_samples")
    capture_id: int | None
    columns: list[str] = Field(description="Channels of GET .../data: t (s from the first sample), accel m/s^2, rate rad/s")
    device_info: dict
    created_by: str
    started_at: datetime
    updated_at: datetime
    finished_at: datetime | None


class RecordingCapture(BaseModel):
    """The 6-channel capture made from a recording (for POST /api/units/{serial}/noise-analyses capture_id)."""

    recording_id: int
    capture_id: int
    unit: str
    label: str
    rate_hz: float
    units: str
    n_samples: int
    n_channels: int
    sha256: str
    missing: int = Field(description="Records missing inside the recording (0 for an unbroken record)")
    status: str

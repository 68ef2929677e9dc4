from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ApplyRequest(BaseModel):
    """Which vehicle to write an approved calibration into."""

    model_config = ConfigDict(extra="forbid")

    device: str = Field(..., min_length=1, max_length=64,
                        description="Id of the vehicle (kind vehicle) or of its IMU instance (GET /api/devices)")


class ApplyResult(BaseModel):
    """A verified write: every parameter sent, read back and equal to what was sent (to its type's precision)."""

    model_config = ConfigDict(extra="allow")

    written: list[str] = Field(description="Parameter names, in the order written")
    verified: bool = Field(description="Always true here: a write that is not verified is a 409")
    previous: dict[str, float] = Field(description="The values they replaced (write them back to undo)")
    values: dict[str, float] = Field(description="The values read back from the vehicle")
    device: str
    imu: str = Field(description="The IMU instance the calibration belongs to")
    autopilot: str
    calibration_id: int
    write_id: int


class UndoRequest(BaseModel):
    """Undo a write: its ``previous`` written back into the vehicle."""

    model_config = ConfigDict(extra="forbid")

    force: bool = Field(False, description="Write back even when the vehicle's values changed since the write "
                                           "(else a 409 naming them)")


class WriteRecord(BaseModel):
    """One write into a vehicle, as kept: who, when, which calibration, the outcome, and whether it was undone."""

    model_config = ConfigDict(extra="allow")

    id: int
    at: str
    actor: str
    device: str
    imu: str
    calibration_id: int
    outcome: str = Field(description="verified, not_taken or link_lost")
    undoes: int | None = Field(description="The write this one undid")
    undone_by: int | None = Field(description="The verified write that undid this one")
    written: list[str]
    values: dict[str, float | None] = Field(description="Read back after the write")
    previous: dict[str, float] = Field(description="The values it replaced")

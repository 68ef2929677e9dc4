from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool

from ..text import one_line

Days = Annotated[int, Field(ge=1, le=3650, strict=True, description="days between calibrations (1-3650)")]
ModelName = one_line(64, 1)


class LabPublic(BaseModel):
    lab_name: str | None = Field(None, description="printed at the top of every certificate")
    accreditation: str | None = Field(None, description="accreditation body and number, printed on certificates")
    signatory: str | None = Field(None, description="the authorised signatory named on certificates")
    address: str | None = None
    has_logo: bool = False
    logo_type: str | None = None
    four_eyes: bool = Field(description="the person who recorded a calibration (or ran its procedure) may not "
                                        "approve it")
    four_eyes_source: Literal["setting", "default"] = Field(
        description="'default': not set by an admin (IMULAB_APPROVAL_FOUR_EYES, on unless 0)")
    recalibration_days: int = Field(description="interval for models without their own, days")
    model_recalibration_days: dict[str, int] = Field(default_factory=dict)
    updated_by: str | None = None
    updated_at: datetime | None = None


class LabUpdate(BaseModel):
    """Fields sent are set, a field sent as null goes back to its default; fields left out are kept."""

    model_config = ConfigDict(extra="forbid")

    lab_name: one_line(200) | None = None
    accreditation: one_line(200) | None = None
    signatory: one_line(200) | None = None
    address: one_line(400) | None = None
    four_eyes: StrictBool | None = None  # 0 or "yes" is not a decision
    recalibration_days: Days | None = None
    model_recalibration_days: dict[ModelName, Days] | None = Field(None, max_length=200)


class LogoSet(BaseModel):
    model_config = ConfigDict(extra="forbid")

    image: str = Field(max_length=400_000, description="a data URL: data:image/png;base64,... or "
                                                       "data:image/jpeg;base64,... (at most 256 KiB of image)")


class DueCalibration(BaseModel):
    kind: str
    calibration_id: int
    calibrated_at: datetime
    due_at: datetime
    days_left: int
    state: Literal["ok", "due", "overdue"]


class DueUnit(BaseModel):
    serial: str
    model: str
    interval_days: int
    state: Literal["ok", "due", "overdue", "never"] = Field(
        description="the worst of its kinds; 'never': no approved calibration")
    due_at: datetime | None = Field(None, description="the earliest due date of its approved calibrations")
    days_left: int | None = None
    calibrations: list[DueCalibration]

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ACTIONS = ("ready", "retake", "abort", "accept", "drop")


class ProcedureOptions(BaseModel):
    """What a procedure of one unit and a batch share (everything but the units and their IMUs)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["six-face", "rate-table", "thermal"]
    table: str | None = Field(None, max_length=64, description="rate-table only: device id of a rate table with a "
                                                               "driver; leave out to set the table by hand")
    capture_s: float | None = Field(None, ge=1.0, le=600.0,
                                    description="Seconds captured per step (default 10 six-face, 60 rate-table, "
                                                "300 thermal; rate-table captures are rounded up to whole "
                                                "revolutions when at least one revolution long)")
    settle_s: float = Field(1.0, ge=0.25, le=10.0,
                            description="The unit must be in place and still (or at the table rate) for this "
                                        "long before a capture starts")
    gravity: float | None = Field(None, gt=9.7, lt=9.9, description="Local gravity, m/s^2 (six-face; else from "
                                                                     "latitude/altitude, else 9.80665)")
    latitude_deg: float | None = Field(None, ge=-90, le=90)
    altitude_m: float | None = Field(None, ge=-500, le=10_000)
    # ---- thermal only (docs/contract.md: thermal procedures)
    chamber: str | None = Field(None, min_length=1, max_length=64,
                                description="thermal: device id of the temperature chamber (GET /api/devices)")
    setpoints_c: list[float] | None = Field(None, min_length=2, max_length=40,
                                            description="thermal: chamber setpoints in order, C (mode setpoints: "
                                                        "soak at each, then capture; mode ramp: the ramp's turning "
                                                        "points, the first one soaked)")
    mode: Literal["setpoints", "ramp"] | None = Field(None, description="thermal: soak at each setpoint "
                                                      "(default) or capture along a continuous ramp")
    ramp_c_min: float | None = Field(None, gt=0, le=20, description="thermal: chamber ramp rate, C/min "
                                                                    "(default 1; ramp mode: at most 1)")
    ramp_step_c: float | None = Field(None, ge=1, le=50, description="thermal ramp mode: a capture every this "
                                                                      "many C along the ramp (default 5)")
    faces: list[Literal["+x", "-x", "+y", "-y", "+z", "-z"]] | None = Field(
        None, min_length=1, max_length=6, description="thermal: faces captured at each setpoint (default "
                                                      "[\"-z\"]; opposite faces also give the accelerometer scale "
                                                      "against temperature; more than one needs a fixture that "
                                                      "turns the unit inside the chamber: simulated units only)")
    soak_window_s: float | None = Field(None, ge=10, le=7200, description="thermal: the unit is soaked when its "
                                        "temperature changed less than soak_rate_c_min over this window, s "
                                        "(chamber time; default 600)")
    soak_rate_c_min: float | None = Field(None, gt=0, le=1, description="thermal: largest temperature rate of a "
                                          "soaked unit, C/min (default 0.05)")
    max_soak_s: float | None = Field(None, ge=60, le=86_400, description="thermal: capture anyway after soaking "
                                     "this long, s (chamber time; the step's soak check then fails; default "
                                     "10800)")
    end_c: float | None = Field(None, ge=-100, le=200, description="thermal: chamber setpoint when the procedure "
                                "ends or is aborted (default 25)")


class ProcedureCreate(ProcedureOptions):
    """Start a guided calibration of the unit with a connected IMU (``GET /api/devices`` lists them)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"kind": "six-face", "imu": "imu-1", "capture_s": 10},
        {"kind": "rate-table", "imu": "imu-1", "table": "rate-table-1", "capture_s": 60},
        {"kind": "thermal", "imu": "imu-1", "chamber": "chamber-1", "setpoints_c": [-10, 5, 20, 35, 50],
         "capture_s": 300}]})

    imu: str = Field(min_length=1, max_length=64, description="Device id of the IMU (GET /api/devices)")


class SlotIn(BaseModel):
    """One unit of a batch and the IMU that reads it."""

    model_config = ConfigDict(extra="forbid")

    serial: str = Field(min_length=1, max_length=64, description="The unit's serial (registered: POST /api/units)")
    imu: str = Field(min_length=1, max_length=64, description="Device id of the IMU reading it (GET /api/devices; "
                                                              "a vehicle's IMU instances too)")


class BatchCreate(ProcedureOptions):
    """Several units on one fixture, table or chamber: one procedure, one result per unit (docs/batches.md)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"kind": "six-face", "slots": [{"serial": "SN-0001", "imu": "imu-1"}, {"serial": "SN-0002", "imu": "imu-2"}],
         "capture_s": 10},
        {"kind": "rate-table", "slots": [{"serial": "SN-0001", "imu": "imu-1"}], "table": "rate-table-1"},
        {"kind": "thermal", "slots": [{"serial": "SN-0001", "imu": "imu-1"}], "chamber": "chamber-1",
         "setpoints_c": [-10, 5, 20, 35, 50]}]})

    slots: list[SlotIn] = Field(min_length=1, max_length=32, description="The units and their IMUs, slot 0 first")


class ProcedureAction(BaseModel):
    """``ready``: the unit is placed (or: accept this step and go on; at the end: store the result).
    ``retake``: capture the current step again (at the end: ``step`` names which).
    ``abort``: stop for good. ``accept``: store the reviewed result (same as ready at the end).
    ``drop``: take ``slot`` out of a batch (the others go on)."""

    model_config = ConfigDict(extra="forbid")

    action: Literal["ready", "retake", "abort", "accept", "drop"]
    step: int | None = Field(None, ge=0, description="retake: the step index to capture again (default: the "
                                                     "current step)")
    slot: int | None = Field(None, ge=0, description="drop: the slot to take out of the batch; retake: only this "
                                                     "slot (default: the failed slots, or all)")
    reason: str | None = Field(None, max_length=500, description="drop: why (kept in the record)")


class StepPublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    index: int
    total: int
    label: str
    instruction: str
    title: str = ""
    face: str | None = None
    case: dict | None = None
    capture_s: float = Field(description="Length of this step's capture, s (whole revolutions when possible)")
    revolutions: int | None = None
    attempt: int = 1
    positioner: str = Field(description='"simulated fixture", "simulated rate table", "rate-table driver" or '
                                        '"operator": who puts the unit in place when you press ready')


class StepRecord(BaseModel):
    """What happened at one step: its latest capture's checks and every attempt."""

    index: int
    label: str
    status: Literal["todo", "captured", "failed", "accepted"]
    attempts: int
    capture_id: int | None = None
    checks: list[dict] = []
    summary: dict | None = None


class SlotPublic(BaseModel):
    """One slot of a procedure (docs/batches.md)."""

    model_config = ConfigDict(extra="allow")

    index: int
    serial: str
    imu: str
    imu_serial: str | None = None
    simulated: bool
    state: str = Field(description="awaiting_operator | positioning | capturing | captured | failed | "
                                   "awaiting_acceptance | done | dropped | aborted")
    status: str = Field(description="active | dropped | done | aborted")
    live_url: str
    live: dict | None = None
    checks: list[dict] = []
    steps: list[StepRecord] = []
    progress: dict
    result: dict | None = None
    calibration_id: int | None = None
    error: dict | None = None
    dropped: dict | None = None
    message: str = ""


class ProcedurePublic(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: int
    unit: str
    kind: str
    state: str = Field(description="awaiting_operator | positioning | capturing | reviewing | awaiting_acceptance "
                                   "| done | aborted")
    step: StepPublic
    progress: dict = Field(description="steps_done, total, fraction")
    time_left_s: float | None = Field(None, description="capturing: seconds left of this capture")
    remaining_s: float = Field(description="Estimate of the seconds of capture left in the whole procedure")
    message: str
    error: dict | None = None
    actions: list[str] = Field(description="Actions possible in this state")
    checks: list[dict] = Field(description="Checks of the current step's latest capture (reviewing)")
    steps: list[StepRecord]
    live: dict | None = Field(None, description="What the live data show now (detection), when the IMU streams")
    result: dict | None = Field(None, description="awaiting_acceptance / done: the computed calibration")
    calibration_id: int | None = None
    imu: str
    imu_serial: str | None = None
    simulated: bool
    table: str | None = None
    capture_s: float
    settle_s: float
    rate_hz: float
    conditions: dict
    created_by: str
    operator: str
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None = None
    batch: bool = Field(False, description="More than one slot (docs/batches.md)")
    retake_scope: str = Field("failed", description='"failed": a retake re-captures the failed slots only; "all"')
    slots: list[SlotPublic] = Field([], description="Every unit of the procedure with its state, live hint, checks "
                                                    "and result (one for a one-unit procedure)")


class ProcedureSummary(BaseModel):
    id: int
    unit: str
    serials: list[str] = Field([], description="Every slot's unit, slot 0 first")
    kind: str
    state: str
    step_index: int
    total: int
    label: str
    calibration_id: int | None = None
    imu: str
    created_by: str
    operator: str
    created_at: datetime
    updated_at: datetime


class EventPublic(BaseModel):
    at: datetime
    actor: str
    action: str
    from_state: str | None
    to_state: str
    step_index: int
    attempt: int
    detail: dict

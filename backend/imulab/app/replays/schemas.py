"""Requests and answers of the replays (docs/contract.md §2.3).

The core (:func:`imulab.core.fusion.replay`) checks what needs the data
(times against the rate, NMEA times inside the record, the rest period
against the record's length, the filter's cut-off against Nyquist); these
models check the shape and the ranges that need nothing else.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from ..jsonarrays import float_rows
from ..text import Serial, one_line

class ReplayImu(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rate_hz: float | None = Field(None, gt=0, le=100_000, description="Declared IMU rate, Hz (checked against t)")
    samples: float_rows(7) = Field(description="[[t, ax, ay, az, gx, gy, gz], ...]: t on the IMU clock (s), specific "
                                               "force (m/s^2) and rate (rad/s), calibrated")


class ReplayInitial(BaseModel):
    """The start: WGS-84 position (height above the ellipsoid) and, when known, the heading."""

    model_config = ConfigDict(extra="forbid")

    lat_deg: float = Field(ge=-90, le=90)
    lon_deg: float = Field(ge=-180, le=360)
    alt_m: float
    yaw_deg: float | None = Field(None, description="Initial heading, deg (else from the heading method)")


class ReplayDenoise(BaseModel):
    """The prefilter of both triads (the study's: Butterworth of order 2 at 10 Hz, causal)."""

    model_config = ConfigDict(extra="forbid")

    method: str = Field("butterworth", description="butterworth (the only filter a replay applies)")
    order: int = Field(2, ge=1, le=8)
    cutoff_hz: float = Field(10.0, gt=0, description="Cut-off, Hz (below Nyquist)")
    zero_phase: bool = False


class ReplayMounting(BaseModel):
    """The IMU's misalignment in the vehicle: given angles, or a straight accelerating run to estimate them from."""

    model_config = ConfigDict(extra="forbid")

    roll_deg: float | None = Field(None, ge=-180, le=180)
    pitch_deg: float | None = Field(None, ge=-90, le=90)
    yaw_deg: float | None = Field(None, ge=-360, le=360)
    run_start_s: float | None = Field(None, description="Start of a straight accelerating run, s on the IMU clock")
    run_end_s: float | None = Field(None, description="End of that run, s")


class Trajectory(BaseModel):
    """A reference trajectory (a simulated drive's truth, as ``imulab.core.nav`` writes it), for the error figures."""

    model_config = ConfigDict(extra="forbid")

    t: list[float]
    lat_deg: list[float]
    lon_deg: list[float]
    alt_m: list[float] | None = None
    velocity_ned: list[list[float]] | None = None
    rph_deg: list[list[float]]


def _no_nul(value: str) -> str:
    if "\x00" in value:
        raise ValueError("a NUL character is not allowed in an NMEA sentence; send the line as the receiver wrote it")
    return value


#: One NMEA sentence as received (its checksum and fields are the parser's to judge; no NUL, which no database
#: column can hold).
Sentence = Annotated[str, AfterValidator(_no_nul)]


class ReplayCreate(BaseModel):
    """A recorded drive: the IMU record, the NMEA lines on its clock, the start, and the processing options."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"example": {
        "imu": {"rate_hz": 200.0, "samples": [[0.0, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0]]},
        "nmea": [[1.0, "$GPRMC,..."]], "initial": {"lat_deg": 45.07, "lon_deg": 7.69, "alt_m": 240.0},
        "static_s": 30.0}})

    imu: ReplayImu
    nmea: list[tuple[float, Sentence]] = Field(default_factory=list, description=(
        "[[t, sentence], ...] with t the receive time on the IMU clock, s; RMC feeds the filter, GGA altitude "
        "when present"))
    initial: ReplayInitial
    static_s: float = Field(gt=0, description="Rest period at the start of the record, s (for the alignment)")
    denoise: ReplayDenoise | None = None
    mounting: ReplayMounting | None = None
    lever_arm: list[float] | None = Field(None, min_length=3, max_length=3,
                                          description="IMU position from the vehicle reference, body axes, m")
    heading: Literal["auto", "given", "magnetometer", "gyrocompass", "gps_course"] | None = Field(None, description=(
        "auto (default): initial.yaw_deg if given, else gyrocompassing if feasible, else the GPS course"))
    declination_deg: float | None = Field(None, ge=-180, le=180)
    speed_threshold: float | None = Field(None, gt=0, description="Least GPS speed whose course sets the heading, m/s")
    compare: bool = Field(False, description="Also the study's raw / denoised / denoised + mounting INS variants")
    name: one_line(120) | None = None
    unit: Serial | None = Field(None, description="The unit the drive was recorded with (registered)")
    apply_calibration: bool = Field(False, description=(
        "Correct the samples with the unit's approved accel/gyro calibrations first (the replay records which)"))
    truth: Trajectory | None = Field(None, description="A trajectory, for error plots of simulated drives")


class ReplaySummary(BaseModel):
    """One replay in the list: its status and drift table (the trajectories are in GET /api/replays/{id})."""

    model_config = ConfigDict(extra="forbid")

    id: int
    name: str
    status: str = Field(description="queued, running, done or failed")
    progress: float
    created_by: str
    created_at: datetime
    finished_at: datetime | None = None
    drift: dict | None = None
    error: dict | None = None


class ReplayPublic(ReplaySummary):
    """A replay with its parameters and, once done, its result: ``solutions`` {ins, ins_gps} (each {t, lat_deg,
    lon_deg, alt_m, velocity_ned, rph_deg}), ``variants``, ``gps``, ``checks``, ``drift``."""

    model_config = ConfigDict(extra="allow")

    params: dict

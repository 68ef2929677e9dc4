"""Procedures, their step captures and their event log (tables of migration 0005)."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow

KINDS = ("six-face", "rate-table", "thermal")
#: The state machine (see service.py). "awaiting_acceptance": every step is
#: captured and the result computed but not stored; "done": stored as a draft
#: calibration (``calibration_id``).
STATES = ("awaiting_operator", "positioning", "capturing", "reviewing", "awaiting_acceptance", "done", "aborted")
ACTIVE_STATES = STATES[:5]
#: A step capture: "pending" (being reviewed), "accepted" (goes into the result), "retaken" (superseded).
CAPTURE_STATUSES = ("pending", "accepted", "retaken")
#: A slot's lifecycle: "active" (in the batch), "dropped" (taken out by an operator), "done" (its
#: calibration stored), "aborted" (the procedure was).
SLOT_STATUSES = ("active", "dropped", "done", "aborted")


class Procedure(Base):
    """A guided calibration (six-face, rate table or thermal) of one unit with one connected IMU.

    ``plan`` is the list of steps fixed at creation (label, instruction, the
    face or rate-table case, the capture length); ``step_index`` / ``attempt``
    say where it stands. Every transition is committed, so a restarted server
    resumes from this row and its captures alone.
    """

    __tablename__ = "procedures"
    __table_args__ = (
        sa.CheckConstraint(sa.column("kind").in_(KINDS), name="kind"),
        sa.CheckConstraint(sa.column("state").in_(STATES), name="state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    unit_id: Mapped[int] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True)
    kind: Mapped[str] = mapped_column(sa.String(16))
    state: Mapped[str] = mapped_column(sa.String(24))
    #: Device ids in the DeviceManager, and the IMU's identity when the procedure began.
    imu_device: Mapped[str] = mapped_column(sa.String(64))
    imu_serial: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    imu_model: Mapped[str] = mapped_column(sa.String(64))
    simulated: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    table_device: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    #: thermal: the temperature chamber's device id (migration 0010).
    chamber_device: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    capture_s: Mapped[float] = mapped_column(sa.Float)
    settle_s: Mapped[float] = mapped_column(sa.Float)
    rate_hz: Mapped[float] = mapped_column(sa.Float)
    plan: Mapped[list] = mapped_column(JSONType)
    step_index: Mapped[int] = mapped_column(sa.Integer, default=0)
    attempt: Mapped[int] = mapped_column(sa.Integer, default=1)
    #: What is happening or what to do next, in plain language.
    message: Mapped[str] = mapped_column(sa.String(1000), default="")
    #: The last problem ``{"field", "message"}`` (a failed computation, a lost device), else None.
    error: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    #: gravity, latitude_deg, altitude_m as given at creation.
    conditions: Mapped[dict] = mapped_column(JSONType, default=dict)
    #: The computed result awaiting acceptance (the core's to_dict()).
    result: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    calibration_id: Mapped[int | None] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"),
                                                       nullable=True)
    created_by: Mapped[str] = mapped_column(sa.String(120))
    #: Who acted last (the operator at the bench now).
    operator: Mapped[str] = mapped_column(sa.String(120))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    state_changed_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class ProcedureCapture(Base):
    """One capture of one step (every attempt is kept): ``n_samples`` x 7 float64 ``t, ax, ay, az, gx, gy, gz``
    (s, m/s^2, rad/s), zlib-compressed, SHA-256 over the raw little-endian bytes."""

    __tablename__ = "procedure_captures"
    __table_args__ = (
        sa.UniqueConstraint("procedure_id", "slot_index", "step_index", "attempt"),
        sa.CheckConstraint(sa.column("status").in_(CAPTURE_STATUSES), name="status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    procedure_id: Mapped[int] = mapped_column(sa.ForeignKey("procedures.id", ondelete="CASCADE"), index=True)
    #: The slot (unit) captured (migration 0015); 0 for a one-unit procedure.
    slot_index: Mapped[int] = mapped_column(sa.Integer, default=0, server_default="0")
    step_index: Mapped[int] = mapped_column(sa.Integer)
    attempt: Mapped[int] = mapped_column(sa.Integer)
    label: Mapped[str] = mapped_column(sa.String(64))
    status: Mapped[str] = mapped_column(sa.String(16), default="pending")
    passed: Mapped[bool] = mapped_column(sa.Boolean)
    rate_hz: Mapped[float] = mapped_column(sa.Float)
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    n_channels: Mapped[int] = mapped_column(sa.Integer)
    missing: Mapped[int] = mapped_column(sa.Integer, default=0)
    data: Mapped[bytes] = mapped_column(sa.LargeBinary)
    sha256: Mapped[str] = mapped_column(sa.String(64))
    #: Means, standard deviations, identified face / measured table rate.
    summary: Mapped[dict] = mapped_column(JSONType, default=dict)
    checks: Mapped[list] = mapped_column(JSONType, default=list)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class ProcedureSlot(Base):
    """One unit of a procedure and the IMU that reads it (migration 0015); slot 0 is the procedure's own.

    ``status`` is the slot's lifecycle (:data:`SLOT_STATUSES`); its public
    ``state`` adds where it stands in the current step (service.py).
    ``result`` is the slot's computed result awaiting acceptance, and
    ``calibration_id`` the calibration stored for ``unit_id``.
    """

    __tablename__ = "procedure_slots"
    __table_args__ = (
        sa.UniqueConstraint("procedure_id", "slot_index"),
        sa.CheckConstraint(sa.column("status").in_(SLOT_STATUSES), name="status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    procedure_id: Mapped[int] = mapped_column(sa.ForeignKey("procedures.id", ondelete="CASCADE"), index=True)
    slot_index: Mapped[int] = mapped_column(sa.Integer)
    unit_id: Mapped[int] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True)
    imu_device: Mapped[str] = mapped_column(sa.String(64), index=True)
    imu_serial: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    imu_model: Mapped[str] = mapped_column(sa.String(64))
    simulated: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    status: Mapped[str] = mapped_column(sa.String(16), default="active")
    result: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    error: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    #: {"by", "at", "reason"} when an operator dropped the slot.
    dropped: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    calibration_id: Mapped[int | None] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"),
                                                       nullable=True)


class ProcedureEvent(Base):
    """Append-only log: who did what, from which state to which, at which step."""

    __tablename__ = "procedure_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    procedure_id: Mapped[int] = mapped_column(sa.ForeignKey("procedures.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    actor: Mapped[str] = mapped_column(sa.String(120))
    action: Mapped[str] = mapped_column(sa.String(32))
    from_state: Mapped[str | None] = mapped_column(sa.String(24), nullable=True)
    to_state: Mapped[str] = mapped_column(sa.String(24))
    step_index: Mapped[int] = mapped_column(sa.Integer)
    attempt: Mapped[int] = mapped_column(sa.Integer)
    detail: Mapped[dict] = mapped_column(JSONType, default=dict)

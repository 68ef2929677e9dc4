from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..analyses.models import JOB_STATUSES
from ..db import Base, JSONType, UTCDateTime, utcnow


class Replay(Base):
    """A recorded (or simulated) drive replayed through the INS and INS/GPS filter."""

    __tablename__ = "replays"
    __table_args__ = (sa.CheckConstraint(sa.column("status").in_(JOB_STATUSES), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(120), default="")
    unit_id: Mapped[int | None] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), nullable=True)
    imu_capture_id: Mapped[int | None] = mapped_column(sa.ForeignKey("captures.id", ondelete="RESTRICT"), nullable=True)
    status: Mapped[str] = mapped_column(sa.String(16), default="queued")
    progress: Mapped[float] = mapped_column(sa.Float, default=0.0)
    #: initial state, static_s and processing options, as posted.
    params: Mapped[dict] = mapped_column(JSONType, default=dict)
    #: [[t, sentence], ...] on the IMU clock, as received.
    nmea: Mapped[list] = mapped_column(JSONType, default=list)
    result: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    error: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    created_by: Mapped[str] = mapped_column(sa.String(120))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

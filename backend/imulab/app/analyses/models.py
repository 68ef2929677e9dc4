from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow

JOB_STATUSES = ("queued", "running", "done", "failed")


class NoiseAnalysis(Base):
    """An Allan-deviation noise analysis of a static record (a background job when long)."""

    __tablename__ = "noise_analyses"
    __table_args__ = (sa.CheckConstraint(sa.column("status").in_(JOB_STATUSES), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    unit_id: Mapped[int] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True)
    capture_id: Mapped[int | None] = mapped_column(sa.ForeignKey("captures.id", ondelete="RESTRICT"), nullable=True)
    status: Mapped[str] = mapped_column(sa.String(16), default="queued")
    progress: Mapped[float] = mapped_column(sa.Float, default=0.0)
    rate_hz: Mapped[float] = mapped_column(sa.Float)
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    params: Mapped[dict] = mapped_column(JSONType, default=dict)
    result: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    error: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    created_by: Mapped[str] = mapped_column(sa.String(120))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

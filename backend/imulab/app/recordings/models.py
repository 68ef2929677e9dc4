from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow

RECORDING_STATUSES = ("recording", "complete", "interrupted")


class Recording(Base):
    """Samples of a connected IMU being (or having been) recorded; the data are in its chunks.

    Counters (``n_samples``, ``n_chunks``, ``gaps``, ``missing``,
    ``discarded_bytes``) are updated in the same transaction as each chunk.
    """

    __tablename__ = "recordings"
    __table_args__ = (sa.CheckConstraint(sa.column("status").in_(RECORDING_STATUSES), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    unit_id: Mapped[int] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True)
    device_id: Mapped[str] = mapped_column(sa.String(64))
    device_serial: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    device_model: Mapped[str] = mapped_column(sa.String(64))
    simulated: Mapped[bool] = mapped_column(sa.Boolean, default=False)
    #: Device identity, sampling settings and (simulated units) truth at the start.
    device_info: Mapped[dict] = mapped_column(JSONType, default=dict)
    label: Mapped[str] = mapped_column(sa.String(64))
    rate_hz: Mapped[float] = mapped_column(sa.Float)
    seconds: Mapped[float] = mapped_column(sa.Float)
    target_samples: Mapped[int] = mapped_column(sa.Integer)
    status: Mapped[str] = mapped_column(sa.String(16), default="recording")
    end_reason: Mapped[str | None] = mapped_column(sa.String(500), nullable=True)
    n_samples: Mapped[int] = mapped_column(sa.Integer, default=0)
    n_chunks: Mapped[int] = mapped_column(sa.Integer, default=0)
    gaps: Mapped[int] = mapped_column(sa.Integer, default=0)
    missing: Mapped[int] = mapped_column(sa.Integer, default=0)
    discarded_bytes: Mapped[int] = mapped_column(sa.Integer, default=0)
    #: Stream time (s) of the first recorded sample; the stored t starts at 0 there.
    t0: Mapped[float | None] = mapped_column(sa.Float, nullable=True)
    capture_id: Mapped[int | None] = mapped_column(sa.ForeignKey("captures.id", ondelete="RESTRICT"), nullable=True)
    created_by: Mapped[str] = mapped_column(sa.String(120))
    started_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class RecordingChunk(Base):
    """About one second of a recording: ``n_samples`` x 7 little-endian float64, zlib, SHA-256 of the raw bytes."""

    __tablename__ = "recording_chunks"
    __table_args__ = (sa.UniqueConstraint("recording_id", "seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    recording_id: Mapped[int] = mapped_column(sa.ForeignKey("recordings.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(sa.Integer)
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    t_first: Mapped[float] = mapped_column(sa.Float)
    t_last: Mapped[float] = mapped_column(sa.Float)
    missing: Mapped[int] = mapped_column(sa.Integer, default=0)
    data: Mapped[bytes] = mapped_column(sa.LargeBinary)
    sha256: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

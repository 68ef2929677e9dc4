from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, UTCDateTime, utcnow


class Capture(Base):
    """Raw samples as received (before unit conversion), zlib-compressed.

    ``data`` holds the samples of shape (n_samples, n_channels) as little-endian
    float32 where every one is a float32 exactly, else float64 (``blob``);
    ``sha256`` is over their float64 bytes, so every stored number can be
    re-derived and checked.
    """

    __tablename__ = "captures"
    __table_args__ = (sa.CheckConstraint(sa.column("status").in_(("recording", "complete", "interrupted")), name="status"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    unit_id: Mapped[int | None] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True, nullable=True)
    calibration_id: Mapped[int | None] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"), index=True, nullable=True)
    seq: Mapped[int] = mapped_column(sa.Integer, default=0)
    label: Mapped[str] = mapped_column(sa.String(64))
    rate_hz: Mapped[float] = mapped_column(sa.Float)
    units: Mapped[str] = mapped_column(sa.String(16))
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    n_channels: Mapped[int] = mapped_column(sa.Integer)
    data: Mapped[bytes] = mapped_column(sa.LargeBinary)
    sha256: Mapped[str] = mapped_column(sa.String(64))
    status: Mapped[str] = mapped_column(sa.String(16), default="complete")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow

OUTCOMES = ("verified", "not_taken", "link_lost")


class VehicleWrite(Base):
    """One write of an approved calibration into a vehicle: what was sent, what it held before, what it reads back.

    Kept for every attempt that reached the vehicle (also the refused and interrupted ones:
    the vehicle may have changed), so a write can be undone with ``previous``.
    """

    __tablename__ = "vehicle_writes"
    __table_args__ = (sa.CheckConstraint(sa.column("outcome").in_(OUTCOMES), name="outcome"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    calibration_id: Mapped[int] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"), index=True)
    device: Mapped[str] = mapped_column(sa.String(64), index=True)
    imu_device: Mapped[str] = mapped_column(sa.String(64))
    vehicle_uid: Mapped[str | None] = mapped_column(sa.String(32), nullable=True)
    autopilot: Mapped[str] = mapped_column(sa.String(16))
    firmware: Mapped[str | None] = mapped_column(sa.String(32), nullable=True)
    outcome: Mapped[str] = mapped_column(sa.String(16))
    #: [NAME, ...] in the order sent; {NAME: value} wanted, before, read back (None: no answer).
    written: Mapped[list] = mapped_column(JSONType)
    wanted: Mapped[dict] = mapped_column(JSONType)
    previous: Mapped[dict] = mapped_column(JSONType)
    readback: Mapped[dict] = mapped_column(JSONType)
    not_taken: Mapped[list] = mapped_column(JSONType)
    #: The write this one undoes (its ``previous`` written back), None for a calibration's own write.
    undoes_id: Mapped[int | None] = mapped_column(sa.ForeignKey("vehicle_writes.id", ondelete="RESTRICT"), index=True,
                                                  nullable=True)
    actor: Mapped[str] = mapped_column(sa.String(120))
    at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow


class LabSettings(Base):
    """One row (``id`` 1): the lab's settings, set by an admin (migration 0010).

    ``four_eyes`` None means "the default" (``IMULAB_APPROVAL_FOUR_EYES``, on unless set to 0);
    ``model_recalibration_days`` maps a unit model to its interval in days, overriding
    ``recalibration_days`` for that model. ``logo`` holds PNG or JPEG bytes, checked by their
    signature when stored and only ever served or embedded with their own image type.
    """

    __tablename__ = "lab_settings"

    id: Mapped[int] = mapped_column(primary_key=True)
    lab_name: Mapped[str | None] = mapped_column(sa.String(200), nullable=True)
    accreditation: Mapped[str | None] = mapped_column(sa.String(200), nullable=True)
    signatory: Mapped[str | None] = mapped_column(sa.String(200), nullable=True)
    address: Mapped[str | None] = mapped_column(sa.String(400), nullable=True)
    logo: Mapped[bytes | None] = mapped_column(sa.LargeBinary, nullable=True)
    logo_type: Mapped[str | None] = mapped_column(sa.String(32), nullable=True)
    four_eyes: Mapped[bool | None] = mapped_column(sa.Boolean, nullable=True)
    recalibration_days: Mapped[int | None] = mapped_column(sa.Integer, nullable=True)
    model_recalibration_days: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    updated_by: Mapped[str | None] = mapped_column(sa.String(120), nullable=True)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

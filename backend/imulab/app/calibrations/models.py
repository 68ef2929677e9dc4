from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow

KINDS = ("accel", "gyro", "thermal")
STATUSES = ("draft", "approved", "superseded")
#: The keys of ``parameters``: the static model of accel and gyro, the polynomials of thermal.
PARAMETER_KEYS = ("bias", "matrix", "scale", "misalignment")
THERMAL_KEYS = ("reference_c", "range_c", "order", "accel", "gyro")


class Calibration(Base):
    """One calibration result of one unit: a revision per (unit, kind)."""

    __tablename__ = "calibrations"
    __table_args__ = (
        sa.UniqueConstraint("unit_id", "kind", "revision", name="uq_calibrations_unit_kind_revision"),
        sa.CheckConstraint(sa.column("kind").in_(KINDS), name="kind"),
        sa.CheckConstraint(sa.column("status").in_(STATUSES), name="status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    unit_id: Mapped[int] = mapped_column(sa.ForeignKey("units.id", ondelete="RESTRICT"), index=True)
    kind: Mapped[str] = mapped_column(sa.String(16))
    revision: Mapped[int] = mapped_column(sa.Integer)
    status: Mapped[str] = mapped_column(sa.String(16), default="draft")
    method: Mapped[str] = mapped_column(sa.String(32))
    #: bias, matrix, scale, misalignment (and g_sensitivity) in SI.
    parameters: Mapped[dict] = mapped_column(JSONType)
    #: 1-sigma uncertainties of the parameters.
    uncertainty: Mapped[dict] = mapped_column(JSONType)
    checks: Mapped[list] = mapped_column(JSONType)
    #: Everything else the solver reported (per-face or per-case detail).
    details: Mapped[dict] = mapped_column(JSONType)
    #: The request's settings (rate, units, gravity and its source, latitude...).
    conditions: Mapped[dict] = mapped_column(JSONType)
    #: SHA-256 over the raw captures, in order (provenance of the result).
    inputs_sha256: Mapped[str] = mapped_column(sa.String(64))
    created_by: Mapped[str] = mapped_column(sa.String(120))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    approved_by: Mapped[str | None] = mapped_column(sa.String(120), nullable=True)
    approved_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..analyses.models import JOB_STATUSES
from ..db import Base, JSONType, UTCDateTime, utcnow
from ..users import models as _users_models  # noqa: F401  (users, which user_id refers to)


class ModelLimits(Base):
    """Pass/fail limits for every unit of one model (e.g. "3DM-GX3-25"), set by an admin.

    ``limits`` is ``{"accel": {...}, "gyro": {...}}`` with, per kind, any of
    ``bias_max`` (m/s^2 or rad/s, per axis |bias|), ``scale_error_max``
    (|scale - 1|), ``misalignment_max`` (|off-diagonal|, rad) and ``noise_max``
    (white-noise density, m/s^2/sqrt(Hz) or rad/s/sqrt(Hz)); absent = no limit.
    """

    __tablename__ = "model_limits"

    id: Mapped[int] = mapped_column(primary_key=True)
    model: Mapped[str] = mapped_column(sa.String(64), unique=True)
    limits: Mapped[dict] = mapped_column(JSONType)
    updated_by: Mapped[str] = mapped_column(sa.String(120))
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class CalibrationApproval(Base):
    """The approval of one calibration: who, when, and the verdict and limits as they stood.

    Insert-only (triggers refuse UPDATE and DELETE): the record of an approval
    never changes, even when the model's limits do later. ``signature`` is the
    workbench key's Ed25519 signature over the approved numbers, the captures'
    SHA-256 and this row (:mod:`imulab.app.records.signature`, migration 0006);
    approvals older than 0006 that could not be signed then have none and are
    reported as legacy by ``imulab audit verify``.
    """

    __tablename__ = "calibration_approvals"

    id: Mapped[int] = mapped_column(primary_key=True)
    calibration_id: Mapped[int] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"), unique=True)
    approved_by: Mapped[str] = mapped_column(sa.String(120))
    display_name: Mapped[str | None] = mapped_column(sa.String(120), nullable=True)
    role: Mapped[str] = mapped_column(sa.String(16))
    token_id: Mapped[int | None] = mapped_column(sa.ForeignKey("api_tokens.id"), nullable=True)
    user_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)
    approved_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    verdict: Mapped[dict] = mapped_column(JSONType)
    limits: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    comment: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    override_reason: Mapped[str | None] = mapped_column(sa.Text, nullable=True)
    #: The approved calibration this one superseded, if any.
    supersedes_id: Mapped[int | None] = mapped_column(sa.ForeignKey("calibrations.id"), nullable=True)
    #: The signing key and the base64 Ed25519 signature (migration 0006).
    key_id: Mapped[str | None] = mapped_column(sa.String(80), nullable=True)
    signed_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    signature: Mapped[str | None] = mapped_column(sa.Text, nullable=True)


from ..calibrations.models import Calibration  # noqa: E402

#: At most one approved (in force) revision per unit and kind, enforced by the database.
ONE_APPROVED = sa.Index("ix_calibrations_approved_unit_kind", Calibration.unit_id, Calibration.kind, unique=True,
                        postgresql_where=sa.text("status = 'approved'"), sqlite_where=sa.text("status = 'approved'"))


class CertificatePdf(Base):
    """A certificate printed to PDF by a background job, then served from here.

    One row per calibration and certificate content: ``content_sha256`` is the
    SHA-256 of the certificate's HTML with its issue line left out
    (:func:`imulab.app.records.certificate_pdf.content_key`), so the PDF is
    printed again when what it certifies changes (an approval, an annotation,
    the lab's letterhead), and otherwise served as first printed. ``html`` is
    the job's input (the page as issued, issue line included); ``result`` the
    PDF, written once with the status ``done`` by the run that finishes first
    (:mod:`imulab.app.jobs`).
    """

    __tablename__ = "certificate_pdfs"
    __table_args__ = (sa.CheckConstraint(sa.column("status").in_(JOB_STATUSES), name="status"),
                      sa.UniqueConstraint("calibration_id", "content_sha256",
                                          name="uq_certificate_pdfs_calibration_id_content_sha256"))

    id: Mapped[int] = mapped_column(primary_key=True)
    calibration_id: Mapped[int] = mapped_column(sa.ForeignKey("calibrations.id", ondelete="RESTRICT"), index=True)
    content_sha256: Mapped[str] = mapped_column(sa.String(64))
    html: Mapped[str] = mapped_column(sa.Text)
    status: Mapped[str] = mapped_column(sa.String(16), default="queued")
    progress: Mapped[float] = mapped_column(sa.Float, default=0.0)
    result: Mapped[bytes | None] = mapped_column(sa.LargeBinary, nullable=True)
    error: Mapped[dict | None] = mapped_column(JSONType, nullable=True)
    created_by: Mapped[str] = mapped_column(sa.String(120))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

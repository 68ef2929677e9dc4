"""Certificate PDFs printed by background jobs (``certificate_pdfs``); blobs stored without PostgreSQL's compression.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION.

``certificate_pdfs``: one row per calibration and certificate content, the
job's input (the HTML) and its result (the PDF), see
imulab.app.records.models.CertificatePdf.

PostgreSQL only: ``captures.data``, ``recording_chunks.data`` and
``certificate_pdfs.result`` are stored ``EXTERNAL`` (out of line, not
compressed by PostgreSQL). The application already deflates the captures where
that saves something (imulab.app.captures.blob) and a PDF is compressed;
PostgreSQL's pglz tried again on every value, for nothing: measured on the
30 captures of a six-face and a rate-table calibration (1.4 MB), 36 ms of the
backend's CPU with compression attempted, 10 ms without, the same bytes
stored. Existing rows are not rewritten (the setting applies to new values).

Revision ID: 0016_certpdf
Revises: 0014_thermalproc
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0016_certpdf"
down_revision = "0015_batches"
branch_labels = None
depends_on = None

#: (table, column) of blobs the application compresses itself (or that are compressed already).
BLOBS = (("captures", "data"), ("recording_chunks", "data"), ("certificate_pdfs", "result"))


def _storage(mode: str) -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, column in BLOBS:
        if table != "certificate_pdfs" or mode == "EXTERNAL":
            op.execute(f"ALTER TABLE {table} ALTER COLUMN {column} SET STORAGE {mode}")


def upgrade() -> None:
    op.create_table(
        "certificate_pdfs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("calibration_id", sa.Integer(), nullable=False),
        sa.Column("content_sha256", sa.String(64), nullable=False),
        sa.Column("html", sa.Text(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("progress", sa.Float(), nullable=False),
        sa.Column("result", sa.LargeBinary(), nullable=True),
        sa.Column("error", sa.JSON().with_variant(JSONB(), "postgresql"), nullable=True),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("status IN ('queued', 'running', 'done', 'failed')", name=op.f("ck_certificate_pdfs_status")),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"], ondelete="RESTRICT",
                                name=op.f("fk_certificate_pdfs_calibration_id_calibrations")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_certificate_pdfs")),
        sa.UniqueConstraint("calibration_id", "content_sha256", name="uq_certificate_pdfs_calibration_id_content_sha256"),
    )
    op.create_index(op.f("ix_certificate_pdfs_calibration_id"), "certificate_pdfs", ["calibration_id"])
    _storage("EXTERNAL")


def downgrade() -> None:
    _storage("EXTENDED")
    op.drop_index(op.f("ix_certificate_pdfs_calibration_id"), table_name="certificate_pdfs")
    op.drop_table("certificate_pdfs")

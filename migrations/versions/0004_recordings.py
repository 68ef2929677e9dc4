"""Recordings of a connected IMU, stored in committed chunks.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION. Adds tables
only (captures is not altered, so 0003's triggers on it stay in place).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "recordings",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("device_serial", sa.String(64), nullable=True),
        sa.Column("device_model", sa.String(64), nullable=False),
        sa.Column("simulated", sa.Boolean, nullable=False),
        sa.Column("device_info", JSON, nullable=False),
        sa.Column("label", sa.String(64), nullable=False),
        sa.Column("rate_hz", sa.Float, nullable=False),
        sa.Column("seconds", sa.Float, nullable=False),
        sa.Column("target_samples", sa.Integer, nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("end_reason", sa.String(500), nullable=True),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("n_chunks", sa.Integer, nullable=False),
        sa.Column("gaps", sa.Integer, nullable=False),
        sa.Column("missing", sa.Integer, nullable=False),
        sa.Column("discarded_bytes", sa.Integer, nullable=False),
        sa.Column("t0", sa.Float, nullable=True),
        sa.Column("capture_id", sa.Integer, nullable=True),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("started_at", TS, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_recordings"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_recordings_unit_id_units", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["capture_id"], ["captures.id"], name="fk_recordings_capture_id_captures",
                                ondelete="RESTRICT"),
        sa.CheckConstraint("status IN ('recording', 'complete', 'interrupted')", name="ck_recordings_status"),
    )
    op.create_index("ix_recordings_unit_id", "recordings", ["unit_id"])
    op.create_table(
        "recording_chunks",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("recording_id", sa.Integer, nullable=False),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("t_first", sa.Float, nullable=False),
        sa.Column("t_last", sa.Float, nullable=False),
        sa.Column("missing", sa.Integer, nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_recording_chunks"),
        sa.ForeignKeyConstraint(["recording_id"], ["recordings.id"], name="fk_recording_chunks_recording_id_recordings",
                                ondelete="CASCADE"),
        sa.UniqueConstraint("recording_id", "seq", name="uq_recording_chunks_recording_id"),
    )


def downgrade() -> None:
    op.drop_table("recording_chunks")
    op.drop_index("ix_recordings_unit_id", table_name="recordings")
    op.drop_table("recordings")

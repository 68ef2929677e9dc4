"""Noise analyses and replays (background jobs); captures may belong to no unit.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)
STATUS = "status IN ('queued', 'running', 'done', 'failed')"


def upgrade() -> None:
    with op.batch_alter_table("captures") as b:
        b.alter_column("unit_id", existing_type=sa.Integer, nullable=True)
    op.create_table(
        "noise_analyses",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("capture_id", sa.Integer, nullable=True),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("rate_hz", sa.Float, nullable=False),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("params", JSON, nullable=False),
        sa.Column("result", JSON, nullable=True),
        sa.Column("error", JSON, nullable=True),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_noise_analyses"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_noise_analyses_unit_id_units", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["capture_id"], ["captures.id"], name="fk_noise_analyses_capture_id_captures",
                                ondelete="RESTRICT"),
        sa.CheckConstraint(STATUS, name="ck_noise_analyses_status"),
    )
    op.create_index("ix_noise_analyses_unit_id", "noise_analyses", ["unit_id"])
    op.create_table(
        "replays",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("name", sa.String(120), nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=True),
        sa.Column("imu_capture_id", sa.Integer, nullable=True),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("progress", sa.Float, nullable=False),
        sa.Column("params", JSON, nullable=False),
        sa.Column("nmea", JSON, nullable=False),
        sa.Column("result", JSON, nullable=True),
        sa.Column("error", JSON, nullable=True),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_replays"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_replays_unit_id_units", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["imu_capture_id"], ["captures.id"], name="fk_replays_imu_capture_id_captures",
                                ondelete="RESTRICT"),
        sa.CheckConstraint(STATUS, name="ck_replays_status"),
    )


def downgrade() -> None:
    op.drop_table("replays")
    op.drop_index("ix_noise_analyses_unit_id", table_name="noise_analyses")
    op.drop_table("noise_analyses")
    with op.batch_alter_table("captures") as b:
        b.alter_column("unit_id", existing_type=sa.Integer, nullable=False)

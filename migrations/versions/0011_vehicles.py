"""Vehicle writes: an approved calibration written into a flight controller, with the values it replaced.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION. Adds a table only.

Revision ID: 0011_vehicles
Revises: 0010_jobs
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0011_vehicles"
down_revision = "0010_jobs"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
JSON = sa.JSON().with_variant(JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "vehicle_writes",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("calibration_id", sa.Integer, nullable=False),
        sa.Column("device", sa.String(64), nullable=False),
        sa.Column("imu_device", sa.String(64), nullable=False),
        sa.Column("vehicle_uid", sa.String(32), nullable=True),
        sa.Column("autopilot", sa.String(16), nullable=False),
        sa.Column("firmware", sa.String(32), nullable=True),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.Column("written", JSON, nullable=False),
        sa.Column("wanted", JSON, nullable=False),
        sa.Column("previous", JSON, nullable=False),
        sa.Column("readback", JSON, nullable=False),
        sa.Column("not_taken", JSON, nullable=False),
        sa.Column("actor", sa.String(120), nullable=False),
        sa.Column("at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_vehicle_writes"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"],
                                name="fk_vehicle_writes_calibration_id_calibrations", ondelete="RESTRICT"),
        sa.CheckConstraint("outcome IN ('verified', 'not_taken', 'link_lost')", name="ck_vehicle_writes_outcome"),
    )
    op.create_index("ix_vehicle_writes_calibration_id", "vehicle_writes", ["calibration_id"])


def downgrade() -> None:
    op.drop_index("ix_vehicle_writes_calibration_id", table_name="vehicle_writes")
    op.drop_table("vehicle_writes")

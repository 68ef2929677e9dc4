"""Stations: the devices each ``imulab station`` process owns, as the API servers read them.

One row per connected device, written by the station that owns it (its
PostgreSQL advisory lock is the ownership; the row is what others see):
the device as GET /api/devices shows it, and a heartbeat. Adds a table only.

Revision ID: 0012_multiproc
Revises: 0011_vehicles
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0012_multiproc"
down_revision = "0011_vehicles"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
JSON = sa.JSON().with_variant(JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "station_devices",
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("station", sa.String(120), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("info", JSON, nullable=False),
        sa.Column("started_at", TS, nullable=False),
        sa.Column("heartbeat_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("device_id", name="pk_station_devices"),
    )
    op.create_index("ix_station_devices_station", "station_devices", ["station"])


def downgrade() -> None:
    op.drop_index("ix_station_devices_station", table_name="station_devices")
    op.drop_table("station_devices")

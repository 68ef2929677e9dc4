"""Foundation: units, API tokens, calibrations, captures, audit events.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "units",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("serial", sa.String(64), nullable=False),
        sa.Column("model", sa.String(64), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_units"),
        sa.UniqueConstraint("serial", name="uq_units_serial"),
    )
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("name", sa.String(120), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False),
        sa.Column("prefix", sa.String(16), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("revoked_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_api_tokens"),
        sa.UniqueConstraint("token_hash", name="uq_api_tokens_token_hash"),
        sa.CheckConstraint("role IN ('fixture', 'technician', 'supervisor', 'admin')", name="ck_api_tokens_role"),
    )
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("revision", sa.Integer, nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("parameters", JSON, nullable=False),
        sa.Column("uncertainty", JSON, nullable=False),
        sa.Column("checks", JSON, nullable=False),
        sa.Column("details", JSON, nullable=False),
        sa.Column("conditions", JSON, nullable=False),
        sa.Column("inputs_sha256", sa.String(64), nullable=False),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("approved_by", sa.String(120), nullable=True),
        sa.Column("approved_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_calibrations"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_calibrations_unit_id_units", ondelete="RESTRICT"),
        sa.UniqueConstraint("unit_id", "kind", "revision", name="uq_calibrations_unit_kind_revision"),
        sa.CheckConstraint("kind IN ('accel', 'gyro')", name="ck_calibrations_kind"),
        sa.CheckConstraint("status IN ('draft', 'approved', 'superseded')", name="ck_calibrations_status"),
    )
    op.create_index("ix_calibrations_unit_id", "calibrations", ["unit_id"])
    op.create_table(
        "captures",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("calibration_id", sa.Integer, nullable=True),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("label", sa.String(64), nullable=False),
        sa.Column("rate_hz", sa.Float, nullable=False),
        sa.Column("units", sa.String(16), nullable=False),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("n_channels", sa.Integer, nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_captures"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_captures_unit_id_units", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"], name="fk_captures_calibration_id_calibrations",
                                ondelete="RESTRICT"),
        sa.CheckConstraint("status IN ('recording', 'complete', 'interrupted')", name="ck_captures_status"),
    )
    op.create_index("ix_captures_unit_id", "captures", ["unit_id"])
    op.create_index("ix_captures_calibration_id", "captures", ["calibration_id"])
    op.create_table(
        "audit_events",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("at", TS, nullable=False),
        sa.Column("actor", sa.String(120), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("token_id", sa.Integer, nullable=True),
        sa.Column("action", sa.String(64), nullable=False),
        sa.Column("entity", sa.String(32), nullable=False),
        sa.Column("entity_id", sa.String(64), nullable=False),
        sa.Column("unit_serial", sa.String(64), nullable=True),
        sa.Column("inputs_sha256", sa.String(64), nullable=True),
        sa.Column("detail", JSON, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_audit_events"),
        sa.ForeignKeyConstraint(["token_id"], ["api_tokens.id"], name="fk_audit_events_token_id_api_tokens",
                                ondelete="SET NULL"),
    )
    op.create_index("ix_audit_events_at", "audit_events", ["at"])
    op.create_index("ix_audit_events_unit_serial", "audit_events", ["unit_serial"])


def downgrade() -> None:
    op.drop_index("ix_audit_events_unit_serial", table_name="audit_events")
    op.drop_index("ix_audit_events_at", table_name="audit_events")
    op.drop_table("audit_events")
    op.drop_index("ix_captures_calibration_id", table_name="captures")
    op.drop_index("ix_captures_unit_id", table_name="captures")
    op.drop_table("captures")
    op.drop_index("ix_calibrations_unit_id", table_name="calibrations")
    op.drop_table("calibrations")
    op.drop_table("api_tokens")
    op.drop_table("units")

"""Guided procedures (six-face, rate table): the state machine, each step's captures, the event log.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION. Adds tables only.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)
STATES = ("awaiting_operator", "positioning", "capturing", "reviewing", "awaiting_acceptance", "done", "aborted")


def _in(column: str, values) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def upgrade() -> None:
    op.create_table(
        "procedures",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("state", sa.String(24), nullable=False),
        sa.Column("imu_device", sa.String(64), nullable=False),
        sa.Column("imu_serial", sa.String(64), nullable=True),
        sa.Column("imu_model", sa.String(64), nullable=False),
        sa.Column("simulated", sa.Boolean, nullable=False),
        sa.Column("table_device", sa.String(64), nullable=True),
        sa.Column("capture_s", sa.Float, nullable=False),
        sa.Column("settle_s", sa.Float, nullable=False),
        sa.Column("rate_hz", sa.Float, nullable=False),
        sa.Column("plan", JSON, nullable=False),
        sa.Column("step_index", sa.Integer, nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("message", sa.String(1000), nullable=False),
        sa.Column("error", JSON, nullable=True),
        sa.Column("conditions", JSON, nullable=False),
        sa.Column("result", JSON, nullable=True),
        sa.Column("calibration_id", sa.Integer, nullable=True),
        sa.Column("created_by", sa.String(120), nullable=False),
        sa.Column("operator", sa.String(120), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("state_changed_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_procedures"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_procedures_unit_id_units", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"],
                                name="fk_procedures_calibration_id_calibrations", ondelete="RESTRICT"),
        sa.CheckConstraint(_in("kind", ("six-face", "rate-table")), name="ck_procedures_kind"),
        sa.CheckConstraint(_in("state", STATES), name="ck_procedures_state"),
    )
    op.create_index("ix_procedures_unit_id", "procedures", ["unit_id"])
    op.create_table(
        "procedure_captures",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("procedure_id", sa.Integer, nullable=False),
        sa.Column("step_index", sa.Integer, nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("label", sa.String(64), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("passed", sa.Boolean, nullable=False),
        sa.Column("rate_hz", sa.Float, nullable=False),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("n_channels", sa.Integer, nullable=False),
        sa.Column("missing", sa.Integer, nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("summary", JSON, nullable=False),
        sa.Column("checks", JSON, nullable=False),
        sa.Column("started_at", TS, nullable=False),
        sa.Column("finished_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_procedure_captures"),
        sa.ForeignKeyConstraint(["procedure_id"], ["procedures.id"],
                                name="fk_procedure_captures_procedure_id_procedures", ondelete="CASCADE"),
        sa.UniqueConstraint("procedure_id", "step_index", "attempt", name="uq_procedure_captures_procedure_id"),
        sa.CheckConstraint(_in("status", ("pending", "accepted", "retaken")), name="ck_procedure_captures_status"),
    )
    op.create_index("ix_procedure_captures_procedure_id", "procedure_captures", ["procedure_id"])
    op.create_table(
        "procedure_events",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("procedure_id", sa.Integer, nullable=False),
        sa.Column("at", TS, nullable=False),
        sa.Column("actor", sa.String(120), nullable=False),
        sa.Column("action", sa.String(32), nullable=False),
        sa.Column("from_state", sa.String(24), nullable=True),
        sa.Column("to_state", sa.String(24), nullable=False),
        sa.Column("step_index", sa.Integer, nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("detail", JSON, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_procedure_events"),
        sa.ForeignKeyConstraint(["procedure_id"], ["procedures.id"],
                                name="fk_procedure_events_procedure_id_procedures", ondelete="CASCADE"),
    )
    op.create_index("ix_procedure_events_procedure_id", "procedure_events", ["procedure_id"])


def downgrade() -> None:
    op.drop_index("ix_procedure_events_procedure_id", table_name="procedure_events")
    op.drop_table("procedure_events")
    op.drop_index("ix_procedure_captures_procedure_id", table_name="procedure_captures")
    op.drop_table("procedure_captures")
    op.drop_index("ix_procedures_unit_id", table_name="procedures")
    op.drop_table("procedures")

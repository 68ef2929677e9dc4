"""Batches: a procedure's slots (one unit and its IMU each), captures per slot.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION.

* ``procedure_slots``: one row per slot of a procedure (slot 0 is the
  procedure's own unit and IMU, so every existing procedure gets its one slot,
  copied from its row), with the slot's lifecycle ``status``, its result, and
  the calibration stored for its unit.
* ``procedure_captures.slot_index`` (0 for every existing capture); the unique
  key becomes (procedure, slot, step, attempt). SQLite cannot change a unique
  constraint in place, so Alembic's batch mode rebuilds that table (nothing
  references it).

Revision ID: 0015_batches
Revises: 0014_thermalproc
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0015_batches"
down_revision = "0014_thermalproc"
branch_labels = None
depends_on = None

STATUSES = ("active", "dropped", "done", "aborted")


JSON = sa.JSON().with_variant(JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "procedure_slots",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("procedure_id", sa.Integer(), nullable=False),
        sa.Column("slot_index", sa.Integer(), nullable=False),
        sa.Column("unit_id", sa.Integer(), nullable=False),
        sa.Column("imu_device", sa.String(64), nullable=False),
        sa.Column("imu_serial", sa.String(64), nullable=True),
        sa.Column("imu_model", sa.String(64), nullable=False),
        sa.Column("simulated", sa.Boolean(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("result", JSON, nullable=True),
        sa.Column("error", JSON, nullable=True),
        sa.Column("dropped", JSON, nullable=True),
        sa.Column("calibration_id", sa.Integer(), nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_procedure_slots"),
        sa.ForeignKeyConstraint(["procedure_id"], ["procedures.id"],
                                name="fk_procedure_slots_procedure_id_procedures", ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["unit_id"], ["units.id"], name="fk_procedure_slots_unit_id_units",
                                ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"],
                                name="fk_procedure_slots_calibration_id_calibrations", ondelete="RESTRICT"),
        sa.UniqueConstraint("procedure_id", "slot_index", name="uq_procedure_slots_procedure_id"),
        sa.CheckConstraint("status IN ('active', 'dropped', 'done', 'aborted')", name="ck_procedure_slots_status"),
    )
    op.create_index("ix_procedure_slots_procedure_id", "procedure_slots", ["procedure_id"])
    op.create_index("ix_procedure_slots_unit_id", "procedure_slots", ["unit_id"])
    op.create_index("ix_procedure_slots_imu_device", "procedure_slots", ["imu_device"])
    op.execute(
        "INSERT INTO procedure_slots (procedure_id, slot_index, unit_id, imu_device, imu_serial, imu_model, "
        "simulated, status, result, error, dropped, calibration_id) "
        "SELECT id, 0, unit_id, imu_device, imu_serial, imu_model, simulated, "
        "CASE WHEN state = 'done' THEN 'done' WHEN state = 'aborted' THEN 'aborted' ELSE 'active' END, "
        "result, error, NULL, calibration_id FROM procedures")
    with op.batch_alter_table("procedure_captures") as b:
        b.add_column(sa.Column("slot_index", sa.Integer(), nullable=False, server_default="0"))
        b.drop_constraint("uq_procedure_captures_procedure_id", type_="unique")
        b.create_unique_constraint("uq_procedure_captures_procedure_id",
                                   ["procedure_id", "slot_index", "step_index", "attempt"])


def downgrade() -> None:
    conn = op.get_bind()
    if conn.exec_driver_sql("SELECT count(*) FROM procedure_captures WHERE slot_index > 0").scalar():
        raise RuntimeError("batch captures exist (slot_index > 0); they cannot be kept under the old unique key")
    with op.batch_alter_table("procedure_captures") as b:
        b.drop_constraint("uq_procedure_captures_procedure_id", type_="unique")
        b.create_unique_constraint("uq_procedure_captures_procedure_id", ["procedure_id", "step_index", "attempt"])
        b.drop_column("slot_index")
    op.drop_index("ix_procedure_slots_imu_device", table_name="procedure_slots")
    op.drop_index("ix_procedure_slots_unit_id", table_name="procedure_slots")
    op.drop_index("ix_procedure_slots_procedure_id", table_name="procedure_slots")
    op.drop_table("procedure_slots")

"""Thermal procedures: ``procedures.kind`` also accepts "thermal"; ``procedures.chamber_device``.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION.

The check constraint is widened as in 0007 (PostgreSQL: drop and re-add;
SQLite: the table's CREATE statement edited in place, the procedure SQLite
documents for changing CHECK constraints,
https://www.sqlite.org/lang_altertable.html "making other kinds of table
schema changes"), which keeps the foreign keys of procedure_captures and
procedure_events pointing at the same table. The new column is nullable
(no default), so adding it rewrites nothing.

Revision ID: 0014_thermalproc
Revises: 0013_techday
Create Date: 2026-12-17
"""
import sqlalchemy as sa
from alembic import op

revision = "0014_thermalproc"
down_revision = "0013_techday"
branch_labels = None
depends_on = None

OLD = "kind IN ('six-face', 'rate-table')"
NEW = "kind IN ('six-face', 'rate-table', 'thermal')"


def _sqlite_swap(old: str, new: str) -> None:
    conn = op.get_bind()
    sql = conn.exec_driver_sql("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'procedures'").scalar()
    if old not in sql:
        raise RuntimeError(f"procedures: expected the check {old!r} in {sql!r}")
    version = conn.exec_driver_sql("PRAGMA schema_version").scalar()
    conn.exec_driver_sql("PRAGMA writable_schema = ON")
    conn.exec_driver_sql("UPDATE sqlite_master SET sql = ? WHERE type = 'table' AND name = 'procedures'",
                         (sql.replace(old, new),))
    conn.exec_driver_sql(f"PRAGMA schema_version = {int(version) + 1}")
    conn.exec_driver_sql("PRAGMA writable_schema = OFF")


def _swap(old: str, new: str) -> None:
    conn = op.get_bind()
    if conn.dialect.name == "postgresql":
        names = [r[0] for r in conn.exec_driver_sql(
            "SELECT conname FROM pg_constraint WHERE conrelid = 'procedures'::regclass AND contype = 'c' "
            "AND position('kind' in pg_get_constraintdef(oid)) > 0")]
        for name in names:
            op.execute(f'ALTER TABLE procedures DROP CONSTRAINT "{name}"')
        name = names[0] if names else "ck_procedures_kind"
        op.execute(f'ALTER TABLE procedures ADD CONSTRAINT "{name}" CHECK ({new})')
    else:
        _sqlite_swap(old, new)


def upgrade() -> None:
    op.add_column("procedures", sa.Column("chamber_device", sa.String(64), nullable=True))
    _swap(OLD, NEW)


def downgrade() -> None:
    if op.get_bind().exec_driver_sql("SELECT count(*) FROM procedures WHERE kind = 'thermal'").scalar():
        raise RuntimeError("thermal procedures exist; they cannot be kept under the old check")
    _swap(NEW, OLD)
    if op.get_bind().dialect.name == "sqlite":
        # SQLite >= 3.35 drops a plain column in place (no table rebuild, the foreign keys stay)
        op.execute("ALTER TABLE procedures DROP COLUMN chamber_device")
    else:
        op.drop_column("procedures", "chamber_device")

"""Records: users and sessions, limits per model, approvals, signing keys; immutability triggers.

Written by hand; names follow imulab.app.db.NAMING_CONVENTION.

Triggers (PostgreSQL: plpgsql functions; SQLite: RAISE(ABORT)) make the
database itself refuse what the service refuses:

* calibrations are inserted as drafts; a draft becomes "approved" only with
  approved_by and approved_at; an approved row changes in one way only
  (status approved -> superseded, nothing else); approved and superseded rows
  are never deleted;
* captures of an approved or superseded calibration are never inserted,
  updated or deleted;
* calibration_approvals and audit_events are insert-only;
* a unique partial index allows one approved revision per unit and kind.

NOTE for later migrations on SQLite: ``batch_alter_table`` on calibrations,
captures, calibration_approvals or audit_events rebuilds the table and drops
its triggers; re-create them (the statements below) in the same migration.
tests/app/test_records.py checks that they exist at head.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14
"""
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)

FROZEN = ("id", "unit_id", "kind", "revision", "method", "parameters", "uncertainty", "checks", "details",
          "conditions", "inputs_sha256", "created_by", "created_at", "approved_by", "approved_at")
LOCKED = "('approved', 'superseded')"

MSG_INSERT = "imulab - a calibration is stored as a draft; POST /api/calibrations/{id}/approve approves it"
MSG_APPROVE = "imulab - a draft becomes approved only with approved_by and approved_at, through the approve endpoint"
MSG_FROZEN = ("imulab - this calibration is approved and immutable (only approved -> superseded may change); "
              "record a new calibration revision instead")
MSG_DELETE = "imulab - an approved or superseded calibration is never deleted"
MSG_CAPTURE = "imulab - the raw captures of an approved or superseded calibration are immutable"
MSG_APPEND = "imulab - {table} is append-only (insert only, never update or delete)"

SQLITE_TRIGGERS = {
    "trg_calibrations_insert_draft": f"""
        CREATE TRIGGER trg_calibrations_insert_draft BEFORE INSERT ON calibrations
        WHEN NEW.status <> 'draft'
        BEGIN SELECT RAISE(ABORT, '{MSG_INSERT}'); END""",
    "trg_calibrations_approve": f"""
        CREATE TRIGGER trg_calibrations_approve BEFORE UPDATE ON calibrations
        WHEN OLD.status = 'draft' AND NEW.status <> 'draft'
             AND (NEW.status <> 'approved' OR NEW.approved_by IS NULL OR NEW.approved_at IS NULL)
        BEGIN SELECT RAISE(ABORT, '{MSG_APPROVE}'); END""",
    "trg_calibrations_immutable": f"""
        CREATE TRIGGER trg_calibrations_immutable BEFORE UPDATE ON calibrations
        WHEN OLD.status IN {LOCKED} AND NOT (OLD.status = 'approved' AND NEW.status = 'superseded'
             AND {' AND '.join(f'NEW.{c} IS OLD.{c}' for c in FROZEN)})
        BEGIN SELECT RAISE(ABORT, '{MSG_FROZEN}'); END""",
    "trg_calibrations_no_delete": f"""
        CREATE TRIGGER trg_calibrations_no_delete BEFORE DELETE ON calibrations
        WHEN OLD.status IN {LOCKED}
        BEGIN SELECT RAISE(ABORT, '{MSG_DELETE}'); END""",
    "trg_captures_frozen_insert": f"""
        CREATE TRIGGER trg_captures_frozen_insert BEFORE INSERT ON captures
        WHEN EXISTS (SELECT 1 FROM calibrations c WHERE c.id = NEW.calibration_id AND c.status IN {LOCKED})
        BEGIN SELECT RAISE(ABORT, '{MSG_CAPTURE}'); END""",
    "trg_captures_frozen_update": f"""
        CREATE TRIGGER trg_captures_frozen_update BEFORE UPDATE ON captures
        WHEN EXISTS (SELECT 1 FROM calibrations c WHERE c.id IN (OLD.calibration_id, NEW.calibration_id)
                     AND c.status IN {LOCKED})
        BEGIN SELECT RAISE(ABORT, '{MSG_CAPTURE}'); END""",
    "trg_captures_frozen_delete": f"""
        CREATE TRIGGER trg_captures_frozen_delete BEFORE DELETE ON captures
        WHEN EXISTS (SELECT 1 FROM calibrations c WHERE c.id = OLD.calibration_id AND c.status IN {LOCKED})
        BEGIN SELECT RAISE(ABORT, '{MSG_CAPTURE}'); END""",
}
for _table in ("calibration_approvals", "audit_events"):
    for _op in ("update", "delete"):
        SQLITE_TRIGGERS[f"trg_{_table}_no_{_op}"] = f"""
        CREATE TRIGGER trg_{_table}_no_{_op} BEFORE {_op.upper()} ON {_table}
        BEGIN SELECT RAISE(ABORT, '{MSG_APPEND.format(table=_table)}'); END"""

_RAISE = "RAISE EXCEPTION USING ERRCODE = 'restrict_violation', MESSAGE = '{}';"
PG_FUNCTIONS = {
    "imulab_calibrations_guard": f"""
        CREATE FUNCTION imulab_calibrations_guard() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
          IF TG_OP = 'INSERT' THEN
            IF NEW.status <> 'draft' THEN {_RAISE.format(MSG_INSERT)} END IF;
            RETURN NEW;
          ELSIF TG_OP = 'DELETE' THEN
            IF OLD.status IN {LOCKED} THEN {_RAISE.format(MSG_DELETE)} END IF;
            RETURN OLD;
          END IF;
          IF OLD.status IN {LOCKED} THEN
            IF NOT (OLD.status = 'approved' AND NEW.status = 'superseded'
                    AND ({', '.join(f'NEW.{c}' for c in FROZEN)})
                        IS NOT DISTINCT FROM ({', '.join(f'OLD.{c}' for c in FROZEN)})) THEN
              {_RAISE.format(MSG_FROZEN)}
            END IF;
          ELSIF NEW.status <> 'draft'
                AND (NEW.status <> 'approved' OR NEW.approved_by IS NULL OR NEW.approved_at IS NULL) THEN
            {_RAISE.format(MSG_APPROVE)}
          END IF;
          RETURN NEW;
        END $$""",
    "imulab_captures_guard": f"""
        CREATE FUNCTION imulab_captures_guard() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
          IF TG_OP IN ('UPDATE', 'DELETE') AND EXISTS (SELECT 1 FROM calibrations c
               WHERE c.id = OLD.calibration_id AND c.status IN {LOCKED}) THEN
            {_RAISE.format(MSG_CAPTURE)}
          END IF;
          IF TG_OP IN ('INSERT', 'UPDATE') AND EXISTS (SELECT 1 FROM calibrations c
               WHERE c.id = NEW.calibration_id AND c.status IN {LOCKED}) THEN
            {_RAISE.format(MSG_CAPTURE)}
          END IF;
          IF TG_OP = 'DELETE' THEN RETURN OLD; END IF;
          RETURN NEW;
        END $$""",
    "imulab_append_only": """
        CREATE FUNCTION imulab_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
          RAISE EXCEPTION USING ERRCODE = 'restrict_violation',
            MESSAGE = 'imulab - ' || TG_TABLE_NAME || ' is append-only (insert only, never update or delete)';
        END $$""",
}
PG_TRIGGERS = {
    "trg_calibrations_guard": ("calibrations", "INSERT OR UPDATE OR DELETE", "imulab_calibrations_guard"),
    "trg_captures_guard": ("captures", "INSERT OR UPDATE OR DELETE", "imulab_captures_guard"),
    "trg_calibration_approvals_append_only": ("calibration_approvals", "UPDATE OR DELETE", "imulab_append_only"),
    "trg_audit_events_append_only": ("audit_events", "UPDATE OR DELETE", "imulab_append_only"),
}


def _create_guards() -> None:
    if op.get_bind().dialect.name == "postgresql":
        for sql in PG_FUNCTIONS.values():
            op.execute(sql)
        for name, (table, events, fn) in PG_TRIGGERS.items():
            op.execute(f"CREATE TRIGGER {name} BEFORE {events} ON {table} FOR EACH ROW EXECUTE FUNCTION {fn}()")
    else:
        for sql in SQLITE_TRIGGERS.values():
            op.execute(sql)


def _drop_guards() -> None:
    if op.get_bind().dialect.name == "postgresql":
        for name, (table, _, _) in PG_TRIGGERS.items():
            op.execute(f"DROP TRIGGER IF EXISTS {name} ON {table}")
        for fn in PG_FUNCTIONS:
            op.execute(f"DROP FUNCTION IF EXISTS {fn}()")
    else:
        for name in SQLITE_TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name}")


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("username", sa.String(64), nullable=False),
        sa.Column("display_name", sa.String(120), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("password_hash", sa.String(255), nullable=False),
        sa.Column("failed_logins", sa.Integer, nullable=False),
        sa.Column("locked_until", TS, nullable=True),
        sa.Column("disabled_at", TS, nullable=True),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("password_changed_at", TS, nullable=False),
        sa.Column("last_login_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_users"),
        sa.UniqueConstraint("username", name="uq_users_username"),
        sa.CheckConstraint("role IN ('technician', 'supervisor', 'admin')", name="ck_users_role"),
    )
    op.create_table(
        "user_sessions",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("user_id", sa.Integer, nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("expires_at", TS, nullable=False),
        sa.Column("revoked_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_user_sessions"),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name="fk_user_sessions_user_id_users", ondelete="CASCADE"),
        sa.UniqueConstraint("token_hash", name="uq_user_sessions_token_hash"),
    )
    op.create_index("ix_user_sessions_user_id", "user_sessions", ["user_id"])
    op.create_table(
        "model_limits",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("model", sa.String(64), nullable=False),
        sa.Column("limits", JSON, nullable=False),
        sa.Column("updated_by", sa.String(120), nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_model_limits"),
        sa.UniqueConstraint("model", name="uq_model_limits_model"),
    )
    op.create_table(
        "calibration_approvals",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("calibration_id", sa.Integer, nullable=False),
        sa.Column("approved_by", sa.String(120), nullable=False),
        sa.Column("display_name", sa.String(120), nullable=True),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("token_id", sa.Integer, nullable=True),
        sa.Column("user_id", sa.Integer, nullable=True),
        sa.Column("approved_at", TS, nullable=False),
        sa.Column("verdict", JSON, nullable=False),
        sa.Column("limits", JSON, nullable=True),
        sa.Column("comment", sa.Text, nullable=True),
        sa.Column("override_reason", sa.Text, nullable=True),
        sa.Column("supersedes_id", sa.Integer, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_calibration_approvals"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"],
                                name="fk_calibration_approvals_calibration_id_calibrations", ondelete="RESTRICT"),
        sa.ForeignKeyConstraint(["token_id"], ["api_tokens.id"], name="fk_calibration_approvals_token_id_api_tokens"),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name="fk_calibration_approvals_user_id_users"),
        sa.ForeignKeyConstraint(["supersedes_id"], ["calibrations.id"],
                                name="fk_calibration_approvals_supersedes_id_calibrations"),
        sa.UniqueConstraint("calibration_id", name="uq_calibration_approvals_calibration_id"),
    )
    op.create_table(
        "signing_keys",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("key_id", sa.String(80), nullable=False),
        sa.Column("algorithm", sa.String(16), nullable=False),
        sa.Column("public_key", sa.LargeBinary, nullable=False),
        sa.Column("private_key_pem", sa.Text, nullable=False),
        sa.Column("encrypted", sa.Boolean, nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("retired_at", TS, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_signing_keys"),
        sa.UniqueConstraint("key_id", name="uq_signing_keys_key_id"),
    )
    with op.batch_alter_table("audit_events") as b:
        b.add_column(sa.Column("user_id", sa.Integer, nullable=True))
        b.create_foreign_key("fk_audit_events_user_id_users", "users", ["user_id"], ["id"])
    # At most one approved (in force) revision per unit and kind.
    op.create_index("ix_calibrations_approved_unit_kind", "calibrations", ["unit_id", "kind"], unique=True,
                    postgresql_where=sa.text("status = 'approved'"), sqlite_where=sa.text("status = 'approved'"))
    _create_guards()


def downgrade() -> None:
    _drop_guards()
    op.drop_index("ix_calibrations_approved_unit_kind", table_name="calibrations")
    with op.batch_alter_table("audit_events") as b:
        b.drop_constraint("fk_audit_events_user_id_users", type_="foreignkey")
        b.drop_column("user_id")
    op.drop_table("signing_keys")
    op.drop_table("calibration_approvals")
    op.drop_table("model_limits")
    op.drop_index("ix_user_sessions_user_id", table_name="user_sessions")
    op.drop_table("user_sessions")
    op.drop_table("users")

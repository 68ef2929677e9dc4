"""Trust: records that cannot be rewritten unnoticed.

* SQLite: INSERT OR REPLACE deletes the row it replaces without firing DELETE
  triggers (unless recursive_triggers is on, which an attacker's connection
  need not turn on), so the append-only and immutability triggers of 0003 could
  be sidestepped. A BEFORE INSERT trigger on each protected table
  (calibrations, captures, calibration_approvals, audit_events) refuses a row
  whose primary key (or natural unique key) exists already; that is exactly
  the case REPLACE would delete. Triggers fire with ``PRAGMA foreign_keys=OFF``
  too, so approved -> draft stays refused without the foreign keys.
* PostgreSQL: BEFORE TRUNCATE statement triggers on the same tables (TRUNCATE
  fires no row triggers; ``TRUNCATE calibrations CASCADE`` fires the trigger
  of every table it reaches).
* Both: a draft becomes approved only when a signed approval row of the same
  approver and time exists (the service now writes that row first), so raw
  SQL can no longer approve a draft without an approval row.
* The audit log becomes a hash chain (``seq``, ``prev_hash``, ``hash``; rule in
  imulab.app.audit.chain); a trigger refuses an event that does not extend it.
  Existing events are chained here, in id order.
* Approvals carry an Ed25519 signature (imulab.app.records.signature). Existing
  approvals are signed here when the workbench key exists and can be loaded
  (IMULAB_SIGNING_KEY_PASSPHRASE set if it is encrypted): that signature,
  with ``signed_at`` = the migration time, attests the record as it stood at
  the upgrade (0003's triggers had kept it unchanged since approval). Without a
  usable key they stay unsigned. Either way, when anything existed before, one
  chained audit event ``audit.chain.start`` lists them (``signed_at_upgrade``,
  ``legacy_unsigned``, approved calibrations without any approval row, and
  calibrations already superseded), so ``imulab audit verify`` reports them as
  legacy, distinctly, and an unsigned approval added later is reported as broken.

The hashing and signing code is the application's (one rule, not two copies).

Revision ID: 0006_trust
Revises: 0005
Create Date: 2026-12-17
"""
import importlib.util
import os
from datetime import datetime, timezone
from pathlib import Path

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects.postgresql import JSONB

revision = "0006_trust"
down_revision = "0005"
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(JSONB(), "postgresql")
TS = sa.DateTime(timezone=True)
GENESIS = "0" * 64


def _m0003():
    """Migration 0003 (its trigger texts, restored on downgrade)."""
    path = Path(__file__).with_name("0003_records.py")
    spec = importlib.util.spec_from_file_location("imulab_m0003", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MSG_REPLACE = ("imulab - {table} row exists already; INSERT OR REPLACE would delete it without a trace "
               "(records are never replaced)")
MSG_TRUNCATE = "imulab - {table} is never truncated (records are kept)"
MSG_CHAIN = ("imulab - an audit event must extend the hash chain: seq = the last seq + 1 and prev_hash = the "
             "last hash (use the application, imulab.app.audit)")
MSG_APPROVE = ("imulab - a draft becomes approved only with approved_by and approved_at, beside its signed "
               "approval row, through the approve endpoint")

#: Protected table -> the SQL condition "a row with NEW's key exists".
EXISTS = {
    "calibrations": "EXISTS (SELECT 1 FROM calibrations WHERE id = NEW.id) OR EXISTS (SELECT 1 FROM calibrations "
                    "WHERE unit_id = NEW.unit_id AND kind = NEW.kind AND revision = NEW.revision)",
    "captures": "EXISTS (SELECT 1 FROM captures WHERE id = NEW.id)",
    "calibration_approvals": "EXISTS (SELECT 1 FROM calibration_approvals WHERE id = NEW.id) "
                             "OR EXISTS (SELECT 1 FROM calibration_approvals WHERE calibration_id = NEW.calibration_id)",
    "audit_events": "EXISTS (SELECT 1 FROM audit_events WHERE id = NEW.id) "
                    "OR EXISTS (SELECT 1 FROM audit_events WHERE seq = NEW.seq)",
}
PROTECTED = tuple(EXISTS)

_HAS_APPROVAL = ("EXISTS (SELECT 1 FROM calibration_approvals a WHERE a.calibration_id = NEW.id "
                 "AND a.approved_by = NEW.approved_by AND a.approved_at = NEW.approved_at "
                 "AND a.signature IS NOT NULL)")

SQLITE_TRIGGERS = {f"trg_{t}_no_replace": f"""
        CREATE TRIGGER trg_{t}_no_replace BEFORE INSERT ON {t}
        WHEN {cond}
        BEGIN SELECT RAISE(ABORT, '{MSG_REPLACE.format(table=t)}'); END""" for t, cond in EXISTS.items()}
SQLITE_TRIGGERS["trg_audit_events_chain"] = f"""
        CREATE TRIGGER trg_audit_events_chain BEFORE INSERT ON audit_events
        WHEN NEW.seq IS NULL OR NEW.hash IS NULL OR NEW.prev_hash IS NULL
             OR NEW.seq IS NOT (SELECT COALESCE(MAX(seq), 0) + 1 FROM audit_events)
             OR NEW.prev_hash IS NOT COALESCE((SELECT hash FROM audit_events WHERE seq = NEW.seq - 1), '{GENESIS}')
        BEGIN SELECT RAISE(ABORT, '{MSG_CHAIN}'); END"""
#: Replaces 0003's trigger of the same name (same rule plus the signed approval row).
SQLITE_APPROVE = f"""
        CREATE TRIGGER trg_calibrations_approve BEFORE UPDATE ON calibrations
        WHEN OLD.status = 'draft' AND NEW.status <> 'draft'
             AND (NEW.status <> 'approved' OR NEW.approved_by IS NULL OR NEW.approved_at IS NULL
                  OR NOT {_HAS_APPROVAL})
        BEGIN SELECT RAISE(ABORT, '{MSG_APPROVE}'); END"""

PG_FUNCTIONS = {
    "imulab_no_truncate": """
        CREATE FUNCTION imulab_no_truncate() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
          RAISE EXCEPTION USING ERRCODE = 'restrict_violation',
            MESSAGE = 'imulab - ' || TG_TABLE_NAME || ' is never truncated (records are kept)';
        END $$""",
    "imulab_audit_chain": f"""
        CREATE FUNCTION imulab_audit_chain() RETURNS trigger LANGUAGE plpgsql AS $$
        DECLARE last_seq integer; last_hash text;
        BEGIN
          SELECT seq, hash INTO last_seq, last_hash FROM audit_events ORDER BY seq DESC NULLS LAST LIMIT 1;
          IF NEW.seq IS NULL OR NEW.hash IS NULL OR NEW.prev_hash IS NULL
             OR NEW.seq IS DISTINCT FROM COALESCE(last_seq, 0) + 1
             OR NEW.prev_hash IS DISTINCT FROM COALESCE(last_hash, '{GENESIS}') THEN
            RAISE EXCEPTION USING ERRCODE = 'restrict_violation', MESSAGE = '{MSG_CHAIN}';
          END IF;
          RETURN NEW;
        END $$""",
}
PG_TRIGGERS = {f"trg_{t}_no_truncate": (t, "TRUNCATE", "imulab_no_truncate", "STATEMENT") for t in PROTECTED}
PG_TRIGGERS["trg_audit_events_chain"] = ("audit_events", "INSERT", "imulab_audit_chain", "ROW")


def _pg_guard(mig, approval_rule: bool) -> str:
    """0003's imulab_calibrations_guard, with or without the signed-approval rule, as CREATE OR REPLACE."""
    sql = mig.PG_FUNCTIONS["imulab_calibrations_guard"].replace("CREATE FUNCTION", "CREATE OR REPLACE FUNCTION", 1)
    old = "OR NEW.approved_by IS NULL OR NEW.approved_at IS NULL)"
    assert old in sql, "migration 0003's calibrations guard changed; update 0006"
    if approval_rule:
        sql = sql.replace(old, f"OR NEW.approved_by IS NULL OR NEW.approved_at IS NULL OR NOT {_HAS_APPROVAL})")
        sql = sql.replace(mig.MSG_APPROVE, MSG_APPROVE)
    return sql


# --------------------------------------------------------------------------- backfill
def _events_table():
    return sa.table("audit_events", sa.column("id", sa.Integer), sa.column("at", TS), sa.column("actor", sa.String),
                    sa.column("role", sa.String), sa.column("token_id", sa.Integer), sa.column("user_id", sa.Integer),
                    sa.column("action", sa.String), sa.column("entity", sa.String),
                    sa.column("entity_id", sa.String), sa.column("unit_serial", sa.String),
                    sa.column("inputs_sha256", sa.String), sa.column("detail", JSON), sa.column("seq", sa.Integer),
                    sa.column("prev_hash", sa.String), sa.column("hash", sa.String))


def _chain_existing(bind) -> tuple[int, str, int]:
    """Number and hash the existing events in id order; (last seq, last hash, count)."""
    from imulab.app.audit.chain import event_hash

    ev = _events_table()
    rows = [dict(r._mapping) for r in bind.execute(sa.select(ev).order_by(ev.c.id))]
    seq, prev = 0, GENESIS
    updates = []
    for r in rows:
        seq += 1
        r["seq"], r["prev_hash"] = seq, prev
        prev = event_hash(r)
        updates.append({"i": r["id"], "s": seq, "p": r["prev_hash"], "h": prev})
    if updates:
        bind.execute(sa.text("UPDATE audit_events SET seq = :s, prev_hash = :p, hash = :h WHERE id = :i"), updates)
    return seq, prev, len(rows)


def _load_signer(bind):
    """The workbench's active key as a Signer, or (None, why) when it is absent or locked."""
    from cryptography.hazmat.primitives import serialization

    from imulab.app.signing.service import PASSPHRASE_ENV, Signer

    row = bind.execute(sa.text("SELECT key_id, public_key, private_key_pem, encrypted FROM signing_keys "
                               "WHERE retired_at IS NULL ORDER BY id LIMIT 1")).first()
    if row is None:
        return None, "the workbench had no signing key yet"
    pw = os.environ.get(PASSPHRASE_ENV)
    if row.encrypted and not pw:
        return None, f"the signing key is encrypted and {PASSPHRASE_ENV} was not set"
    try:
        priv = serialization.load_pem_private_key(row.private_key_pem.encode(),
                                                  password=pw.encode() if row.encrypted else None)
    except (ValueError, TypeError) as exc:
        return None, f"the signing key could not be loaded ({exc})"
    return Signer(key_id=row.key_id, public_raw=bytes(row.public_key), _private=priv), None


def _sign_existing(bind, now: datetime) -> dict:
    from imulab.app.records import signature

    cal = sa.table("calibrations", *(sa.column(c, JSON if c in ("parameters", "uncertainty", "checks", "details",
                                                                 "conditions") else
                                               TS if c.endswith("_at") else sa.String)
                                     for c in signature.CALIBRATION_FIELDS), sa.column("status", sa.String))
    ap = sa.table("calibration_approvals", sa.column("id", sa.Integer),
                  *(sa.column(c, JSON if c in ("verdict", "limits") else TS if c.endswith("_at") else sa.String)
                    for c in signature.APPROVAL_FIELDS))
    approvals = [dict(r._mapping) for r in bind.execute(sa.select(ap).order_by(ap.c.id))]
    locked = {r.id: dict(r._mapping) for r in bind.execute(
        sa.select(cal).where(cal.c.status.in_(("approved", "superseded"))))}
    out = {"signed_at_upgrade": [], "legacy_unsigned": [], "key_id": None, "unsigned_because": None,
           "approved_without_approval_row": sorted(set(locked) - {a["calibration_id"] for a in approvals}),
           "superseded_before_chain": sorted(i for i, c in locked.items() if c["status"] == "superseded")}
    if not approvals:
        return out
    signer, why = _load_signer(bind)
    if signer is None:
        out["legacy_unsigned"] = [a["id"] for a in approvals]
        out["unsigned_because"] = why
        return out
    out["key_id"] = signer.key_id
    for a in approvals:
        c = locked.get(a["calibration_id"])
        if c is None:  # an approval of a draft: nothing true to sign
            out["legacy_unsigned"].append(a["id"])
            continue
        for k in ("id", "unit_id", "revision"):
            c[k] = int(c[k])
        for k in ("calibration_id", "token_id", "user_id", "supersedes_id"):
            a[k] = int(a[k]) if a[k] is not None else None
        a["key_id"], a["signed_at"] = signer.key_id, now
        sig = signature.sign(signer, c, signature.capture_rows(bind, c["id"]), a)
        bind.execute(sa.text("UPDATE calibration_approvals SET key_id = :k, signed_at = :t, signature = :s "
                             "WHERE id = :i"), {"k": signer.key_id, "t": now, "s": sig, "i": a["id"]})
        out["signed_at_upgrade"].append(a["id"])
    return out


def _backfill(bind) -> None:
    """Chain the existing events, sign the existing approvals, and record both in the chain."""
    from imulab.app.audit.chain import event_hash

    pg = bind.dialect.name == "postgresql"
    if pg:
        op.execute("ALTER TABLE audit_events DISABLE TRIGGER trg_audit_events_append_only")
        op.execute("ALTER TABLE calibration_approvals DISABLE TRIGGER trg_calibration_approvals_append_only")
    else:
        for t in ("audit_events", "calibration_approvals"):
            op.execute(f"DROP TRIGGER IF EXISTS trg_{t}_no_update")
    now = datetime.now(timezone.utc)
    seq, prev, n_events = _chain_existing(bind)
    legacy = _sign_existing(bind, now)
    if pg:
        op.execute("ALTER TABLE audit_events ENABLE TRIGGER trg_audit_events_append_only")
        op.execute("ALTER TABLE calibration_approvals ENABLE TRIGGER trg_calibration_approvals_append_only")
    else:
        mig = _m0003()
        for t in ("audit_events", "calibration_approvals"):
            op.execute(mig.SQLITE_TRIGGERS[f"trg_{t}_no_update"])
    if not n_events and not legacy["signed_at_upgrade"] and not legacy["legacy_unsigned"] \
            and not legacy["approved_without_approval_row"]:
        return
    row = {"at": now, "actor": "imulab db upgrade", "role": "system", "token_id": None, "user_id": None,
           "action": "audit.chain.start", "entity": "audit_log", "entity_id": revision, "unit_serial": None,
           "inputs_sha256": None, "detail": {"chained_existing_events": n_events, **legacy},
           "seq": seq + 1, "prev_hash": prev}
    row["hash"] = event_hash(row)
    bind.execute(sa.insert(_events_table()).values(**row))


# --------------------------------------------------------------------------- up / down
def upgrade() -> None:
    bind = op.get_bind()
    pg = bind.dialect.name == "postgresql"
    op.add_column("audit_events", sa.Column("seq", sa.Integer, nullable=True))
    op.add_column("audit_events", sa.Column("prev_hash", sa.String(64), nullable=True))
    op.add_column("audit_events", sa.Column("hash", sa.String(64), nullable=True))
    op.create_index("ix_audit_events_seq", "audit_events", ["seq"], unique=True)
    op.add_column("calibration_approvals", sa.Column("key_id", sa.String(80), nullable=True))
    op.add_column("calibration_approvals", sa.Column("signed_at", TS, nullable=True))
    op.add_column("calibration_approvals", sa.Column("signature", sa.Text, nullable=True))
    _backfill(bind)
    mig = _m0003()
    if pg:
        op.execute(_pg_guard(mig, approval_rule=True))
        for sql in PG_FUNCTIONS.values():
            op.execute(sql)
        for name, (table, events, fn, each) in PG_TRIGGERS.items():
            op.execute(f"CREATE TRIGGER {name} BEFORE {events} ON {table} FOR EACH {each} EXECUTE FUNCTION {fn}()")
    else:
        op.execute("DROP TRIGGER IF EXISTS trg_calibrations_approve")
        op.execute(SQLITE_APPROVE)
        for sql in SQLITE_TRIGGERS.values():
            op.execute(sql)


def downgrade() -> None:
    bind = op.get_bind()
    mig = _m0003()
    if bind.dialect.name == "postgresql":
        for name, (table, *_rest) in PG_TRIGGERS.items():
            op.execute(f"DROP TRIGGER IF EXISTS {name} ON {table}")
        for fn in PG_FUNCTIONS:
            op.execute(f"DROP FUNCTION IF EXISTS {fn}()")
        op.execute(_pg_guard(mig, approval_rule=False))
    else:
        for name in SQLITE_TRIGGERS:
            op.execute(f"DROP TRIGGER IF EXISTS {name}")
        op.execute("DROP TRIGGER IF EXISTS trg_calibrations_approve")
        op.execute(mig.SQLITE_TRIGGERS["trg_calibrations_approve"])
    op.drop_index("ix_audit_events_seq", table_name="audit_events")
    # Plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35): a batch rebuild would drop 0003's triggers.
    for table, cols in (("calibration_approvals", ("signature", "signed_at", "key_id")),
                        ("audit_events", ("hash", "prev_hash", "seq"))):
        for c in cols:
            op.execute(f"ALTER TABLE {table} DROP COLUMN {c}")

"""The audit chain's trigger finds the head by the ``seq`` index (PostgreSQL).

Written by hand. 0006's ``imulab_audit_chain`` read the head with ``ORDER BY seq
DESC NULLS LAST LIMIT 1``, which the ascending unique index on ``seq`` cannot
serve: every insert scanned and sorted the whole audit log (1 ms at 2 500
events, growing with the log) while holding the chain's lock, so every writer
of the lab waited for it. ``seq = (SELECT MAX(seq) ...)`` is the same row (the
largest non-null seq; none in an empty log) found by one backward index step,
as :func:`imulab.app.audit.chain.head` reads it. SQLite's trigger already used
``MAX(seq)``; nothing changes there.

Revision ID: 0018_audit_head
Revises: 0017_vehicle_undo
Create Date: 2026-12-17
"""
from alembic import op

revision = "0018_audit_head"
down_revision = "0017_vehicle_undo"
branch_labels = None
depends_on = None

GENESIS = "0" * 64
MSG_CHAIN = ("imulab - an audit event must extend the hash chain: seq = the last seq + 1 and prev_hash = the "
             "last hash (use the application, imulab.app.audit)")


# The trigger function restated whole, as 0006 wrote it but for its head query: PL/pgSQL has no
# partial CREATE OR REPLACE, and a migration is a frozen snapshot that must not import another
# migration's module (0006 must keep creating what it created then), so the repeat is deliberate.
def _function(head_query: str) -> str:
    return f"""
        CREATE OR REPLACE FUNCTION imulab_audit_chain() RETURNS trigger LANGUAGE plpgsql AS $$
        DECLARE last_seq integer; last_hash text;
        BEGIN
          {head_query}
          IF NEW.seq IS NULL OR NEW.hash IS NULL OR NEW.prev_hash IS NULL
             OR NEW.seq IS DISTINCT FROM COALESCE(last_seq, 0) + 1
             OR NEW.prev_hash IS DISTINCT FROM COALESCE(last_hash, '{GENESIS}') THEN
            RAISE EXCEPTION USING ERRCODE = 'restrict_violation', MESSAGE = '{MSG_CHAIN}';
          END IF;
          RETURN NEW;
        END $$"""


BY_INDEX = ("SELECT seq, hash INTO last_seq, last_hash FROM audit_events "
            "WHERE seq = (SELECT MAX(seq) FROM audit_events);")
BY_SORT = "SELECT seq, hash INTO last_seq, last_hash FROM audit_events ORDER BY seq DESC NULLS LAST LIMIT 1;"


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute(_function(BY_INDEX))


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute(_function(BY_SORT))

"""The audit log as a hash chain: each event carries the hash of the one before it.

Rule (version 1)
    Events are numbered ``seq`` = 1, 2, 3, ... without gaps, in the order they
    were committed. Event ``seq`` stores ``prev_hash``, the ``hash`` of event
    ``seq - 1`` (64 zeros, :data:`GENESIS`, for the first), and

    ``hash = SHA-256(C(content)).hexdigest()`` (lower-case hex)

    where ``content`` is the JSON object

    ``{"v": 1, "seq", "at", "actor", "role", "token_id", "user_id", "action",
    "entity", "entity_id", "unit_serial", "inputs_sha256", "detail",
    "prev_hash"}``

    (the row's columns, absent values as ``null``) and ``C`` is the RFC 8785
    (JCS) canonical form, UTF-8 (:func:`canonical`, the bytes of
    :func:`imulab.app.signing.service.canonical_json`):
    keys sorted by UTF-16 code units, no whitespace, numbers as ECMAScript
    prints them (shortest round-trip digits, ``1.0`` -> ``1``). Two additions
    make every stored value serialisable: ``at`` is the UTC time as
    ``YYYY-MM-DDTHH:MM:SS.ffffffZ`` (always six fraction digits, the
    microseconds both databases keep), and a non-finite float inside
    ``detail`` (SQLite's JSON can hold one) is the string ``"NaN"``,
    ``"Infinity"`` or ``"-Infinity"``.

    Changing, removing or inserting an event anywhere breaks either its own
    hash or the next event's ``prev_hash``; ``imulab audit verify``
    (:mod:`imulab.app.tools.audit_verify`) walks the chain and names the first
    broken event.

Appending
    :func:`imulab.app.audit.repository.record` queues the event on the
    session; :func:`append_pending` chains and inserts the queue just before
    the session commits (a ``before_commit`` hook), so the chain's lock is the
    last one a transaction takes and is held only for its commit. Writers are
    serialised so the chain never forks: SQLite's write lock already does
    (``BEGIN IMMEDIATE``); on PostgreSQL a transaction-level advisory lock
    (:data:`PG_LOCK_KEY`), taken in its own statement before the head is read
    (the two sent as one simple query: one round trip, :func:`locked_head`),
    so under READ COMMITTED (the default the app uses) the read sees the head
    the previous holder committed. Every writer waits for the holder's round
    trips, so the lock covers three: the lock and head, the event's insert,
    the commit. The database itself refuses an event that
    does not extend the chain (``seq`` = last + 1 and ``prev_hash`` = the last
    hash: trigger of migration 0006), so a writer that skipped the lock fails
    instead of forking the chain.

Limits (stated, not hidden)
    The chain is keyless: whoever can disable the triggers and knows this rule
    can rewrite the tail and recompute every hash after it, or cut the tail
    off. ``imulab audit verify`` prints the head (seq and hash); noting it
    outside the database (a lab logbook, a signed report) anchors everything
    before it. Approvals are additionally signed with the workbench key
    (:mod:`imulab.app.records.signature`).
"""

from __future__ import annotations

import hashlib
import json
import math
from datetime import datetime, timezone

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.orm import Session

from ..signing.service import canonical_json

CHAIN_VERSION = 1
GENESIS = "0" * 64
#: The session.info key of the events waiting for the commit.
PENDING = "imulab_audit_pending"
#: pg_advisory_xact_lock key of the audit chain (ASCII "imulabAU").
PG_LOCK_KEY = 0x696D756C61624155
FIELDS = ("seq", "at", "actor", "role", "token_id", "user_id", "action", "entity", "entity_id", "unit_serial",
          "inputs_sha256", "detail", "prev_hash")


def format_time(t: datetime | str | None) -> str | None:
    """A time as ``YYYY-MM-DDTHH:MM:SS.ffffffZ`` in UTC (naive times are UTC)."""
    if t is None:
        return None
    if isinstance(t, str):  # a raw SQLite value, read without the column type
        t = datetime.fromisoformat(t)
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def jsonable(value):
    """``value`` with non-finite floats as strings, so RFC 8785 can serialise it."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


class _NotPlain(Exception):
    pass


def _plain(value):
    """``value`` where json.dumps prints what RFC 8785 prints, else :class:`_NotPlain`.

    That holds for strings (json's C escaper without ensure_ascii is ECMAScript's), booleans,
    null, integers below 2**53 and integral floats below 2**53 (printed as integers, as
    ECMAScript does), in objects whose keys are ASCII (so code-point and UTF-16 order agree).
    Any other float has its own ECMAScript spelling, left to the general serialiser.
    """
    if isinstance(value, str) or value is None or value is True or value is False:
        return value
    if isinstance(value, int):
        if abs(value) < _2_53:
            return value
        raise _NotPlain
    if isinstance(value, float):
        if not math.isfinite(value):
            return jsonable(value)
        if value.is_integer() and abs(value) < _2_53:
            return int(value)
        raise _NotPlain
    if isinstance(value, dict):
        if not all(isinstance(k, str) and k.isascii() for k in value):
            raise _NotPlain
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    raise _NotPlain


_2_53 = 2 ** 53


def canonical(value) -> bytes:
    """RFC 8785 bytes of ``value`` (after :func:`jsonable`): json.dumps when that prints the
    same bytes (most audit events: no fractional numbers), the general serialiser otherwise."""
    try:
        plain = _plain(value)
    except _NotPlain:
        return canonical_json(jsonable(value))
    return json.dumps(plain, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def content(row) -> dict:
    """The hashed content of an event (an AuditEvent or a row mapping)."""
    get = row.get if isinstance(row, dict) else (lambda k: getattr(row, k))
    doc = {k: get(k) for k in FIELDS}
    doc["at"] = format_time(doc["at"])
    doc["detail"] = doc["detail"] if doc["detail"] is not None else {}
    doc["v"] = CHAIN_VERSION
    return doc


def event_hash(row) -> str:
    """SHA-256 (hex) of the canonical content of an event, ``prev_hash`` included."""
    return hashlib.sha256(canonical(content(row))).hexdigest()


def head(session_or_conn) -> tuple[int, str]:
    """(seq, hash) of the last event, or (0, GENESIS) for an empty log."""
    row = session_or_conn.execute(sa.text(
        "SELECT seq, hash FROM audit_events WHERE seq = (SELECT MAX(seq) FROM audit_events)")).first()
    return (int(row[0]), row[1]) if row is not None else (0, GENESIS)


def lock(session_or_conn) -> None:
    """Serialise chain appends until the transaction ends (PostgreSQL; SQLite holds its write lock)."""
    bind = session_or_conn.get_bind() if isinstance(session_or_conn, Session) else session_or_conn
    if bind.dialect.name == "postgresql":
        session_or_conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": PG_LOCK_KEY})


#: The chain's lock, then its head: two statements sent as one simple query (one round trip). Each statement
#: of a simple query takes its own snapshot under READ COMMITTED, so the head is read after the lock is
#: granted and is the one the previous holder committed.
_PG_LOCKED_HEAD = (f"SELECT pg_advisory_xact_lock({PG_LOCK_KEY}); "
                   "SELECT seq, hash FROM audit_events WHERE seq = (SELECT MAX(seq) FROM audit_events)")


def locked_head(session: Session) -> tuple[int, str]:
    """:func:`lock` then :func:`head`: the head as no other writer can move it until this transaction ends.

    On PostgreSQL in one round trip (the lock is held from there to the commit, so each round trip in it
    is every other writer's wait: the commit's own, the event's insert and this one are all there are)."""
    if session.get_bind().dialect.name != "postgresql":
        return head(session)  # SQLite: the transaction holds the write lock since its BEGIN IMMEDIATE
    cursor = session.connection().connection.cursor()  # the session's connection, in its transaction
    try:
        cursor.execute(_PG_LOCKED_HEAD)  # no parameters: psycopg sends it as one simple query
        cursor.nextset()
        row = cursor.fetchone()
    finally:
        cursor.close()
    return (int(row[0]), row[1]) if row is not None else (0, GENESIS)


def link(events, seq: int, prev: str) -> tuple[int, str]:
    """Number and hash ``events`` (in order) after (seq, prev); returns the new head."""
    for ev in events:
        seq += 1
        ev.seq, ev.prev_hash = seq, prev
        ev.hash = prev = event_hash(ev)
    return seq, prev


def append_pending(session: Session) -> None:
    """Chain and add the events :func:`~imulab.app.audit.repository.record` queued on ``session``."""
    pending = session.info.pop(PENDING, None)
    if not pending:
        return
    seq, prev = locked_head(session)
    link(pending, seq, prev)
    session.add_all(pending)
    session.flush()


@event.listens_for(Session, "before_commit")
def _before_commit(session: Session) -> None:
    append_pending(session)


@event.listens_for(Session, "after_transaction_end")
def _after_transaction_end(session: Session, transaction) -> None:
    # A rolled-back (or closed) outermost transaction takes its queued events with it.
    if transaction.parent is None and not transaction.nested:
        session.info.pop(PENDING, None)

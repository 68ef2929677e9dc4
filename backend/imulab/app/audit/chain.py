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
    (:data:`PG_LOCK_KEY`), taken in its own statement before the head is read,
    so under READ COMMITTED (the default the app uses) the read sees the head
    the previous holder committed. Every writer waits for the holder's round
    trips (and, in a busy server, for the holder's thread to get the GIL back
    after each), so on PostgreSQL (psycopg) the append is one simple query
    (:func:`_pg_append`): the lock, then each event's insert, which reads the
    head and computes the hash itself, SHA-256 of the canonical bytes above
    with the head's hash and seq spliced in (:func:`_split`; the same rule,
    so old and new events verify alike), then, when the session owns its
    transaction (the app's sessions), the COMMIT: the lock is held only while
    PostgreSQL runs that query and flushes the commit, for no round trip.
    (Else over two, this one and the commit; the three of :func:`locked_head`,
    the event's insert and the commit when a stand-in of the split occurs in
    the content, and on SQLite.) The database itself refuses an event that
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
import secrets
from datetime import datetime, timezone

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.orm import Session, make_transient_to_detached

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
    parts = _pg_parts(session, pending)
    if parts is not None:
        return _pg_append(session, pending, parts)
    seq, prev = locked_head(session)
    link(pending, seq, prev)
    session.add_all(pending)
    session.flush()


#: The head as one row, (0, GENESIS) for an empty log: the largest seq by one backward index step.
_PG_HEAD_ROW = (f"(SELECT COALESCE(m.seq, 0) AS seq, COALESCE(e.hash, '{GENESIS}') AS hash "
                "FROM (SELECT MAX(seq) AS seq FROM audit_events) m LEFT JOIN audit_events e ON e.seq = m.seq) h")
_PG_COLUMNS = ("at", "actor", "role", "token_id", "user_id", "action", "entity", "entity_id", "unit_serial",
               "inputs_sha256", "detail")
#: One event's insert, chained to the head PostgreSQL reads in the same statement: the hash is SHA-256 of
#: the canonical bytes with the head's hash and seq + 1 spliced in (``C(content) = a || prev_hash || b ||
#: seq || c``, the rule above unchanged), so no round trip back to Python is needed while the lock is held.
_PG_INSERT = (f"INSERT INTO audit_events ({', '.join(_PG_COLUMNS)}, seq, prev_hash, hash) "
              f"SELECT {', '.join(['%s'] * (len(_PG_COLUMNS) - 1))}, %s::jsonb, h.seq + 1, h.hash, "
              "encode(sha256(%s || convert_to(h.hash, 'UTF8') || %s || convert_to((h.seq + 1)::text, 'UTF8') "
              f"|| %s), 'hex') FROM {_PG_HEAD_ROW} RETURNING id, seq, prev_hash, hash")


def _split(ev) -> tuple[bytes, bytes, bytes] | None:
    """(a, b, c) with ``C(content(ev)) = a + prev_hash + b + str(seq) + c`` for every prev_hash and seq,
    or None when the stand-ins are not found exactly once each (then the event is hashed in Python)."""
    token, number = secrets.token_hex(16), secrets.randbelow(10 ** 15) + 10 ** 15
    ev.prev_hash, ev.seq = token, number
    try:
        doc = canonical(content(ev))
    finally:
        ev.prev_hash = ev.seq = None
    at_prev, at_seq = f'"prev_hash":"{token}"'.encode(), f'"seq":{number}'.encode()
    if doc.count(at_prev) != 1 or doc.count(at_seq) != 1 or doc.index(at_prev) > doc.index(at_seq):
        return None
    a, rest = doc.split(token.encode())
    b, c = rest.split(str(number).encode())
    return a, b, c


def _pg_parts(session: Session, pending) -> list | None:
    """The split canonical bytes of each event when they can be chained in PostgreSQL (psycopg), else None."""
    if session.get_bind().dialect.name != "postgresql" or session.get_bind().dialect.driver != "psycopg":
        return None
    parts = [_split(ev) for ev in pending]
    return None if any(p is None for p in parts) else parts


def _owns_transaction(session: Session) -> bool:
    """Whether the commit ending this session's transaction ends the database's: the session is bound to
    an engine (its own connection and transaction, as the app's sessions are) and not in a savepoint (a
    ``before_commit`` also fires when one is released). Not so for a session joined to a connection's
    transaction (the tests' sessions: their commits release savepoints of a transaction never committed)."""
    return isinstance(session.bind, sa.Engine) and not session.in_nested_transaction()


def _pg_append(session: Session, pending, parts) -> None:
    """Lock, chain and insert every event in one simple query, and commit in it when the session owns its
    transaction: the lock is then held for no round trip at all, only while PostgreSQL runs the query
    (else over two: this one and the commit's). Each statement of a simple query takes its own snapshot
    under READ COMMITTED, so each insert reads the head after the lock is granted (and after the previous
    insert of this transaction). The session's own COMMIT that follows is a no-op (psycopg sends none on
    an idle connection); nothing is left to flush by then (everything was flushed before the lock)."""
    import psycopg  # the driver of this dialect, already loaded

    serialize = session.get_bind().dialect._json_serializer or json.dumps
    params: list = []
    for ev, (a, b, c) in zip(pending, parts):
        params += [getattr(ev, k) for k in _PG_COLUMNS[:-1]] + [serialize(ev.detail), a, b, c]
    session.flush()  # the change the events describe first, as the ORM path orders it
    commit = _owns_transaction(session) and session._is_clean()
    query = "; ".join([f"SELECT pg_advisory_xact_lock({PG_LOCK_KEY})"] + [_PG_INSERT] * len(pending)
                      + (["COMMIT"] if commit else []))
    with psycopg.ClientCursor(session.connection().connection.dbapi_connection) as cursor:
        cursor.execute(query, params)
        for ev, (a, b, c) in zip(pending, parts):
            cursor.nextset()
            ev.id, ev.seq, ev.prev_hash, ev.hash = cursor.fetchone()
            if hashlib.sha256(a + ev.prev_hash.encode() + b + str(ev.seq).encode() + c).hexdigest() != ev.hash:
                raise RuntimeError("the audit chain's hash computed in PostgreSQL differs from the rule")
    for ev in pending:
        make_transient_to_detached(ev)
        session.add(ev)


@event.listens_for(Session, "before_commit")
def _before_commit(session: Session) -> None:
    append_pending(session)


@event.listens_for(Session, "after_transaction_end")
def _after_transaction_end(session: Session, transaction) -> None:
    # A rolled-back (or closed) outermost transaction takes its queued events with it.
    if transaction.parent is None and not transaction.nested:
        session.info.pop(PENDING, None)

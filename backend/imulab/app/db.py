"""Database engine, sessions and migrations.

SQLite (the embedded default, ``var/imulab.db``) runs in WAL mode with foreign
keys on; PostgreSQL works by URL (``postgresql+psycopg://...``). The schema is
owned by the hand-written Alembic migrations in ``migrations/``; the ORM
metadata below only mirrors it (a test compares the two).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from datetime import datetime, timezone
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import make_url
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker

from .busy import Busy
from .busy import busy_timeout_s as busy_timeout_s_default

#: Constraint names are spelled out so migrations can drop them by name on every
#: backend (SQLite has no names of its own for them).
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: Set for requests that only read (GET): their SQLite transactions begin
#: deferred instead of taking the write lock (see make_engine).
READ_ONLY: ContextVar[bool] = ContextVar("imulab_read_only", default=False)



@contextmanager
def read_only():
    """Transactions begun inside only read (SQLite: a deferred BEGIN, no write lock)."""
    token = READ_ONLY.set(True)
    try:
        yield
    finally:
        READ_ONLY.reset(token)


#: JSON on SQLite, JSONB on PostgreSQL.
JSONType = sa.JSON().with_variant(JSONB(), "postgresql")

ROOT = Path(__file__).resolve().parents[3]
MIGRATIONS = ROOT / "migrations"


class Base(DeclarativeBase):
    metadata = sa.MetaData(naming_convention=NAMING_CONVENTION)


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(sa.types.TypeDecorator):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


def _prepare_sqlite_path(url) -> None:
    db = url.database
    if db and db != ":memory:" and not db.startswith("file:"):
        Path(db).parent.mkdir(parents=True, exist_ok=True)


#: conn.info key: this connection holds the engine's write gate.
_GATE = "imulab_write_gate"


def make_engine(url: str, *, busy_timeout_s: float | None = None, **kw) -> sa.Engine:
    """An engine for ``url`` with the per-backend settings this app relies on.

    Every wait is bounded by ``busy_timeout_s`` (default
    :func:`imulab.app.busy.busy_timeout_s`); past it a
    :class:`~imulab.app.busy.Busy` (or the driver's lock error) says "retry
    later", which the API answers with 503.
    """
    bound = busy_timeout_s_default() if busy_timeout_s is None else float(busy_timeout_s)
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        _prepare_sqlite_path(u)
        file_db = bool(u.database) and u.database != ":memory:"
        if file_db and "poolclass" not in kw:
            # SQLite connections are cheap; a request holds one only for its short reads and
            # its short write, and waits for the write gate with it (so the pool is no limit).
            kw = {"pool_size": 8, "max_overflow": 64, "pool_timeout": bound, **kw}
        engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": bound}, **kw)
        # One writer at a time in this process, queued here (woken the moment the writer
        # before commits) rather than in SQLite's busy handler, which polls with sleeps of
        # up to 100 ms; other processes (the CLI) still meet SQLite's own busy timeout.
        gate = threading.Lock()

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_conn, _):
            # Let SQLAlchemy, not pysqlite, emit BEGIN so SAVEPOINTs work (the
            # tests roll every test back), and turn on what SQLite leaves off.
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA foreign_keys=ON")
            if u.database and u.database != ":memory:":
                cur.execute("PRAGMA journal_mode=WAL")
                cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        def _release(info) -> None:
            if info.pop(_GATE, False):
                gate.release()

        @event.listens_for(engine, "begin")
        def _on_begin(conn):
            if READ_ONLY.get():
                conn.exec_driver_sql("BEGIN")  # reads: readers never block anyone in WAL mode
                return
            # IMMEDIATE: take the write lock up front. With a deferred BEGIN, a
            # transaction that read before another connection committed cannot
            # become a writer in WAL mode and fails at once ("database is
            # locked") instead of waiting; the recorder commits every second.
            t0 = time.monotonic()
            if not gate.acquire(timeout=bound):
                raise Busy(f"waited {bound:g} s for the database write lock")
            conn.info[_GATE] = True
            try:
                left = max(bound - (time.monotonic() - t0), 0.01)
                conn.exec_driver_sql(f"PRAGMA busy_timeout = {int(left * 1000)}")
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            except BaseException:
                _release(conn.info)
                raise

        @event.listens_for(engine, "commit")
        def _on_commit(conn):
            _release(conn.info)

        @event.listens_for(engine, "rollback")
        def _on_rollback(conn):
            _release(conn.info)

        @event.listens_for(engine.pool, "checkin")
        def _on_checkin(dbapi_conn, record):
            _release(record.info)  # never leave the gate with a connection back in the pool

        return engine
    # PostgreSQL: a lock (a unit's row, an Idempotency-Key being written) or a free
    # connection is waited for at most ``bound``.
    connect_args = kw.pop("connect_args", {})
    if u.get_backend_name() == "postgresql" and "options" not in connect_args:
        connect_args["options"] = f"-c lock_timeout={int(bound * 1000)}"
    kw.setdefault("pool_timeout", bound)
    engine = sa.create_engine(url, connect_args=connect_args, **kw)
    _ping_idle_connections(engine)
    return engine


#: A pooled connection idle for longer than this is pinged before it is handed out (seconds).
PING_IDLE_S = 2.0


def _ping_idle_connections(engine: sa.Engine) -> None:
    """SQLAlchemy's pre-ping, for connections that sat in the pool: one that fails its ping (the server
    restarted, a proxy dropped it) is replaced before a request sees it. A connection back in the pool
    for less than :data:`PING_IDLE_S` is handed out as it is: under load a connection is reused within
    milliseconds, and the ping was a round trip in each of a request's three transactions."""

    @event.listens_for(engine.pool, "checkin")
    def _checked_in(dbapi_conn, record):
        record.info["imulab_idle_since"] = time.monotonic()

    @event.listens_for(engine.pool, "checkout")
    def _checkout(dbapi_conn, record, proxy):
        since = record.info.pop("imulab_idle_since", None)
        if since is None or time.monotonic() - since < PING_IDLE_S:
            return
        try:
            engine.dialect.do_ping(dbapi_conn)
        except Exception as exc:  # noqa: BLE001 - any failure: the pool drops it and connects anew
            raise sa.exc.DisconnectionError(f"pooled connection failed its ping: {exc}") from exc


def make_sessionmaker(engine: sa.Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    session = factory()
    try:
        yield session
    except Exception:
        session.rollback()
        raise
    finally:
        session.close()


def alembic_config(url: str):
    # alembic (~0.5 s to load) only where a process migrates or reads the revision, not in every user of the engine
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (``imulab db upgrade``)."""
    # alembic loads only to migrate (see alembic_config)
    from alembic import command

    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        _prepare_sqlite_path(u)
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    # alembic loads only to migrate (see alembic_config)
    from alembic import command

    command.downgrade(alembic_config(url), revision)


def current_revision(engine: sa.Engine) -> str | None:
    # alembic loads only to read the revision (see alembic_config)
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str:
    # alembic loads only to read the revision (see alembic_config)
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()

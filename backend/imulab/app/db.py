"""Database engine, sessions and migrations.

SQLite (the embedded default, ``var/imulab.db``) runs in WAL mode with foreign
keys on; PostgreSQL works by URL (``postgresql+psycopg://...``). The schema is
owned by the hand-written Alembic migrations in ``migrations/``; the ORM
metadata below only mirrors it (a test compares the two).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextvars import ContextVar
from datetime import datetime, timezone
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import make_url
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker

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


def make_engine(url: str, **kw) -> sa.Engine:
    """An engine for ``url`` with the per-backend settings this app relies on."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        _prepare_sqlite_path(u)
        engine = sa.create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, **kw)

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

        @event.listens_for(engine, "begin")
        def _on_begin(conn):
            if READ_ONLY.get():
                conn.exec_driver_sql("BEGIN")  # a GET: readers never block anyone in WAL mode
                return
            # IMMEDIATE: take the write lock up front. With a deferred BEGIN, a
            # transaction that read before another connection committed cannot
            # become a writer in WAL mode and fails at once ("database is
            # locked") instead of waiting; the recorder commits every second.
            conn.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    return sa.create_engine(url, pool_pre_ping=True, **kw)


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
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (``imulab db upgrade``)."""
    from alembic import command

    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        _prepare_sqlite_path(u)
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    from alembic import command

    command.downgrade(alembic_config(url), revision)


def current_revision(engine: sa.Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()

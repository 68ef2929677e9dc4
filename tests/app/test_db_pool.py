"""The PostgreSQL pool pings a connection that sat idle (db.PING_IDLE_S), and one that failed its ping is
replaced before a request sees it; a connection reused at once is handed out without a ping."""

from __future__ import annotations

import pytest
import sqlalchemy as sa

from imulab.app import db

from tests.conftest import is_postgres

pytestmark = pytest.mark.skipif(not is_postgres(), reason="PostgreSQL's connection pool")


def _pid(engine) -> int:
    with engine.connect() as c:
        return c.scalar(sa.text("SELECT pg_backend_pid()"))


def test_an_idle_connection_killed_under_the_pool_is_replaced(db_url, engine, monkeypatch):
    pool_engine = db.make_engine(db_url, pool_size=1, max_overflow=0)
    try:
        first = _pid(pool_engine)
        with engine.connect() as other:
            assert other.scalar(sa.text("SELECT pg_terminate_backend(:p)"), {"p": first})
        monkeypatch.setattr(db, "PING_IDLE_S", 0.0)  # idle long enough: pinged, found dead, replaced
        assert _pid(pool_engine) != first
    finally:
        pool_engine.dispose()


def test_a_connection_reused_at_once_is_not_pinged(db_url):
    pool_engine = db.make_engine(db_url, pool_size=1, max_overflow=0)
    pings = []
    ping = pool_engine.dialect.do_ping
    pool_engine.dialect.do_ping = lambda conn: (pings.append(1), ping(conn))[1]
    try:
        assert _pid(pool_engine) == _pid(pool_engine) == _pid(pool_engine)
        assert pings == []
    finally:
        pool_engine.dispose()

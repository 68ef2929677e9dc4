"""Shared fixtures.

The database under test comes from ``IMULAB_TEST_DATABASE``: ``sqlite`` (the
default: a temporary file) or a PostgreSQL URL (``make test`` runs the app and
browser tests a second time against ``postgresql+psycopg://postgres@127.0.0.1:5432/test``).
The schema is built by the migrations themselves; each test runs inside a
transaction that is rolled back, so tests never see each other's rows.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

import pytest

# Most tests record and approve with one admin token; the four-eyes rule (on by default in the
# product) is turned on by the tests of that rule (tests/app/test_lab.py) and the day's journey.
os.environ.setdefault("IMULAB_APPROVAL_FOUR_EYES", "0")

ROOT = Path(__file__).resolve().parents[1]
#: Real recordings shipped with the tests (each folder with its origin and licence).
TEST_DATA = ROOT / "tests" / "data"
SHARED_DATA = TEST_DATA  # former name


def _test_database() -> str:
    return os.environ.get("IMULAB_TEST_DATABASE", "sqlite")


def is_postgres() -> bool:
    return _test_database().startswith("postgresql")


def wait_until_warm(app, limit_s: float = 120.0) -> None:
    """Wait for the started app's kernel warm-up thread (until then ``GET /api/ready`` answers 503, as it
    should; a loaded machine loads numba slowly)."""
    import time

    deadline = time.monotonic() + limit_s
    while getattr(app.state, "kernels", None) == "warming" and time.monotonic() < deadline:
        time.sleep(0.05)


@pytest.fixture(scope="session")
def db_url(tmp_path_factory) -> str:
    target = _test_database()
    if target == "sqlite":
        return f"sqlite:///{tmp_path_factory.mktemp('db') / 'imulab-test.db'}"
    import sqlalchemy as sa

    eng = sa.create_engine(target, isolation_level="AUTOCOMMIT")
    try:
        with eng.connect() as c:
            c.exec_driver_sql("DROP SCHEMA IF EXISTS public CASCADE")
            c.exec_driver_sql("DROP SCHEMA IF EXISTS procrastinate CASCADE")  # the job engine's (migration 0010)
            c.exec_driver_sql("CREATE SCHEMA public")
    finally:
        eng.dispose()
    return target


@pytest.fixture(scope="session")
def engine(db_url):
    from imulab.app.db import make_engine, upgrade

    upgrade(db_url)
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture()
def connection(engine):
    conn = engine.connect()
    trans = conn.begin()
    try:
        yield conn
    finally:
        trans.rollback()
        conn.close()


@pytest.fixture()
def session_factory(connection):
    from sqlalchemy.orm import sessionmaker

    # Every commit inside the app becomes a SAVEPOINT release of the outer,
    # never-committed transaction.
    return sessionmaker(bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False)


@pytest.fixture()
def app(db_url, session_factory):
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    return create_app(Settings(database_url=db_url, max_body_bytes=2 * 1024 * 1024, jobs_mode="inline"),
                      session_factory=session_factory)


@pytest.fixture()
def client(app):
    from fastapi.testclient import TestClient

    with TestClient(app) as c:
        yield c


@pytest.fixture()
def tokens(session_factory) -> dict[str, str]:
    """One token per role: ``{role: token}``."""
    from imulab.app.auth.service import create_token

    out = {}
    with session_factory() as s:
        for role in ("fixture", "technician", "supervisor", "admin"):
            _, out[role] = create_token(s, role=role, name=f"test-{role}")
        s.commit()
    return out


@pytest.fixture()
def auth(tokens):
    """``auth("technician")`` -> headers for that role."""
    return lambda role="technician": {"Authorization": f"Bearer {tokens[role]}"}


@pytest.fixture()
def unit(client, auth) -> str:
    serial = f"GX3-{uuid.uuid4().hex[:8]}"
    r = client.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=auth("fixture"))
    assert r.status_code == 201, r.text
    return serial


@contextlib.contextmanager
def empty_database(directory: Path, prefix: str = "imulab_t", sqlite_name: str = "fresh.db"):
    """The URL of a new, empty database of the backend under test, dropped when the block ends.

    SQLite: a file in ``directory``; PostgreSQL: a database named ``<prefix>_<random>`` beside the one of
    ``IMULAB_TEST_DATABASE``, created and dropped (``WITH (FORCE)``: a server still connected does not
    keep it).
    """
    target = _test_database()
    if target == "sqlite":
        yield f"sqlite:///{directory / sqlite_name}"
        return
    import sqlalchemy as sa
    from sqlalchemy.engine import make_url

    name = f"{prefix}_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(make_url(target).set(database="postgres"), isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{name}"')
    try:
        yield make_url(target).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


@pytest.fixture()
def fresh_database(tmp_path):
    """A URL of an empty database of the backend under test (dropped afterwards)."""
    with empty_database(tmp_path) as url:
        yield url


@pytest.fixture()
def make_sim(tmp_path):
    """``make_sim(seed=..., **kw)`` -> a started SimulatedGX3 on ``tmp_path/gx3-N`` (closed afterwards)."""
    from imulab.devices.simulators import SimulatedGX3

    sims = []

    def make(seed=11, **kw):
        sim = SimulatedGX3(seed, link=str(tmp_path / f"gx3-{len(sims)}"), **kw).start()
        sims.append(sim)
        return sim

    yield make
    for s in sims:
        s.close()

"""Every operation of the OpenAPI, fuzzed by schemathesis against the app, as admin and as fixture.

All of schemathesis' checks run (no server error, status codes and content types documented, response
bodies and headers conform to the schema, negative data rejected, 405 for methods a path does not have,
auth not ignored, ...), with positive and negative data, a fixed seed and derandomized generation, so a
run is repeatable; the budget (``MAX_EXAMPLES`` per operation) keeps the file to a few minutes on two
cores. The app runs in-process (schemathesis' ASGI transport) inside the usual rolled-back transaction,
so it runs on SQLite and on PostgreSQL alike. Any 5xx fails the test: ``test_no_server_errors`` counts
them over both roles.

Exclusions and adjustments (each a comment where it is made):
* ``positive_data_acceptance`` also expects 422: a request can match the JSON Schema and still be
  refused by the numerical core (six faces that do not determine a matrix, a record too short for one
  Allan cluster, an NMEA log without a fix): rules no JSON Schema states.
* The caller's token is checked before each call and recreated if a fuzzed ``DELETE /api/tokens/{id}``
  revoked it, so revocation is fuzzed too without ending the run.
"""

from __future__ import annotations

import collections
import os

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.config import SchemathesisConfig

from tests.conftest import wait_until_warm

#: Examples per operation and generation mode; measured: see the module docstring of the report.
MAX_EXAMPLES = int(os.environ.get("IMULAB_SCHEMATHESIS_EXAMPLES", "10"))
SEED = 20261217
POSITIVE = ["2xx", "401", "403", "404", "409", "422"]

#: Every response seen, by role: {role: Counter(status)}; read by test_no_server_errors.
SEEN: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
SERVER_ERRORS: list[str] = []


def _config(*, coverage: bool) -> SchemathesisConfig:
    return SchemathesisConfig.from_dict({
        "seed": SEED,
        "generation": {"mode": "all", "max-examples": MAX_EXAMPLES, "deterministic": True, "database": "none"},
        # The coverage phase (boundary values, every missing or malformed parameter, undeclared methods) is
        # deterministic and most of the requests: the inputs it makes are the same for every role, so the fixture
        # run keeps the examples and fuzzing phases only (its own concern is what a fixture may do).
        "phases": {"coverage": {"enabled": coverage}},
        "checks": {
            # See the module docstring: the numerical core refuses data no JSON Schema describes.
            "positive_data_acceptance": {"expected-statuses": POSITIVE},
        },
        # Logging out and changing a password need a browser session: with the bearer token of this test they are
        # a documented 400 (the credential, not the data, is refused).
        "operations": [{"include-path-regex": "^/api/session", "include-method-regex": "(?i)^(DELETE|PUT)$",
                        "checks": {"positive_data_acceptance": {"expected-statuses": [*POSITIVE, "400"]}}}],
    })


def _openapi() -> dict:
    """The app's OpenAPI, built without a database (only the routes are read)."""
    from sqlalchemy.orm import sessionmaker

    from imulab.app.config import Settings
    from imulab.app.main import create_app

    return create_app(Settings(database_url="sqlite://"), session_factory=sessionmaker()).openapi()


OPENAPI = _openapi()
as_admin = schemathesis.openapi.from_dict(OPENAPI, config=_config(coverage=True))
as_fixture = schemathesis.openapi.from_dict(OPENAPI, config=_config(coverage=False))


@pytest.fixture(scope="module")
def st_app(engine, db_url):
    """One app for the module, in one transaction rolled back at the end (as conftest's ``app``, module-wide).

    Module-wide so that what one operation creates (units, tokens, users) is there for the next ones, and
    the app is built and started once, not per operation.
    """
    from argon2 import PasswordHasher
    from fastapi.testclient import TestClient
    from sqlalchemy.orm import sessionmaker

    from imulab.app.config import Settings
    from imulab.app.main import create_app
    from imulab.app.users import service

    mp = pytest.MonkeyPatch()
    # Cheap argon2 parameters: the fuzzed logins would otherwise spend minutes hashing.
    mp.setattr(service, "_hasher", PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1))
    conn = engine.connect()
    trans = conn.begin()
    factory = sessionmaker(bind=conn, join_transaction_mode="create_savepoint", expire_on_commit=False)
    app = create_app(Settings(database_url=db_url, max_body_bytes=2 * 1024 * 1024, jobs_mode="inline"),
                     session_factory=factory)
    try:
        with TestClient(app):  # the lifespan (jobs, devices) around the whole run
            wait_until_warm(app)  # before it, readiness is 503 by design (health.py)
            yield app, factory
    finally:
        trans.rollback()
        conn.close()
        mp.undo()


@pytest.fixture(scope="module")
def caller(st_app):
    """``caller(role)``: a valid bearer token of ``role``, recreated if a fuzzed request revoked it."""
    from imulab.app.auth.service import authenticate, create_token

    _, factory = st_app
    tokens: dict[str, str] = {}

    def token(role: str) -> str:
        with factory() as s:
            if role not in tokens or authenticate(s, tokens[role]) is None:
                _, tokens[role] = create_token(s, role=role, name=f"schemathesis-{role}")
                s.commit()
        return tokens[role]

    return token


_settings = settings(max_examples=MAX_EXAMPLES, derandomize=True, database=None, deadline=None,
                     suppress_health_check=list(HealthCheck))


def _run(case, role, st_app, caller):
    app, _ = st_app
    case.operation.schema.app = app  # the checks' own probes (auth, methods) go to this app as well
    headers = {"Authorization": f"Bearer {caller(role)}"}
    response = case.call(app=app, headers=headers)
    SEEN[role][response.status_code] += 1
    if os.environ.get("IMULAB_SCHEMATHESIS_TRACE"):
        print("TRACE", role, case.meta.phase.name.value if case.meta else "-", case.method, case.formatted_path,
              response.status_code, f"{response.elapsed:.3f}")
    if response.status_code >= 500:
        SERVER_ERRORS.append(f"{role} {case.method} {case.formatted_path} -> {response.status_code}: "
                             f"{response.text[:300]}")
    case.validate_response(response, headers=headers, transport_kwargs={"app": app, "headers": headers})


@as_admin.parametrize()
@_settings
def test_api_as_admin(case, st_app, caller):
    _run(case, "admin", st_app, caller)


@as_fixture.parametrize()
@_settings
def test_api_as_fixture(case, st_app, caller):
    _run(case, "fixture", st_app, caller)


def test_no_server_errors():
    """After the runs above (pytest runs a file in order): every request answered below 500, both roles ran."""
    if not SEEN:
        pytest.skip("the schemathesis runs were deselected")
    total = sum(sum(c.values()) for c in SEEN.values())
    summary = {role: dict(sorted(c.items())) for role, c in SEEN.items()}
    print(f"\nschemathesis: {total} requests, statuses by role: {summary}")
    assert SERVER_ERRORS == []
    assert set(SEEN) == {"admin", "fixture"}

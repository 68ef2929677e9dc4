"""The role x route matrix, for every route the app serves (new routes join automatically).

For each /api route and method: no credentials -> 401 (except the two public routes); each
role with a bearer token -> 403 exactly when the route does not allow it; each person's role
with a session cookie -> the same, and unsafe methods without the CSRF token -> 403. The
allowed roles are read from the route's ``require(...)`` dependency, and the routes of issue 8
are also held against a written table, so a changed permission is a visible test change.
"""

from __future__ import annotations

import re

import pytest

ROLES = ("fixture", "technician", "supervisor", "admin")
USER_ROLES = ("technician", "supervisor", "admin")
PUBLIC = {("GET", "/api/health"), ("GET", "/api/ready"), ("POST", "/api/session"), ("GET", "/api/setup"),
          ("POST", "/api/setup")}
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
ALL, SUP, ADMIN = set(ROLES), {"supervisor", "admin"}, {"admin"}

#: The routes of issue 8 and who may use them.
EXPECTED = {
    ("POST", "/api/calibrations/{calibration_id}/approve"): SUP,
    ("PATCH", "/api/calibrations/{calibration_id}"): ALL,
    ("GET", "/api/calibrations/{calibration_id}/certificate"): ALL,
    ("GET", "/api/calibrations/{calibration_id}/export"): ALL,
    ("GET", "/api/units/{serial}/history"): ALL,
    ("GET", "/api/models"): ALL,
    ("GET", "/api/models/{model}/limits"): ALL,
    ("PUT", "/api/models/{model}/limits"): ADMIN,
    ("GET", "/api/models/{model}/fleet"): ALL,
    ("GET", "/api/signing-key"): ALL,
    ("POST", "/api/exports/verify"): ALL,
    ("GET", "/api/audit"): SUP,
    ("GET", "/api/audit/verify"): SUP,
    ("GET", "/api/session"): ALL,
    ("DELETE", "/api/session"): ALL,
    ("PUT", "/api/session/password"): ALL,
    ("POST", "/api/users"): ADMIN,
    ("GET", "/api/users"): ADMIN,
    ("GET", "/api/users/{username}"): ADMIN,
    ("PATCH", "/api/users/{username}"): ADMIN,
    ("POST", "/api/tokens"): ADMIN,
    ("GET", "/api/tokens"): ADMIN,
    ("DELETE", "/api/tokens/{token_id}"): ADMIN,
}


@pytest.fixture(autouse=True)
def fast_hashes(monkeypatch):
    from argon2 import PasswordHasher

    from imulab.app.users import service

    monkeypatch.setattr(service, "_hasher", PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1))


def flat_routes(app):
    """Every route, through FastAPI's included routers (0.16x keeps them as lazily built contexts)."""
    for r in app.routes:
        if hasattr(r, "effective_route_contexts"):
            yield from r.effective_route_contexts()
        else:
            yield r


def api_operations(app):
    """(method, path template, dependant) of every HTTP operation under /api."""
    out = []
    for r in flat_routes(app):
        path = getattr(r, "path", "")
        methods = getattr(r, "methods", None)
        if not path.startswith("/api") or not methods or getattr(r, "dependant", None) is None:
            continue
        for m in sorted(methods - {"HEAD", "OPTIONS"}):
            out.append((m, path, r.dependant))
    return out


def allowed_roles(dependant) -> set[str] | None:
    """Roles the dependency tree lets through (every require(...) must pass); None: no authentication."""
    from imulab.app.auth.deps import get_principal

    found: list[set[str]] = []
    authed = False

    def walk(d):
        nonlocal authed
        call = getattr(d, "call", None)
        if call is get_principal:
            authed = True
        roles = getattr(call, "roles", None)
        if roles is not None:
            found.append(set(roles))
        for sub in d.dependencies:
            walk(sub)

    walk(dependant)
    if not authed:
        return None
    allowed = set(ROLES)
    for s in found:
        allowed &= s
    return allowed


def concrete(path: str, dependant) -> str:
    """The template with dummy values: integers for int parameters, a name that exists nowhere otherwise."""
    ints = {p.name for p in dependant.path_params if getattr(p, "type_", None) is int
            or getattr(getattr(p, "field_info", None), "annotation", None) is int}

    def sub(m):
        name = m.group(1)
        return "987654321" if name in ints or name.endswith("_id") else "no-such-thing"

    return re.sub(r"\{([A-Za-z_][A-Za-z0-9_]*)(?::[a-z]+)?\}", sub, path)


def call(client, method, url, headers=None):
    kw = {"headers": headers or {}}
    if method in UNSAFE:
        kw["content"] = b""  # no body: validation (422) comes after authentication and roles
    return client.request(method, url, **kw)


@pytest.fixture()
def operations(app):
    ops = api_operations(app)
    assert len(ops) >= len(EXPECTED)
    return ops


def test_issue8_routes_have_the_documented_roles(operations):
    table = {(m, p): allowed_roles(d) for m, p, d in operations}
    for key, roles in EXPECTED.items():
        assert key in table, f"route {key} is missing"
        assert table[key] == roles, (key, table[key], roles)


def test_every_api_route_needs_authentication(client, operations):
    unauthenticated = []
    for method, path, dep in operations:
        if (method, path) in PUBLIC:
            assert allowed_roles(dep) is None
            continue
        if allowed_roles(dep) is None:
            unauthenticated.append((method, path))
            continue
        r = call(client, method, concrete(path, dep))
        assert r.status_code == 401, (method, path, r.status_code, r.text[:200])
        assert r.headers.get("www-authenticate") == "Bearer"
    assert unauthenticated == [], f"routes without authentication: {unauthenticated}"


@pytest.mark.parametrize("role", ROLES)
def test_role_matrix_with_bearer_tokens(client, auth, operations, role):
    for method, path, dep in operations:
        if (method, path) in PUBLIC:
            continue
        allowed = allowed_roles(dep)
        r = call(client, method, concrete(path, dep), auth(role))
        if role in allowed:
            assert r.status_code not in (401, 403), (role, method, path, r.status_code, r.text[:200])
        else:
            assert r.status_code == 403, (role, method, path, r.status_code, r.text[:200])
            assert role in r.json()["detail"]


@pytest.mark.parametrize("role", USER_ROLES)
def test_role_matrix_with_session_cookies(app, client, auth, operations, role):
    from fastapi.testclient import TestClient

    name = f"matrix-{role}"
    assert client.post("/api/users", json={"username": name, "role": role, "password": "matrix password 1"},
                       headers=auth("admin")).status_code == 201
    with TestClient(app) as browser:
        r = browser.post("/api/session", json={"username": name, "password": "matrix password 1"})
        assert r.status_code == 200
        csrf = {"X-CSRF-Token": r.json()["csrf_token"]}
        for method, path, dep in operations:
            if (method, path) in PUBLIC or (method, path) == ("DELETE", "/api/session"):
                continue  # logging out would end the session under test
            allowed = allowed_roles(dep)
            url = concrete(path, dep)
            if method in UNSAFE:
                r = call(browser, method, url)
                assert r.status_code == 403 and "CSRF" in r.json()["detail"], (method, path, r.status_code)
            r = call(browser, method, url, csrf)
            if role in allowed:
                assert r.status_code not in (401, 403), (role, method, path, r.status_code, r.text[:200])
            else:
                assert r.status_code == 403, (role, method, path, r.status_code, r.text[:200])


def _path(r) -> str:
    return getattr(r, "path", "") or getattr(getattr(r, "original_route", None), "path", "")


def _is_websocket(r) -> bool:
    return "WebSocket" in type(getattr(r, "original_route", r)).__name__


def test_non_api_routes_are_the_ui_shell(app):
    others = {_path(r) for r in flat_routes(app) if not _is_websocket(r) and not _path(r).startswith("/api")}
    assert "/" in others
    assert all(p in ("/", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc", "/static")
               or p.startswith(("/vendor/", "/static")) for p in others), others


def test_websocket_routes_are_listed(app):
    """Websockets (live samples) authenticate in their own handshake; list them so none goes unnoticed."""
    ws = [_path(r) for r in flat_routes(app) if _is_websocket(r)]
    assert all(p.startswith(("/api", "/ws")) for p in ws), ws


def test_openapi_documents_the_new_routes(client):
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for (method, path) in EXPECTED:
        assert method.lower() in paths[path], (method, path)
    limits = paths["/api/models/{model}/limits"]["put"]
    assert "admin" in limits["summary"] and "bias_max" in limits["description"]

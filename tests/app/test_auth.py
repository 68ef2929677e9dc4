"""Bearer tokens and roles: 401 without/with a bad token, 403 for a role not allowed."""

import subprocess
import sys

import pytest


def test_health_needs_no_token(client):
    r = client.get("/api/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


@pytest.mark.parametrize("path", ["/api/units", "/api/units/X", "/api/calibrations/1", "/api/audit"])
def test_missing_token_is_401(client, path):
    r = client.get(path)
    assert r.status_code == 401
    assert "Bearer" in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"


def test_invalid_token_is_401(client):
    r = client.get("/api/units", headers={"Authorization": "Bearer iml_not-a-token"})
    assert r.status_code == 401
    r = client.get("/api/units", headers={"Authorization": "Basic abc"})
    assert r.status_code == 401


@pytest.mark.parametrize("role", ["fixture", "technician", "supervisor", "admin"])
def test_every_role_can_read_and_register(client, auth, role):
    r = client.post("/api/units", json={"serial": f"R-{role}", "model": "3DM-GX3-25"}, headers=auth(role))
    assert r.status_code == 201
    assert client.get("/api/units", headers=auth(role)).status_code == 200


def test_token_is_stored_hashed(session_factory, tokens):
    import sqlalchemy as sa

    from imulab.app.auth.models import ApiToken

    with session_factory() as s:
        stored = {t.token_hash for t in s.scalars(sa.select(ApiToken))}
    for plain in tokens.values():
        assert plain not in stored
        assert all(plain not in h for h in stored)


def test_role_check_is_403(app, client, auth):
    """A route restricted to supervisors answers 403 to the other roles."""
    from imulab.app.auth.deps import Supervisor

    @app.get("/api/_test/supervised")
    def supervised(p: Supervisor):
        return {"ok": p.role}

    assert client.get("/api/_test/supervised", headers=auth("technician")).status_code == 403
    assert client.get("/api/_test/supervised", headers=auth("fixture")).status_code == 403
    assert client.get("/api/_test/supervised", headers=auth("supervisor")).status_code == 200
    assert client.get("/api/_test/supervised", headers=auth("admin")).status_code == 200


def test_token_create_cli_prints_token_last(fresh_database):
    from imulab.app.db import upgrade

    upgrade(fresh_database)
    out = subprocess.run([sys.executable, "-m", "imulab.cli", "token", "create", "--role", "fixture", "--name", "rig-3",
                          "--database", fresh_database], capture_output=True, text=True, check=True).stdout
    token = out.strip().splitlines()[-1]
    assert token.startswith("iml_") and len(token) > 40

    from fastapi.testclient import TestClient

    from imulab.app.config import Settings
    from imulab.app.main import create_app

    with TestClient(create_app(Settings(database_url=fresh_database))) as c:
        r = c.get("/api/units", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200
        assert c.post("/api/units", json={"serial": "a", "model": "b"},
                      headers={"Authorization": "Bearer bogus"}).status_code == 401

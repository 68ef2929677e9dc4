"""First start: the first administrator is created in the browser, only while none exists, and
only from the server's machine or with the bootstrap token."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

PASSWORD = "first light at the bench"


@pytest.fixture()
def local(app):
    with TestClient(app, client=("127.0.0.1", 50123)) as c:
        yield c


def test_first_admin_from_localhost_is_signed_in(local, client):
    assert local.get("/api/setup").json() == {"needed": True, "local": True, "has_users": False}
    assert client.get("/api/setup").json() == {"needed": True, "local": False, "has_users": False}
    r = local.post("/api/setup", json={"username": "ada", "password": "short"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "password"
    r = local.post("/api/setup", json={"username": "ada", "display_name": "Ada L.", "password": PASSWORD})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["role"] == "admin" and body["authenticated_by"] == "session" and body["csrf_token"]
    me = local.get("/api/session")  # the cookie signs the new admin in
    assert me.status_code == 200 and me.json()["name"] == "ada"
    assert local.get("/api/setup").json()["needed"] is False
    r = local.post("/api/setup", json={"username": "eve", "password": PASSWORD})  # once only
    assert r.status_code == 409 and "administrator already" in r.json()["detail"]
    events = local.get("/api/audit", headers={"X-CSRF-Token": body["csrf_token"]}).json()
    assert any(e["action"] == "user.create" and e["detail"].get("first_start") for e in events)


def test_from_another_computer_it_needs_the_bootstrap_token(client, tokens):
    r = client.post("/api/setup", json={"username": "ada", "password": PASSWORD})
    assert r.status_code == 403 and "bootstrap admin token" in r.json()["detail"]
    for wrong in (tokens["supervisor"], "iml_not-a-token"):
        r = client.post("/api/setup", json={"username": "ada", "password": PASSWORD, "bootstrap_token": wrong})
        assert r.status_code == 403, r.text
    assert client.get("/api/setup").json()["needed"] is True  # nothing stored
    r = client.post("/api/setup", json={"username": "ada", "password": PASSWORD, "bootstrap_token": tokens["admin"]})
    assert r.status_code == 201 and r.json()["name"] == "ada"


def test_cross_site_setup_is_refused(local):
    r = local.post("/api/setup", json={"username": "ada", "password": PASSWORD},
                   headers={"Origin": "https://evil.example"})
    assert r.status_code == 403 and local.get("/api/setup").json()["needed"] is True


def test_users_without_an_admin_keep_the_sign_in_first(local, client, auth):
    assert client.post("/api/users", json={"username": "tech", "role": "technician", "password": PASSWORD},
                       headers=auth("admin")).status_code == 201
    assert local.get("/api/setup").json() == {"needed": True, "local": True, "has_users": True}

"""Readiness: ``GET /api/ready`` (``GET /api/health`` stays the contract's liveness answer, in main.py).

Health says the process answers. Readiness says it can do its work now, for a
load balancer in front of several API processes (docs/multiprocess.md): the
database answers within a second, its schema is at the migrations' head (a
server started before ``imulab db upgrade`` finished is not ready), the numba
kernels are loaded (the start's warm-up thread, 1-2 s: a request before it
would wait for numba's import, so the first Allan deviation of a server's
life would take seconds instead of ~0.1; a warm-up that failed is ready, its
first requests compiling), and, in relay mode, the pub/sub listener is
connected (else live data and procedure progress would not reach this
process's browsers). 200 ``{"status": "ready",
"checks": {...}}``, or 503 ``{"status": "not ready", ...}`` with
``Retry-After``. Public like /api/health: a probe carries no token, and the
answer names no data.
"""

from __future__ import annotations

import time

import sqlalchemy as sa
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from .db import head_revision

router = APIRouter(tags=["health"])

_HEAD: list[str] = []


def _head() -> str:
    if not _HEAD:
        _HEAD.append(head_revision())
    return _HEAD[0]


def _check_database(app) -> tuple[dict, dict]:
    t0 = time.monotonic()
    db: dict = {"ok": False}
    migrations: dict = {"ok": False, "head": _head()}
    try:
        with app.state.sessionmaker() as s:
            if s.get_bind().dialect.name == "postgresql":
                s.execute(sa.text("SET LOCAL statement_timeout = 1000"))
            s.execute(sa.text("SELECT 1"))
            db = {"ok": True, "ms": round((time.monotonic() - t0) * 1000, 1)}
            current = s.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()
            migrations.update(ok=current == migrations["head"], current=current)
    except Exception as e:  # any failure is "not ready", with its kind (no connection strings)
        if not db["ok"]:
            db["error"] = type(e).__name__
        else:
            migrations["error"] = type(e).__name__
    return db, migrations


@router.get("/api/ready", summary="Readiness: database, migrations at head, kernels loaded, pub/sub",
            responses={503: {"description": "not ready (the checks say which part)"}})
def ready(request: Request):
    app = request.app
    db, migrations = _check_database(app)
    bus = getattr(app.state, "bus", None)
    pubsub = {"ok": bool(bus is not None and bus.connected), "kind": getattr(bus, "kind", None)}
    checks = {"database": db, "migrations": migrations, "pubsub": pubsub}
    kernels = getattr(app.state, "kernels", None)  # None: no lifespan ran, so nothing is loading
    if kernels is not None:
        checks["kernels"] = {"ok": kernels != "warming", "state": kernels}
    if getattr(app.state.settings, "relay", False):
        try:
            devs = app.state.devices.devices()
            checks["stations"] = {"ok": True, "count": len({d.get("station") for d in devs}), "devices": len(devs)}
        except Exception as e:
            checks["stations"] = {"ok": False, "error": type(e).__name__}
    ok = all(c["ok"] for c in checks.values() if c is not checks.get("stations"))
    body = {"status": "ready" if ok else "not ready", "checks": checks}
    return JSONResponse(body, status_code=200 if ok else 503, headers=None if ok else {"Retry-After": "2"})

"""The one place the app's errors (:mod:`.errors`) become HTTP answers, and their OpenAPI documentation.

Apart from :mod:`.errors` because it needs the modules whose errors it maps
(busy, idempotency) and the auth dependency tree (to document 401/403): they
all import :mod:`.errors`, so the hierarchy itself stays a leaf.
"""

from __future__ import annotations

import logging
import re
import uuid

import sqlalchemy as sa
from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..core.errors import InputError
from . import busy, idempotency
from .auth.deps import ALL_ROLES, get_principal
from .errors import _ERROR_REF, ERROR_SCHEMA, _UNSAFE, ImulabError, _loc_to_field, input_error_response, response

log = logging.getLogger("imulab.errors")


def install(app: FastAPI) -> None:
    @app.exception_handler(ImulabError)
    async def _imulab(request: Request, exc: ImulabError):
        if isinstance(exc, busy.Busy):
            _log_busy(request, exc.log_message)
        return response(exc)

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError):
        return input_error_response(exc)

    @app.exception_handler(sa.exc.TimeoutError)  # no free pooled connection in time
    async def _pool_timeout(request: Request, exc: Exception):
        return _busy(request, "no pooled connection came free in time")

    @app.exception_handler(sa.exc.DBAPIError)
    async def _dbapi(request: Request, exc: sa.exc.DBAPIError):
        if busy.is_busy(exc):  # a lock not granted in time: retry; any other database error is a bug
            what = str(exc.orig).strip().splitlines()[0][:160]
            return _busy(request, f"{what} ({' '.join((exc.statement or '').split())[:80]})")
        raise exc

    @app.exception_handler(idempotency.Replay)
    async def _replay(request: Request, exc: idempotency.Replay):  # the stored answer of the same request
        return idempotency.replay_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        out = []
        for e in exc.errors():
            loc = list(e.get("loc", ()))
            msg = e.get("msg", "invalid")
            if e.get("type") == "json_invalid" and (e.get("ctx") or {}).get("error"):
                msg = f"{msg}: {e['ctx']['error']}"  # say what is wrong with the body, not only that it is
            item = {"loc": loc, "field": _loc_to_field(loc), "msg": msg, "type": e.get("type", "value_error")}
            out.append(item)
        return JSONResponse(status_code=422, content={"detail": out})

    @app.exception_handler(StarletteHTTPException)  # routing's own 404/405 (the app raises ImulabError)
    async def _http(request: Request, exc: StarletteHTTPException):
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            # Starlette names only the methods of the first route that matched the path; a path served by several
            # routes (GET and POST of /api/units) must advertise all of them.
            headers["Allow"] = ", ".join(_allowed_methods(app, request.url.path)) or headers.get("Allow", "")
        return await http_exception_handler(request, StarletteHTTPException(exc.status_code, exc.detail, headers))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        # Last resort, for bugs only: every foreseeable bad input is a 4xx at its cause (tests/app/test_no_5xx.py,
        # tests/app/test_schemathesis.py count these at 0). The client gets an id to quote; the log has the trace.
        request_id = getattr(request.state, "request_id", None) or uuid.uuid4().hex[:16]  # requestlog.py's
        log.error("unexpected error, request id %s: %s %s", request_id, request.method, request.url.path,
                  exc_info=exc)
        return JSONResponse(status_code=500, headers={"X-Request-ID": request_id},
                            content={"detail": f"internal error (request id {request_id}). "
                                               "The server log has the details under that id."})



def _log_busy(request: Request, cause: str) -> None:
    """One warning per 503 for a busy database, with its cause (a lock, the pool) and the request id: which
    wait ran out is what the operator needs to size the pool or find the long transaction."""
    log.warning("busy database (503), request id %s: %s %s: %s", getattr(request.state, "request_id", "-"),
                request.method, request.url.path, cause)


def _busy(request: Request, cause: str):
    _log_busy(request, cause)
    return response(busy.Busy(cause))


def _auth_roles(dependant) -> tuple[bool, tuple | None]:
    """(authenticated?, roles allowed or None) of a route, from its dependency tree."""
    authed, roles = False, None
    stack = [dependant]
    while stack:
        d = stack.pop()
        if d.call is get_principal:
            authed = True
        if getattr(d.call, "roles", None) is not None:
            roles = d.call.roles
        stack.extend(d.dependencies)
    return authed, roles


def _allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method some route serves at ``path`` (HEAD with GET, as Starlette answers it)."""
    patterns = getattr(app.state, "_method_patterns", None)
    if patterns is None:
        patterns = []
        for route in _flat_routes(app):
            methods = getattr(route, "methods", None)
            rx = getattr(route, "path_regex", None)  # the route's own (converters: {replay_id:int} is digits)
            template = getattr(route, "path_format", None) or getattr(route, "path", None)
            if methods and rx is None and template:
                rx = re.compile("^" + re.sub(r"\\{[^}]+\\}", "[^/]+", re.escape(template)) + "$")
            if methods and rx is not None:
                patterns.append((rx, set(methods)))
        app.state._method_patterns = patterns
    found: set[str] = set()
    for rx, methods in patterns:
        if rx.match(path):
            found |= methods
    order = ["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"]
    return sorted(found, key=lambda m: order.index(m) if m in order else len(order))


def _flat_routes(app: FastAPI):
    """Every route, through included routers (FastAPI 0.16x keeps them as lazily built contexts)."""
    for r in app.routes:
        if hasattr(r, "effective_route_contexts"):
            yield from r.effective_route_contexts()
        else:
            yield r


def document(app: FastAPI) -> None:
    """Add to the OpenAPI of every operation the 4xx it can answer, with the one error schema.

    401 where a credential is needed, 403 where the role is restricted or the method is unsafe (a session cookie's
    CSRF check), 404 where the path names something, 413 where a body is read (BodySizeLimit). Errors particular
    to one route (409, a 404 for something named in the body) are declared on the route with :func:`error`.
    """
    base = app.openapi

    def openapi():
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = base()
        components = schema.setdefault("components", {})
        components.setdefault("schemas", {})["Error"] = ERROR_SCHEMA
        components.setdefault("securitySchemes", {})["bearer"] = {
            "type": "http", "scheme": "bearer",
            "description": "API token (`imulab token create --role ROLE`); browsers use the session cookie of "
                           "POST /api/session instead"}
        for route in _flat_routes(app):
            dependant = getattr(route, "dependant", None)
            if dependant is None or not getattr(route, "include_in_schema", True):
                continue
            authed, roles = _auth_roles(dependant)
            path = getattr(route, "path_format", None) or getattr(route, "path", "")
            for method in getattr(route, "methods", None) or ():
                op = schema["paths"].get(path, {}).get(method.lower())
                if op is None:
                    continue
                responses = op.setdefault("responses", {})
                extra = {}
                if authed:
                    op.setdefault("security", [{"bearer": []}])
                    extra["401"] = "missing, invalid or revoked credential"
                    if (roles is not None and set(roles) != set(ALL_ROLES)) or method.lower() in _UNSAFE:
                        extra["403"] = ("role not allowed" if roles is not None and set(roles) != set(ALL_ROLES)
                                        else "session cookie without its CSRF token")
                if dependant.path_params:
                    extra["404"] = "not found: " + ", ".join(p.name for p in dependant.path_params)
                if method.lower() in _UNSAFE and method.lower() != "delete":
                    extra["413"] = "request body larger than IMULAB_MAX_BODY_BYTES"
                for code, text in extra.items():
                    responses.setdefault(code, {"description": text,
                                                "content": {"application/json": {"schema": _ERROR_REF}}})
                for code, r in responses.items():  # route-declared errors without a body: the one error body
                    if code.startswith("4") and not r.get("content"):
                        r["content"] = {"application/json": {"schema": _ERROR_REF}}
        return schema

    app.openapi = openapi

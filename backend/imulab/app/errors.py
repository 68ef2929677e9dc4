"""The app's errors: one hierarchy, mapped to HTTP answers here and nowhere else.

Every 4xx/5xx body is ``{"detail": ...}`` naming the field and the fix.
Validation problems (pydantic's, the core's :class:`~imulab.core.errors.InputError`
and :class:`FieldError`) come as a list of ``{"loc": [...], "field": "faces.+y",
"msg": "...", "type": "..."}``, the shape FastAPI already uses, with ``field``
added as a dotted path; the others carry one sentence.

Services and routers raise these (never ``HTTPException``)::

    ImulabError                  base: status_code, detail, headers
    +-- FieldError      422      a field and its fix (a list detail); KeyReused and BadKey of idempotency.py
    +-- BadRequest      400      the request cannot apply to this caller
    +-- Unauthorized    401      no, a wrong or an expired credential (WWW-Authenticate: Bearer)
    +-- Forbidden       403      the caller's role or origin may not do this
    +-- NotFound        404      "<what> not found"
    +-- Conflict        409      the state of a record refuses the change
    +-- Refused         any      a refusal with its own status (a refused login: 401, 429 with Retry-After)
    +-- Unavailable     503      a resource the server lacks (the signing key locked, no Chromium for a PDF)
        +-- Busy        503      the database stayed busy: Retry-After (busy.py)

plus the core's ``InputError`` (422, as a :class:`FieldError`), the device layer's
``DeviceError`` (:func:`device_error` in ``app/devices/service.py`` turns it into
one of the above) and idempotency's ``Replay`` (the stored answer, not an error).
"""

from __future__ import annotations

import logging
import uuid

import sqlalchemy as sa
from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from fastapi.responses import JSONResponse

from ..core.errors import InputError

__all__ = ["ImulabError", "FieldError", "BadRequest", "Unauthorized", "Forbidden", "NotFound", "Conflict",
           "Refused", "Unavailable", "InputError", "install", "error", "document", "field_to_loc"]

log = logging.getLogger("imulab.errors")


class ImulabError(Exception):
    """An error with its HTTP answer: ``status_code``, ``detail`` (the body's), ``headers``."""

    status_code = 500

    def __init__(self, detail, *, headers: dict[str, str] | None = None):
        super().__init__(detail)
        self.detail = detail
        self.headers = dict(headers or {})

    @property
    def message(self) -> str:
        """The detail as one sentence (a list detail: its messages)."""
        return self.detail if isinstance(self.detail, str) else "; ".join(d["msg"] for d in self.detail)

    def __str__(self) -> str:
        if isinstance(self.detail, list):
            return "; ".join(f"{d['field']}: {d['msg']}" for d in self.detail)
        return self.message


class FieldError(ImulabError):
    """Bad input in ``field`` (dotted path); ``message`` says what to do. ``loc`` defaults to the body's."""

    status_code = 422

    def __init__(self, field: str, message: str, *, type: str = "input_error", loc: list | None = None,
                 status_code: int | None = None):
        super().__init__([{"loc": loc if loc is not None else field_to_loc(field), "field": field, "msg": message,
                           "type": type}])
        self.field = field
        if status_code is not None:
            self.status_code = status_code


class BadRequest(ImulabError):
    status_code = 400


class Unauthorized(ImulabError):
    status_code = 401

    def __init__(self, detail: str):
        super().__init__(detail, headers={"WWW-Authenticate": "Bearer"})


class Forbidden(ImulabError):
    status_code = 403


class NotFound(ImulabError):
    """``what`` (e.g. ``"unit 'X1'"``) was not found: 404 ``"<what> not found"``."""

    status_code = 404

    def __init__(self, what: str, *, detail: str | None = None):
        super().__init__(detail or f"{what} not found")
        self.what = what


class Conflict(ImulabError):
    status_code = 409


class Refused(ImulabError):
    """A refusal whose status depends on the case (``status_code`` given), with an optional Retry-After."""

    def __init__(self, status_code: int, detail: str, *, retry_after: int | None = None):
        super().__init__(detail, headers={"Retry-After": str(retry_after)} if retry_after else None)
        self.status_code, self.retry_after = status_code, retry_after


class Unavailable(ImulabError):
    status_code = 503


def _loc_to_field(loc) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path")]
    out = ""
    for p in parts:
        out += f"[{p}]" if p.isdigit() else (("." if out else "") + p)
    return out or ".".join(str(p) for p in loc)


def field_to_loc(field: str) -> list:
    loc: list = ["body"]
    for part in field.replace("]", "").replace("[", ".").split("."):
        if part:
            loc.append(int(part) if part.isdigit() else part)
    return loc


def input_error_response(exc: InputError) -> JSONResponse:
    return response(FieldError(exc.field, exc.message))


def response(exc: ImulabError) -> JSONResponse:
    """The one mapping of an error to its answer."""
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail}, headers=exc.headers or None)


def install(app: FastAPI) -> None:
    from . import busy, idempotency

    @app.exception_handler(ImulabError)
    async def _imulab(request: Request, exc: ImulabError):
        return response(exc)

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError):
        return input_error_response(exc)

    @app.exception_handler(sa.exc.TimeoutError)  # no free pooled connection in time
    async def _pool_timeout(request: Request, exc: Exception):
        return response(busy.Busy())

    @app.exception_handler(sa.exc.DBAPIError)
    async def _dbapi(request: Request, exc: sa.exc.DBAPIError):
        if busy.is_busy(exc):  # a lock not granted in time: retry; any other database error is a bug
            return response(busy.Busy())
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
        request_id = uuid.uuid4().hex[:16]
        log.error("unexpected error, request id %s: %s %s", request_id, request.method, request.url.path,
                  exc_info=exc)
        return JSONResponse(status_code=500, headers={"X-Request-ID": request_id},
                            content={"detail": f"internal error (request id {request_id}). "
                                               "The server log has the details under that id."})


# --- OpenAPI: the error responses each operation can give -------------------------------------------------------

#: The body of every error (docs/contract.md §2.1: ``{"detail": ...}`` naming the field and the problem).
ERROR_SCHEMA = {"title": "Error", "type": "object", "required": ["detail"],
                "properties": {"detail": {"anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "object"}},
                                                    {"type": "object"}]}}}
_ERROR_REF = {"$ref": "#/components/schemas/Error"}
_UNSAFE = {"post", "put", "patch", "delete"}


def error(description: str) -> dict:
    """A ``responses=`` entry for an error a route gives, e.g. ``{409: error("the serial exists")}``."""
    return {"description": description, "content": {"application/json": {"schema": _ERROR_REF}}}


def _auth_roles(dependant) -> tuple[bool, tuple | None]:
    """(authenticated?, roles allowed or None) of a route, from its dependency tree."""
    from .auth.deps import get_principal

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
    import re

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
    from .auth.deps import ALL_ROLES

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

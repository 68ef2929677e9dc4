"""The app's errors: one hierarchy; :mod:`.http_errors` maps them to HTTP answers, and nothing else does.

Every 4xx/5xx body is ``{"detail": ...}`` naming the field and the fix.
Validation problems (pydantic's, the core's :class:`~imulab.core.errors.InputError`
and :class:`FieldError`) come as a list of ``{"loc": [...], "field": "faces.+y",
"msg": "...", "type": "..."}``, the shape FastAPI already uses, with ``field``
added as a dotted path; the others carry one sentence.

Services and routers raise these (never ``HTTPException``)::

    ImulabError                  base: status_code, detail, headers
    +-- FieldError      422      a field and its fix (a list detail); KeyReused of idempotency.py, BadKey of auth/deps.py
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

from fastapi.responses import JSONResponse

from ..core.errors import InputError

__all__ = ["ImulabError", "FieldError", "BadRequest", "Unauthorized", "Forbidden", "NotFound", "Conflict",
           "Refused", "Unavailable", "InputError", "error", "field_to_loc"]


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

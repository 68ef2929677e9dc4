"""FastAPI dependencies: the session, the caller, role checks, and the request's ``Idempotency-Key``.

The HTTP edge, with the routers (docs/architecture.md): only routers and the app's
entry points import it; it may import any service.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from ..db import read_only
from ..errors import FieldError, Forbidden, Unauthorized
from ..idempotency import HEADER, MAX_KEY, Idempotency, principal_scope, request_sha256
from ..users import service as users
from .service import Principal, authenticate

ALL_ROLES = ("fixture", "technician", "supervisor", "admin")


async def get_session(request: Request):
    """The request's session, made and closed on the event loop (no thread hop each way: neither does I/O,
    except a close that must roll back a transaction still open, which goes to a worker thread)."""
    session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        if session.in_transaction():
            await run_in_threadpool(session.close)
        else:
            session.close()


SessionDep = Annotated[Session, Depends(get_session)]


def get_principal(request: Request, session: SessionDep) -> Principal:
    """The caller, looked up in a read-only transaction that ends here.

    Authentication never takes the write lock (SQLite) or holds a
    transaction open while the body is validated and the work computed; the
    route's own write is one short transaction later.
    """
    with read_only():
        try:
            return _principal(request, session)
        finally:
            session.commit()  # end the read (keeps what it loaded; nothing is held)


def _principal(request: Request, session: Session) -> Principal:
    """The caller: a bearer token (fixtures, scripts) or a browser session cookie.

    An ``Authorization`` header always decides alone (bearer behaviour is
    unchanged; a cookie sent beside it is ignored). Without one, the
    ``imulab_session`` cookie of a logged-in user authenticates, and unsafe
    methods must then carry the session's ``X-CSRF-Token`` (403 otherwise).
    """
    header = request.headers.get("authorization", "")
    if not header:
        cookie = request.cookies.get(users.COOKIE)
        if cookie:
            found = users.authenticate_session(session, cookie)
            if found is None:
                raise Unauthorized("session expired or ended; log in again (POST /api/session)")
            principal, row = found
            if request.method in users.UNSAFE_METHODS and not users.csrf_ok(cookie, request.headers.get(users.CSRF_HEADER)):
                raise Forbidden(f"missing or wrong {users.CSRF_HEADER} header: a request authenticated by the "
                                "session cookie must send the csrf_token that POST/GET /api/session returned")
            session.info.update(principal=principal, csrf_token=users.csrf_for(cookie),
                                session_expires_at=row.expires_at)
            return principal
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized("missing bearer token: send 'Authorization: Bearer <token>' "
                           "(create one with 'imulab token create --role ROLE')")
    principal = authenticate(session, token.strip())
    if principal is None:
        raise Unauthorized("invalid or revoked token")
    session.info["principal"] = principal
    return principal


CurrentPrincipal = Annotated[Principal, Depends(get_principal)]


def require(*roles: str):
    """A dependency that lets only ``roles`` through (403 for the others)."""

    async def check(principal: CurrentPrincipal) -> Principal:  # on the event loop: no thread hop for a compare
        if principal.role not in roles:
            raise Forbidden(f"role {principal.role!r} may not do this; it needs one of: {', '.join(roles)}")
        return principal

    check.roles = roles  # read by the role x route test and the docs
    return check


AnyRole = Annotated[Principal, Depends(require(*ALL_ROLES))]
Writer = Annotated[Principal, Depends(require("fixture", "technician", "supervisor", "admin"))]
Supervisor = Annotated[Principal, Depends(require("supervisor", "admin"))]
Admin = Annotated[Principal, Depends(require("admin"))]


class BadKey(FieldError):
    def __init__(self, msg: str):
        super().__init__(HEADER, msg, type="idempotency_key", loc=["header", HEADER])


async def idempotency(request: Request, principal: CurrentPrincipal,
                      key: str | None = Header(None, alias=HEADER, description=(
                          "A new value (a UUID) per logical request, the same on each of its retries: a retry "
                          "gets the first answer and stores nothing new (24 h; per token or user)."))) -> Idempotency:
    """The request's :class:`Idempotency` (without the header: one that only renders and commits)."""
    if key is None:
        return Idempotency()
    if not 1 <= len(key) <= MAX_KEY or not all(33 <= ord(c) <= 126 for c in key):
        raise BadKey(f"{HEADER} must be 1-{MAX_KEY} visible ASCII characters without spaces (a UUID, say); "
                      f"got {len(key)} characters")
    digest = await request_sha256(request.method, request.url.path, request.url.query, await request.body())
    return Idempotency(key, principal_scope(principal), digest)


Idem = Annotated[Idempotency, Depends(idempotency)]

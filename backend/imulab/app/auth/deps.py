"""FastAPI dependencies: the session, the caller, and role checks."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session

from .service import Principal, authenticate

ALL_ROLES = ("fixture", "technician", "supervisor", "admin")


def get_session(request: Request):
    session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]


def get_principal(request: Request, session: SessionDep) -> Principal:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise HTTPException(401, detail="missing bearer token: send 'Authorization: Bearer <token>' "
                                        "(create one with 'imulab token create --role ROLE')",
                            headers={"WWW-Authenticate": "Bearer"})
    principal = authenticate(session, token.strip())
    if principal is None:
        raise HTTPException(401, detail="invalid or revoked token", headers={"WWW-Authenticate": "Bearer"})
    return principal


CurrentPrincipal = Annotated[Principal, Depends(get_principal)]


def require(*roles: str):
    """A dependency that lets only ``roles`` through (403 for the others)."""

    def check(principal: CurrentPrincipal) -> Principal:
        if principal.role not in roles:
            raise HTTPException(403, detail=f"role {principal.role!r} may not do this; it needs one of: {', '.join(roles)}")
        return principal

    return check


AnyRole = Annotated[Principal, Depends(require(*ALL_ROLES))]
Writer = Annotated[Principal, Depends(require("fixture", "technician", "supervisor", "admin"))]
Supervisor = Annotated[Principal, Depends(require("supervisor", "admin"))]
Admin = Annotated[Principal, Depends(require("admin"))]

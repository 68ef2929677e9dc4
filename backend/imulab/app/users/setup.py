"""First start: the browser creates the first administrator, so nobody copies a token from a log.

Allowed only while no admin user exists, and only from the server's own machine (a browser on
localhost) or with the bootstrap token the server printed on its terminal. The first admin is
then signed in at once. Concurrent attempts create one admin: the check and the insert run under
one lock (SQLite's write lock, a PostgreSQL advisory lock).
"""

from __future__ import annotations

import ipaddress
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

from ..auth.deps import SessionDep
from ..auth.service import Principal, authenticate
from ..audit.repository import record
from ..errors import Conflict, Forbidden, error
from ..strict_json import StrictJSONRoute
from ..text import ONE_LINE_RULE, one_line
from . import repository, service
from .models import User
from .origin import same_origin
from .schemas import USERNAME_PATTERN, SessionPublic

router = APIRouter(tags=["users"], route_class=StrictJSONRoute)
#: Key of the advisory lock that serialises first-admin creation on PostgreSQL.
SETUP_LOCK = 0x1AB5E7


class SetupState(BaseModel):
    needed: bool = Field(description="no admin user exists yet: the first start")
    local: bool = Field(description="the caller is on the server's own machine (no bootstrap token needed)")
    has_users: bool = Field(description="browser users exist (without an admin): the page keeps the sign-in "
                                        "form first and offers the first admin as a second choice")


class FirstAdmin(BaseModel):
    model_config = ConfigDict(extra="forbid")

    username: str = Field(min_length=1, max_length=64, pattern=USERNAME_PATTERN,
                          description="Login name (letters, digits, . _ @ -)")
    display_name: Annotated[one_line(120), Field(description=f"Name printed on certificates ({ONE_LINE_RULE})")] = ""
    password: str = Field(min_length=1, max_length=1024, description="At least 10 characters")
    bootstrap_token: str | None = Field(None, max_length=200, description="the admin token the server printed at "
                                                                          "its first start; needed from another computer")


def _is_local(request: Request) -> bool:
    host = request.client.host if request.client else ""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def admin_exists(session: Session) -> bool:
    return session.scalar(sa.select(sa.func.count()).select_from(User).where(User.role == "admin")) > 0


@router.get("/api/setup", response_model=SetupState, summary="Is this the first start?",
            description="No authentication. `needed`: no admin user exists yet, and the sign-in page offers to "
                        "create the first one.")
def setup_state(request: Request, session: SessionDep) -> SetupState:
    needed = not admin_exists(session)
    has_users = needed and session.scalar(sa.select(sa.func.count()).select_from(User)) > 0
    state = SetupState(needed=needed, local=_is_local(request), has_users=has_users)
    session.rollback()  # a read: end it
    return state


@router.post("/api/setup", response_model=SessionPublic, status_code=201, summary="Create the first administrator",
             description="No authentication; only while no admin user exists (else 409), from the server's own "
                         "machine or with the bootstrap admin token the server printed (else 403). Signs the new "
                         "admin in (session cookie) like POST /api/session.",
             responses={403: error("not on the server's machine and no valid bootstrap token"),
                        409: error("an admin exists already: sign in")})
def create_first_admin(body: FirstAdmin, request: Request, response: Response, session: SessionDep):
    if not same_origin(request):
        raise Forbidden("cross-site request refused: the Origin header names another site")
    if session.get_bind().dialect.name == "postgresql":
        session.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": SETUP_LOCK})
    if admin_exists(session):
        session.rollback()
        raise Conflict("This workbench has an administrator already: sign in, or ask an "
                       "administrator for an account.")
    via_token = authenticate(session, body.bootstrap_token) if body.bootstrap_token else None
    if not _is_local(request) and (via_token is None or via_token.role != "admin"):
        session.rollback()
        raise Forbidden((
            "From another computer the first administrator needs the bootstrap admin token that the server printed "
            "on its terminal at its first start; paste it in the form, or open the workbench on the server itself."))
    service.check_password_policy(body.username, body.password)
    t = service.now()
    user = repository.add_user(session, username=body.username, display_name=body.display_name, role="admin",
                               password_hash=service.hash_password(body.password), failed_logins=0, created_at=t,
                               password_changed_at=t)
    actor = via_token or Principal(token_id=None, name=body.username, role="admin")
    record(session, actor, "user.create", "user", user.username,
           detail={"role": "admin", "first_start": True, "via": "bootstrap token" if via_token else "localhost"})
    session.commit()
    client = request.client.host if request.client else None
    user, value, expires = service.login(session, body.username, body.password, client=client)
    response.set_cookie(service.COOKIE, value, max_age=int(service.SESSION_LIFETIME.total_seconds()), path="/",
                        httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return SessionPublic(authenticated_by="session", name=user.username, role=user.role,
                         user=service.to_public(user), csrf_token=service.csrf_for(value), expires_at=expires)

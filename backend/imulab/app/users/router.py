from __future__ import annotations

from fastapi import APIRouter, Request, Response

from ..auth.deps import Admin, AnyRole, SessionDep
from ..errors import BadRequest, Forbidden, error
from ..params import IdPath
from ..strict_json import StrictJSONRoute
from . import service
from .origin import same_origin
from .repository import get_user_by_id
from .schemas import (LoginRequest, PasswordChange, SessionPublic, TokenCreate, TokenCreated, TokenPublic, UserCreate,
                      UserPublic, UserUpdate)

router = APIRouter(tags=["users"], route_class=StrictJSONRoute)


def _session_public(principal, session) -> SessionPublic:
    if isinstance(principal, service.UserPrincipal):
        user = get_user_by_id(session, principal.user_id)
        return SessionPublic(authenticated_by="session", name=principal.name, role=principal.role,
                             user=service.to_public(user), csrf_token=session.info.get("csrf_token"),
                             expires_at=session.info.get("session_expires_at"))
    return SessionPublic(authenticated_by="token", name=principal.name, role=principal.role,
                         token_id=principal.token_id)


@router.post("/api/session", response_model=SessionPublic, summary="Log in (browser session)",
             description="The one /api route without authentication. On success sets the `imulab_session` cookie "
                         "(HttpOnly, SameSite=Strict, Secure over https) and returns the CSRF token to send as "
                         f"`X-CSRF-Token` on every POST/PUT/PATCH/DELETE. {service.MAX_FAILURES} wrong passwords "
                         f"in a row lock the account for {int(service.LOCKOUT.total_seconds() // 60)} minutes. "
                         "An unknown username, a wrong password and a locked account all get the same 401 and "
                         f"body. {service.THROTTLE_FAILURES} failed logins from one address within "
                         f"{int(service.THROTTLE_WINDOW.total_seconds() // 60)} minutes refuse that address "
                         "(429 with Retry-After) for any username.",
             responses={401: {"description": "wrong username or password, or the account is locked"},
                        403: {"description": "disabled (right password), or a cross-site request"},
                        429: {"description": "too many failed logins from this address"}})
def login(body: LoginRequest, request: Request, response: Response, session: SessionDep):
    if not same_origin(request):
        raise Forbidden("cross-site login refused: the Origin header names another site")
    client = request.client.host if request.client else None
    user, value, expires = service.login(session, body.username, body.password, client=client)  # or LoginRefused
    response.set_cookie(service.COOKIE, value, max_age=int(service.SESSION_LIFETIME.total_seconds()), path="/",
                        httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return SessionPublic(authenticated_by="session", name=user.username, role=user.role, user=service.to_public(user),
                         csrf_token=service.csrf_for(value), expires_at=expires)


@router.get("/api/session", response_model=SessionPublic, summary="Who am I",
            description="The caller: a logged-in user (with the session's CSRF token, so a reloaded page can "
                        "recover it) or an API token.")
def whoami(session: SessionDep, principal: AnyRole) -> SessionPublic:
    return _session_public(principal, session)


@router.delete("/api/session", status_code=204, summary="Log out",
               responses={400: error("authenticated by an API token, which has no session")},
               description="Ends the browser session and clears its cookie. 400 for a bearer token (it has no "
                           "session; an admin revokes tokens with DELETE /api/tokens/{id}).")
def logout(session: SessionDep, principal: AnyRole):
    if not isinstance(principal, service.UserPrincipal):
        raise BadRequest("this request is authenticated by an API token, which has no session to end; "
                         "an admin revokes tokens with DELETE /api/tokens/{id}")
    service.logout(session, principal)
    resp = Response(status_code=204)
    resp.delete_cookie(service.COOKIE, path="/", httponly=True, samesite="strict")
    return resp


@router.put("/api/session/password", status_code=204, summary="Change my password",
            responses={400: error("authenticated by an API token, which has no password")},
            description="Needs the current password; ends the user's other sessions.")
def change_password(body: PasswordChange, session: SessionDep, principal: AnyRole):
    if not isinstance(principal, service.UserPrincipal):
        raise BadRequest("API tokens have no password; log in as a user to change yours")
    service.change_password(session, principal, body.current_password, body.new_password)
    return Response(status_code=204)


@router.post("/api/users", status_code=201, response_model=UserPublic, summary="Create a user (admin)",
             responses={409: error("the username exists already")},
             description="Roles: technician, supervisor, admin (fixtures use API tokens). Passwords: at least "
                         f"{service.MIN_PASSWORD} characters, hashed with argon2id.")
def create_user(body: UserCreate, session: SessionDep, principal: Admin) -> UserPublic:
    return service.create_user(session, body, principal)


@router.get("/api/users", response_model=list[UserPublic], summary="All users (admin)")
def list_users(session: SessionDep, principal: Admin) -> list[UserPublic]:
    return service.list_users(session)


@router.get("/api/users/{username}", response_model=UserPublic, summary="One user (admin)")
def get_user(username: str, session: SessionDep, principal: Admin) -> UserPublic:
    return service.get_user(session, username)


@router.patch("/api/users/{username}", response_model=UserPublic, summary="Change a user (admin)",
              responses={409: error("the last admin credential")},
              description="Display name, role, disabled (ends sessions), password reset (ends sessions), unlock. "
                          "The last admin credential cannot be demoted or disabled (409).")
def update_user(username: str, body: UserUpdate, session: SessionDep, principal: Admin) -> UserPublic:
    return service.update_user(session, username, body, principal)


@router.post("/api/tokens", status_code=201, response_model=TokenCreated, summary="Create an API token (admin)",
             description="The response carries the token once; only its SHA-256 is stored.")
def create_token(body: TokenCreate, session: SessionDep, principal: Admin) -> TokenCreated:
    return service.create_api_token(session, body, principal)


@router.get("/api/tokens", response_model=list[TokenPublic], summary="API tokens, without secrets (admin)")
def list_tokens(session: SessionDep, principal: Admin) -> list[TokenPublic]:
    return service.list_api_tokens(session)


@router.delete("/api/tokens/{token_id}", response_model=TokenPublic, summary="Revoke an API token (admin)",
               responses={409: error("revoked already, or the last admin credential")},
               description="The token stops working at once; its row stays for the audit log.")
def revoke_token(token_id: IdPath, session: SessionDep, principal: Admin) -> TokenPublic:
    return service.revoke_api_token(session, token_id, principal)

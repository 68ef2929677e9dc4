"""Users, browser sessions, CSRF tokens, lockout; API tokens managed by admins.

Passwords
    argon2id (argon2-cffi's defaults, RFC 9106's second recommended profile:
    t = 3 passes, 64 MiB, 4 lanes), re-hashed on login when the parameters
    change. At least :data:`MIN_PASSWORD` characters (NIST SP 800-63B: length
    over composition rules).
Sessions
    A random 256-bit cookie value ``imulab_session`` (HttpOnly, SameSite=Strict,
    Secure over https), stored as SHA-256 only, valid :data:`SESSION_LIFETIME`.
CSRF
    Unsafe requests (POST, PUT, PATCH, DELETE) authenticated by the cookie must
    carry ``X-CSRF-Token``: the token returned at login and by
    ``GET /api/session``, derived from the cookie value
    (``base64url(SHA-256("imulab-csrf" 0x00 cookie))``), so a page on another
    site, which can neither read the cookie nor our responses, cannot forge it.
    Bearer-token requests need no CSRF token (browsers never add that header).
Lockout
    :data:`MAX_FAILURES` consecutive wrong passwords lock the account for
    :data:`LOCKOUT`; while locked even the right password is refused. An admin
    can unlock at once.
One answer for every refusal (OWASP ASVS 2.2, 3.2; OWASP Authentication Cheat Sheet)
    An unknown username, a wrong password and a locked account get the same
    401 and the same body, :data:`REFUSED`, after the same work (an argon2
    verification, against a dummy hash for an unknown name, and one audit
    entry), so neither the answer nor its time tells which usernames exist or
    are locked. Only the holder of the right password learns that an account
    is disabled (403).
Per-address throttle
    :data:`THROTTLE_FAILURES` failed logins from one client address within a
    sliding :data:`THROTTLE_WINDOW` refuse every further login from that
    address, for any username, with 429 and Retry-After (seconds until the
    oldest counted failure leaves the window), before any password is checked,
    so guessing across many accounts stops and refused attempts cost no argon2
    work. The failures live in the database (table ``login_failures``), so
    several server processes share one count; two simultaneous attempts may
    both pass at the threshold (a read-then-insert without a lock), an
    overshoot of at most the number of processes. Behind a reverse proxy the
    address is the proxy's unless uvicorn is told to trust its
    X-Forwarded-For (``--forwarded-allow-ips``).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import math
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ...core.errors import InputError
from ..audit.repository import record
from ..auth.service import Principal, create_token
from ..db import utcnow
from ..errors import Conflict, NotFound, Refused
from . import repository
from .models import User, UserSession
from .schemas import TokenCreate, TokenCreated, TokenPublic, UserCreate, UserPublic, UserUpdate

MAX_FAILURES = 5
LOCKOUT = timedelta(minutes=15)
THROTTLE_FAILURES = 20
THROTTLE_WINDOW = timedelta(minutes=15)
#: The one body of a refused login (unknown username, wrong password, locked account alike).
REFUSED = (f"wrong username or password (after {MAX_FAILURES} wrong passwords in a row an account is locked for "
           f"{int(LOCKOUT.total_seconds() // 60)} minutes; an admin can unlock it)")
SESSION_LIFETIME = timedelta(hours=12)
MIN_PASSWORD = 10
COOKIE = "imulab_session"
CSRF_HEADER = "X-CSRF-Token"
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})

_hasher = PasswordHasher()
_dummy_hashes: dict[tuple, str] = {}


def now() -> datetime:
    """The clock (tests move it to expire lockouts and sessions)."""
    return utcnow()


@dataclass(frozen=True)
class UserPrincipal(Principal):
    """A logged-in person (``token_id`` is None)."""

    user_id: int | None = None
    session_id: int | None = None


class LoginRefused(Refused):
    """A refused login (401, 403, 429 with Retry-After), after its failure count and audit entry are committed."""


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def _verify(hash_: str, password: str) -> bool:
    try:
        return _hasher.verify(hash_, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def _dummy_verify(password: str) -> None:
    """Spend the same time as a real check, so unknown usernames do not answer faster."""
    key = (_hasher.time_cost, _hasher.memory_cost, _hasher.parallelism)  # the cost of a real user's hash
    if key not in _dummy_hashes:
        _dummy_hashes[key] = _hasher.hash(secrets.token_urlsafe(16))
    _verify(_dummy_hashes[key], password)


def check_password_policy(username: str, password: str, field: str = "password") -> None:
    if len(password) < MIN_PASSWORD:
        raise InputError(field, f"the password has {len(password)} characters; use at least {MIN_PASSWORD} "
                                "(a few unrelated words make a long password easy to remember)")
    if password.strip().lower() == username.strip().lower() or username.lower() in password.lower():
        raise InputError(field, "the password contains the username; choose one that does not")
    if len(set(password)) < 4:
        raise InputError(field, f"the password uses only {len(set(password))} distinct characters; choose a less "
                                "repetitive one")


def hash_session_token(value: str) -> str:
    return hashlib.sha256(value.encode()).hexdigest()


def csrf_for(cookie_value: str) -> str:
    digest = hashlib.sha256(b"imulab-csrf\x00" + cookie_value.encode()).digest()
    return base64.urlsafe_b64encode(digest).rstrip(b"=").decode()


def csrf_ok(cookie_value: str, header_value: str | None) -> bool:
    return bool(header_value) and hmac.compare_digest(csrf_for(cookie_value), header_value.strip())


def to_public(user: User) -> UserPublic:
    return UserPublic(id=user.id, username=user.username, display_name=user.display_name or "", role=user.role,
                      disabled=user.disabled_at is not None, locked_until=_active_lock(user),
                      failed_logins=user.failed_logins or 0, created_at=user.created_at,
                      last_login_at=user.last_login_at, password_changed_at=user.password_changed_at)


def _active_lock(user: User) -> datetime | None:
    return user.locked_until if user.locked_until is not None and user.locked_until > now() else None


# --------------------------------------------------------------------------- users
def _get(session: Session, username: str, *, for_update: bool = False) -> User:
    user = repository.get_user(session, username, for_update=for_update)
    if user is None:
        raise NotFound(f"user {username!r}")
    return user


def create_user(session: Session, body: UserCreate, principal) -> UserPublic:
    if repository.get_user(session, body.username) is not None:
        raise Conflict(f"user {body.username!r} exists already; PATCH /api/users/{body.username} changes it")
    check_password_policy(body.username, body.password)
    t = now()
    user = repository.add_user(session, username=body.username, display_name=body.display_name, role=body.role,
                               password_hash=hash_password(body.password), failed_logins=0, created_at=t,
                               password_changed_at=t)
    record(session, principal, "user.create", "user", user.username, detail={"role": user.role})
    try:
        session.commit()
    except IntegrityError:  # a concurrent request created the same username
        session.rollback()
        raise Conflict(f"user {body.username!r} exists already")
    return to_public(user)


def list_users(session: Session) -> list[UserPublic]:
    return [to_public(u) for u in repository.list_users(session)]


def get_user(session: Session, username: str) -> UserPublic:
    return to_public(_get(session, username))


def _other_admin_credentials(session: Session, user: User) -> int:
    return repository.count_active_admins(session, excluding_user=user.id) + repository.count_active_admin_tokens(session)


def update_user(session: Session, username: str, body: UserUpdate, principal) -> UserPublic:
    user = _get(session, username, for_update=True)
    changes: dict = {}
    t = now()
    losing_admin = user.role == "admin" and user.disabled_at is None and (
        (body.role is not None and body.role != "admin") or body.disabled is True)
    if losing_admin and _other_admin_credentials(session, user) == 0:
        raise Conflict(f"{username!r} is the last admin credential (no other admin user or admin token is active); "
                       "create another admin first, or the workbench could not be administered")
    if body.display_name is not None and body.display_name != user.display_name:
        changes["display_name"] = [user.display_name, body.display_name]
        user.display_name = body.display_name
    if body.role is not None and body.role != user.role:
        changes["role"] = [user.role, body.role]
        user.role = body.role
    if body.disabled is not None and body.disabled != (user.disabled_at is not None):
        changes["disabled"] = [user.disabled_at is not None, body.disabled]
        user.disabled_at = t if body.disabled else None
        if body.disabled:
            repository.revoke_sessions(session, user.id, t)
    if body.password is not None:
        check_password_policy(user.username, body.password)
        user.password_hash = hash_password(body.password)
        user.password_changed_at = t
        user.failed_logins, user.locked_until = 0, None
        repository.revoke_sessions(session, user.id, t)
        changes["password"] = "reset"
    if body.unlock:
        changes["unlock"] = {"failed_logins": user.failed_logins, "locked_until":
                             user.locked_until.isoformat() if user.locked_until else None}
        user.failed_logins, user.locked_until = 0, None
    if changes:
        record(session, principal, "user.update", "user", user.username, detail=changes)
    session.commit()
    return to_public(user)


# --------------------------------------------------------------------------- sessions
def _anon(username: str, role: str = "anonymous") -> Principal:
    return Principal(token_id=None, name=username[:120], role=role)


def throttle_wait(session: Session, client: str | None, t: datetime) -> int:
    """Seconds until ``client`` may try again (0: not throttled); see "Per-address throttle" above."""
    if not client:
        return 0
    times = repository.recent_failures(session, client, t - THROTTLE_WINDOW, THROTTLE_FAILURES)
    if len(times) < THROTTLE_FAILURES:
        return 0
    return max(1, math.ceil((times[-1] + THROTTLE_WINDOW - t).total_seconds()))


def _refuse(session: Session, client: str | None, t: datetime) -> LoginRefused:
    """Count the failure against ``client``, commit, and return the one refusal (401 :data:`REFUSED`)."""
    if client:
        repository.add_failure(session, client, t, purge_before=t - THROTTLE_WINDOW)
    session.commit()
    return LoginRefused(401, REFUSED)


def login(session: Session, username: str, password: str, *, client: str | None = None) -> tuple[User, str, datetime]:
    """(user, cookie value, expiry) or :class:`LoginRefused` (its failure already committed)."""
    t = now()
    wait = throttle_wait(session, client, t)
    if wait:
        raise LoginRefused(429, f"too many failed logins from this address ({THROTTLE_FAILURES} within "
                                f"{int(THROTTLE_WINDOW.total_seconds() // 60)} minutes); try again in {wait} s",
                           retry_after=wait)
    user = repository.get_user(session, username, for_update=True)
    if user is None:
        _dummy_verify(password)
        record(session, _anon(username), "session.login_failed", "user", username,
               detail={"reason": "unknown username", "client": client})
        raise _refuse(session, client, t)
    locked = user.locked_until is not None and user.locked_until > t
    if user.locked_until is not None and not locked:
        user.failed_logins, user.locked_until = 0, None  # the lock has expired
    right = _verify(user.password_hash, password)  # also while locked: the same work for every refusal
    if locked:
        record(session, _anon(username, user.role), "session.login_refused", "user", username,
               detail={"reason": "locked", "locked_until": user.locked_until.isoformat(), "client": client})
        raise _refuse(session, client, t)
    if not right:
        user.failed_logins = (user.failed_logins or 0) + 1
        detail = {"reason": "wrong password", "failures": user.failed_logins, "client": client}
        action = "session.login_failed"
        if user.failed_logins >= MAX_FAILURES:
            user.locked_until = t + LOCKOUT
            detail["locked_until"] = user.locked_until.isoformat()
            action = "session.locked"
        record(session, _anon(username, user.role), action, "user", username, detail=detail)
        raise _refuse(session, client, t)
    if user.disabled_at is not None:
        record(session, _anon(username, user.role), "session.login_refused", "user", username,
               detail={"reason": "disabled", "client": client})
        session.commit()
        raise LoginRefused(403, f"the account {username!r} is disabled; ask an admin to enable it")
    if _hasher.check_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    user.failed_logins, user.locked_until, user.last_login_at = 0, None, t
    value = secrets.token_urlsafe(32)
    expires = t + SESSION_LIFETIME
    row = repository.add_session(session, user_id=user.id, token_hash=hash_session_token(value), created_at=t,
                                 expires_at=expires)
    record(session, UserPrincipal(None, user.username, user.role, user_id=user.id, session_id=row.id),
           "session.login", "user", username, detail={"session": row.id, "client": client})
    session.commit()
    return user, value, expires


def authenticate_session(session: Session, cookie_value: str) -> tuple[UserPrincipal, UserSession] | None:
    found = repository.find_session(session, hash_session_token(cookie_value))
    if found is None:
        return None
    row, user = found
    if row.revoked_at is not None or row.expires_at <= now() or user.disabled_at is not None:
        return None
    return UserPrincipal(token_id=None, name=user.username, role=user.role, user_id=user.id, session_id=row.id), row


def logout(session: Session, principal: UserPrincipal) -> None:
    row = session.get(UserSession, principal.session_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = now()
    record(session, principal, "session.logout", "user", principal.name, detail={"session": principal.session_id})
    session.commit()


def change_password(session: Session, principal: UserPrincipal, current: str, new: str) -> None:
    user = repository.get_user_by_id(session, principal.user_id)
    if user is None or not _verify(user.password_hash, current):
        raise InputError("current_password", "the current password is wrong; type it again")
    check_password_policy(user.username, new, "new_password")
    if _verify(user.password_hash, new):
        raise InputError("new_password", "the new password is the current one; choose a different one")
    t = now()
    user.password_hash = hash_password(new)
    user.password_changed_at = t
    repository.revoke_sessions(session, user.id, t, except_id=principal.session_id)
    record(session, principal, "user.password", "user", user.username, detail={"other_sessions_ended": True})
    session.commit()


# --------------------------------------------------------------------------- API tokens
def _token_public(row, creators: dict | None = None) -> TokenPublic:
    return TokenPublic(id=row.id, name=row.name, role=row.role, prefix=row.prefix, created_at=row.created_at,
                       revoked_at=row.revoked_at, created_by=(creators or {}).get(str(row.id)))


def create_api_token(session: Session, body: TokenCreate, principal) -> TokenCreated:
    row, plain = create_token(session, role=body.role, name=body.name)
    record(session, principal, "token.create", "api_token", row.id,
           detail={"name": row.name, "role": row.role, "prefix": row.prefix})
    session.commit()
    pub = _token_public(row, {str(row.id): principal.name})
    return TokenCreated(**pub.model_dump(), token=plain)


def list_api_tokens(session: Session) -> list[TokenPublic]:
    creators = repository.token_creators(session)
    return [_token_public(r, creators) for r in repository.list_tokens(session)]


def revoke_api_token(session: Session, token_id: int, principal) -> TokenPublic:
    row = repository.get_token(session, token_id, for_update=True)
    if row is None:
        raise NotFound(f"API token {token_id}")
    if row.revoked_at is not None:
        raise Conflict(f"API token {token_id} ({row.name!r}) was revoked already at {row.revoked_at.isoformat()}")
    if row.role == "admin" and repository.count_active_admin_tokens(session, excluding=row.id) == 0 \
            and repository.count_active_admins(session) == 0:
        raise Conflict(f"API token {token_id} is the last admin credential (no admin user, no other admin token); "
                       "create an admin user (POST /api/users) or another admin token first")
    row.revoked_at = now()
    record(session, principal, "token.revoke", "api_token", row.id, detail={"name": row.name, "role": row.role,
                                                                             "prefix": row.prefix})
    session.commit()
    return _token_public(row, repository.token_creators(session))

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..audit.models import AuditEvent
from ..auth.models import ApiToken
from .models import User, UserSession
from .models import LoginFailure


def get_user(session: Session, username: str, *, for_update: bool = False) -> User | None:
    q = sa.select(User).where(User.username == username)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def get_user_by_id(session: Session, user_id: int) -> User | None:
    return session.get(User, user_id)


def list_users(session: Session) -> list[User]:
    return list(session.scalars(sa.select(User).order_by(User.username)))


def add_user(session: Session, **fields) -> User:
    user = User(**fields)
    session.add(user)
    session.flush()
    return user


def count_active_admins(session: Session, *, excluding_user: int | None = None) -> int:
    q = sa.select(sa.func.count()).select_from(User).where(User.role == "admin", User.disabled_at.is_(None))
    if excluding_user is not None:
        q = q.where(User.id != excluding_user)
    return session.scalar(q)


def add_session(session: Session, **fields) -> UserSession:
    row = UserSession(**fields)
    session.add(row)
    session.flush()
    return row


def find_session(session: Session, token_hash: str) -> tuple[UserSession, User] | None:
    row = session.execute(sa.select(UserSession, User).join(User, User.id == UserSession.user_id)
                          .where(UserSession.token_hash == token_hash)).first()
    return (row[0], row[1]) if row else None


def revoke_sessions(session: Session, user_id: int, at, *, except_id: int | None = None) -> int:
    q = sa.update(UserSession).where(UserSession.user_id == user_id, UserSession.revoked_at.is_(None))
    if except_id is not None:
        q = q.where(UserSession.id != except_id)
    return session.execute(q.values(revoked_at=at)).rowcount


def list_tokens(session: Session) -> list[ApiToken]:
    return list(session.scalars(sa.select(ApiToken).order_by(ApiToken.created_at.desc(), ApiToken.id.desc())))


def get_token(session: Session, token_id: int, *, for_update: bool = False) -> ApiToken | None:
    q = sa.select(ApiToken).where(ApiToken.id == token_id)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def count_active_admin_tokens(session: Session, *, excluding: int | None = None) -> int:
    q = sa.select(sa.func.count()).select_from(ApiToken).where(ApiToken.role == "admin", ApiToken.revoked_at.is_(None))
    if excluding is not None:
        q = q.where(ApiToken.id != excluding)
    return session.scalar(q)


def token_creators(session: Session) -> dict[str, str]:
    """``{token id: actor}`` from the audit log's token.create entries."""
    rows = session.execute(sa.select(AuditEvent.entity_id, AuditEvent.actor)
                           .where(AuditEvent.action == "token.create", AuditEvent.entity == "api_token"))
    return {eid: actor for eid, actor in rows}


# --------------------------------------------------------------------------- login throttle
def recent_failures(session: Session, client: str, since, limit: int) -> list:
    """The times of ``client``'s failed logins after ``since``, newest first, at most ``limit``."""
    q = (sa.select(LoginFailure.at).where(LoginFailure.client == client, LoginFailure.at > since)
         .order_by(LoginFailure.at.desc()).limit(limit))
    return list(session.scalars(q))


def add_failure(session: Session, client: str, at, *, purge_before) -> None:
    """One failed login of ``client``; rows of every client older than ``purge_before`` go (the window passed)."""
    session.execute(sa.delete(LoginFailure).where(LoginFailure.at <= purge_before))
    session.add(LoginFailure(client=client, at=at))

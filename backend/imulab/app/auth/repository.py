from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from .models import ApiToken


def add_token(session: Session, *, name: str, role: str, token_hash: str, prefix: str) -> ApiToken:
    row = ApiToken(name=name, role=role, token_hash=token_hash, prefix=prefix)
    session.add(row)
    session.flush()
    return row


def find_active_token(session: Session, token_hash: str) -> ApiToken | None:
    return session.scalar(sa.select(ApiToken).where(ApiToken.token_hash == token_hash, ApiToken.revoked_at.is_(None)))


def count_tokens(session: Session, role: str | None = None) -> int:
    q = sa.select(sa.func.count()).select_from(ApiToken).where(ApiToken.revoked_at.is_(None))
    if role:
        q = q.where(ApiToken.role == role)
    return session.scalar(q)

"""API tokens: created once, stored as SHA-256, checked on every request.

Tokens carry 256 bits from :func:`secrets.token_urlsafe`, so a fast hash is the
right store (a password KDF adds nothing against brute force of that space and
would cost every request a KDF round).
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from sqlalchemy.orm import Session

from . import repository
from .models import ROLES, ApiToken

TOKEN_PREFIX = "iml_"


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's id, name and role."""

    token_id: int | None
    name: str
    role: str


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(session: Session, *, role: str, name: str) -> tuple[ApiToken, str]:
    """A new token row (not committed) and the plaintext token, shown once."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, not {role!r}")
    plain = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = repository.add_token(session, name=name, role=role, token_hash=hash_token(plain), prefix=plain[:12])
    return row, plain


def authenticate(session: Session, token: str) -> Principal | None:
    row = repository.find_active_token(session, hash_token(token))
    if row is None:
        return None
    return Principal(token_id=row.id, name=row.name, role=row.role)

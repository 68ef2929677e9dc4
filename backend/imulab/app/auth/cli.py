"""``imulab token create``."""

from __future__ import annotations

from .. import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from ..db import make_engine, make_sessionmaker
from ..audit.repository import record
from .service import Principal, create_token


def create_token_cli(url: str, *, role: str, name: str) -> str:
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            row, plain = create_token(session, role=role, name=name)
            record(session, Principal(None, "cli", "admin"), "token.create", "api_token", row.id,
                   detail={"name": name, "role": role, "prefix": row.prefix})
            session.commit()
        return plain
    finally:
        engine.dispose()

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from ..db import Base, JSONType, UTCDateTime, utcnow


class AuditEvent(Base):
    """Who did what, when, with which token or user, to which record.

    Append-only: migration 0003 adds triggers that refuse UPDATE and DELETE, 0006
    refuses REPLACE and TRUNCATE and chains the events (:mod:`imulab.app.audit.chain`):
    ``seq`` numbers them in commit order, ``prev_hash`` is the previous event's ``hash``.
    The three are nullable in the schema only because SQLite cannot add a NOT NULL
    column to a filled table; a trigger refuses an event without them.
    """

    __tablename__ = "audit_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(sa.String(120))
    role: Mapped[str] = mapped_column(sa.String(16))
    token_id: Mapped[int | None] = mapped_column(sa.ForeignKey("api_tokens.id", ondelete="SET NULL"), nullable=True)
    #: The logged-in user, for actions taken in a browser session (migration 0003).
    user_id: Mapped[int | None] = mapped_column(sa.ForeignKey("users.id"), nullable=True)
    action: Mapped[str] = mapped_column(sa.String(64))
    entity: Mapped[str] = mapped_column(sa.String(32))
    entity_id: Mapped[str] = mapped_column(sa.String(64))
    unit_serial: Mapped[str | None] = mapped_column(sa.String(64), index=True, nullable=True)
    inputs_sha256: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    detail: Mapped[dict] = mapped_column(JSONType, default=dict)
    #: Position in the hash chain: 1, 2, 3, ... in commit order (migration 0006).
    seq: Mapped[int | None] = mapped_column(sa.Integer, nullable=True, unique=True, index=True)
    prev_hash: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)
    hash: Mapped[str | None] = mapped_column(sa.String(64), nullable=True)

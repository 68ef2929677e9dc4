"""All database access of the replays."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from .models import Replay

#: Replays a list returns (newest first).
LIST_LIMIT = 200


def add(session: Session, **fields) -> Replay:
    row = Replay(**fields)
    session.add(row)
    session.flush()
    return row


def get(session: Session, replay_id: int) -> Replay | None:
    return session.get(Replay, replay_id)


def summaries(session: Session, limit: int = LIST_LIMIT) -> list:
    """The newest replays without their results: a result holds megabytes of trajectories, so only its drift
    table is read (``row.drift``)."""
    cols = (Replay.id, Replay.name, Replay.status, Replay.progress, Replay.created_by, Replay.created_at,
            Replay.finished_at, Replay.error, Replay.result["drift"].label("drift"))
    return list(session.execute(sa.select(*cols).order_by(Replay.id.desc()).limit(limit)))


def names_like(session: Session, pattern: str) -> set[str]:
    """Names of the replays matching the SQL LIKE ``pattern`` (the demo drives already seeded)."""
    return set(session.scalars(sa.select(Replay.name).where(Replay.name.like(pattern))))


def status(session: Session, replay_id: int) -> str | None:
    """The replay's status (None: no such replay), read in a fresh snapshot that ends here (the connection
    goes back to the pool)."""
    value = session.scalar(sa.select(Replay.status).where(Replay.id == replay_id))
    session.rollback()
    return value

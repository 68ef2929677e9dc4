from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..text import could_be_serial
from .models import Unit


def get_by_serial(session: Session, serial: str, *, for_update: bool = False) -> Unit | None:
    """The unit, or None; a string no stored serial can equal (e.g. with a NUL, which PostgreSQL refuses in a
    query) is None without asking the database, so every ``/api/units/{serial}/...`` route answers 404."""
    if not isinstance(serial, str) or not could_be_serial(serial):
        return None
    q = sa.select(Unit).where(Unit.serial == serial)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def add(session: Session, *, serial: str, model: str) -> Unit:
    unit = Unit(serial=serial, model=model)
    session.add(unit)
    session.flush()
    return unit

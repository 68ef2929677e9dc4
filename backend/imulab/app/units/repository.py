from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..calibrations.models import Calibration
from .models import Unit


def get_by_serial(session: Session, serial: str, *, for_update: bool = False) -> Unit | None:
    q = sa.select(Unit).where(Unit.serial == serial)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def add(session: Session, *, serial: str, model: str) -> Unit:
    unit = Unit(serial=serial, model=model)
    session.add(unit)
    session.flush()
    return unit


def list_with_counts(session: Session, *, limit: int = 1000) -> list[tuple[Unit, int]]:
    counts = (sa.select(Calibration.unit_id, sa.func.count().label("n")).group_by(Calibration.unit_id).subquery())
    q = (sa.select(Unit, sa.func.coalesce(counts.c.n, 0)).outerjoin(counts, counts.c.unit_id == Unit.id)
         .order_by(Unit.created_at.desc(), Unit.id.desc()).limit(limit))
    return [(u, n) for u, n in session.execute(q)]

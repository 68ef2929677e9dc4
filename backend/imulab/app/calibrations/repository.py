from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..units.models import Unit
from .models import Calibration


def next_revision(session: Session, unit_id: int, kind: str) -> int:
    cur = session.scalar(sa.select(sa.func.max(Calibration.revision)).where(Calibration.unit_id == unit_id,
                                                                            Calibration.kind == kind))
    return (cur or 0) + 1


def add(session: Session, **fields) -> Calibration:
    cal = Calibration(**fields)
    session.add(cal)
    session.flush()
    return cal


def get(session: Session, calibration_id: int) -> Calibration | None:
    return session.get(Calibration, calibration_id)


def for_unit(session: Session, unit_id: int) -> list[Calibration]:
    return list(session.scalars(sa.select(Calibration).where(Calibration.unit_id == unit_id)
                                .order_by(Calibration.created_at.desc(), Calibration.id.desc())))


def count_for_unit(session: Session, unit_id: int) -> int:
    return session.scalar(sa.select(sa.func.count()).select_from(Calibration).where(Calibration.unit_id == unit_id))


def units_with_counts(session: Session, *, limit: int = 1000) -> list[tuple[Unit, int]]:
    """Every unit (newest first) with its number of calibrations (one query)."""
    counts = (sa.select(Calibration.unit_id, sa.func.count().label("n")).group_by(Calibration.unit_id).subquery())
    q = (sa.select(Unit, sa.func.coalesce(counts.c.n, 0)).outerjoin(counts, counts.c.unit_id == Unit.id)
         .order_by(Unit.created_at.desc(), Unit.id.desc()).limit(limit))
    return [(u, n) for u, n in session.execute(q)]


def latest_calibrations(session: Session, unit_ids) -> dict[int, Calibration]:
    """The newest calibration of each unit (one query)."""
    if not unit_ids:
        return {}
    newest = (sa.select(Calibration.unit_id, sa.func.max(Calibration.id).label("id"))
              .where(Calibration.unit_id.in_(list(unit_ids))).group_by(Calibration.unit_id).subquery())
    rows = session.scalars(sa.select(Calibration).join(newest, newest.c.id == Calibration.id))
    return {c.unit_id: c for c in rows}

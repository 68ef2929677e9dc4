from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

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

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from .models import NoiseAnalysis


def add(session: Session, **fields) -> NoiseAnalysis:
    row = NoiseAnalysis(**fields)
    session.add(row)
    session.flush()
    return row


def get(session: Session, analysis_id: int) -> NoiseAnalysis | None:
    return session.get(NoiseAnalysis, analysis_id)


def for_unit(session: Session, unit_id: int) -> list[NoiseAnalysis]:
    return list(session.scalars(sa.select(NoiseAnalysis).where(NoiseAnalysis.unit_id == unit_id)
                                .order_by(NoiseAnalysis.id.desc())))

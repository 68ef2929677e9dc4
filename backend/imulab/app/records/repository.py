from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..calibrations.models import Calibration
from ..units.models import Unit
from .models import CalibrationApproval, ModelLimits


def get_calibration(session: Session, calibration_id: int, *, for_update: bool = False) -> Calibration | None:
    q = sa.select(Calibration).where(Calibration.id == calibration_id)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def get_limits(session: Session, model: str, *, for_update: bool = False) -> ModelLimits | None:
    q = sa.select(ModelLimits).where(ModelLimits.model == model)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def add_limits(session: Session, **fields) -> ModelLimits:
    row = ModelLimits(**fields)
    session.add(row)
    session.flush()
    return row


def all_limits(session: Session) -> dict[str, ModelLimits]:
    return {r.model: r for r in session.scalars(sa.select(ModelLimits))}


def add_approval(session: Session, **fields) -> CalibrationApproval:
    row = CalibrationApproval(**fields)
    session.add(row)
    session.flush()
    return row


def approved_of(session: Session, unit_id: int, kind: str) -> list[Calibration]:
    """The approved (in force) calibrations of a unit and kind (at most one when the rules held)."""
    return list(session.scalars(sa.select(Calibration).where(Calibration.unit_id == unit_id, Calibration.kind == kind,
                                                             Calibration.status == "approved")
                                .order_by(Calibration.revision.desc()).with_for_update()))


def for_unit_kind(session: Session, unit_id: int) -> list[Calibration]:
    return list(session.scalars(sa.select(Calibration).where(Calibration.unit_id == unit_id)
                                .order_by(Calibration.kind, Calibration.revision)))


def model_summaries(session: Session) -> list[tuple[str, int, int]]:
    """(model, units, calibrations) for every model with a unit."""
    n_cal = (sa.select(Calibration.unit_id, sa.func.count().label("n")).group_by(Calibration.unit_id).subquery())
    q = (sa.select(Unit.model, sa.func.count(Unit.id), sa.func.coalesce(sa.func.sum(n_cal.c.n), 0))
         .outerjoin(n_cal, n_cal.c.unit_id == Unit.id).group_by(Unit.model).order_by(Unit.model))
    return [(m, int(u), int(c)) for m, u, c in session.execute(q)]


def fleet_calibrations(session: Session, model: str, kind: str, statuses: tuple[str, ...] | None):
    """(serial, calibration) of every unit of ``model``, in unit then revision order."""
    q = (sa.select(Unit.serial, Calibration).join(Calibration, Calibration.unit_id == Unit.id)
         .where(Unit.model == model, Calibration.kind == kind))
    if statuses:
        q = q.where(Calibration.status.in_(statuses))
    q = q.order_by(Unit.serial, Calibration.revision)
    return [(s, c) for s, c in session.execute(q)]


def count_units(session: Session, model: str) -> int:
    return session.scalar(sa.select(sa.func.count()).select_from(Unit).where(Unit.model == model))

from __future__ import annotations

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ..audit.repository import record
from ..errors import Conflict, NotFound
from ..idempotency import Idempotency
from . import repository
from .models import Unit
from .schemas import UnitCreate, UnitPublic


def _latest(cal) -> dict | None:
    if cal is None:
        return None
    return {"id": cal.id, "kind": cal.kind, "revision": cal.revision, "status": cal.status,
            "created_at": cal.created_at.isoformat(),
            "passed": all(c.get("passed", True) or c.get("severity") == "warning" for c in cal.checks)}


def to_public(unit: Unit, n_calibrations: int = 0, latest=None) -> UnitPublic:
    return UnitPublic(serial=unit.serial, model=unit.model, created_at=unit.created_at, calibrations=n_calibrations,
                      latest=_latest(latest))


def create(session: Session, body: UnitCreate, principal, idem: Idempotency | None = None):
    """POST /api/units: the rendered 201 answer (a Response)."""
    idem = idem or Idempotency()
    idem.lookup(session)
    idem.claim(session)
    if repository.get_by_serial(session, body.serial) is not None:
        session.rollback()
        raise Conflict(f"unit {body.serial!r} exists already; GET /api/units/{body.serial} shows it")
    try:
        unit = repository.add(session, serial=body.serial, model=body.model)
    except IntegrityError:  # a concurrent request registered the same serial (PostgreSQL)
        session.rollback()
        raise Conflict(f"unit {body.serial!r} exists already")
    record(session, principal, "unit.create", "unit", unit.serial, unit_serial=unit.serial, detail={"model": unit.model})
    session.flush()
    return idem.commit(session, to_public(unit), 201)


def get(session: Session, serial: str) -> Unit:
    unit = repository.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    return unit

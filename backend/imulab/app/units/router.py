from __future__ import annotations

from fastapi import APIRouter

from ..errors import error
from ..strict_json import StrictJSONRoute
from ..auth.deps import AnyRole, Idem, SessionDep, Writer
from ..calibrations import repository as cal_repo
from . import service
from .schemas import SerialPath, UnitCreate, UnitPublic

router = APIRouter(prefix="/api/units", tags=["units"], route_class=StrictJSONRoute)


@router.post("", status_code=201, response_model=UnitPublic, summary="Register a unit",
             responses={409: error("the serial exists already")})
def create_unit(body: UnitCreate, session: SessionDep, principal: Writer, idem: Idem) -> UnitPublic:
    return service.create(session, body, principal, idem)


@router.get("", response_model=list[UnitPublic], summary="All units, newest first")
def list_units(session: SessionDep, principal: AnyRole) -> list[UnitPublic]:
    rows = cal_repo.units_with_counts(session)
    latest = cal_repo.latest_calibrations(session, [u.id for u, _ in rows])
    return [service.to_public(u, n, latest.get(u.id)) for u, n in rows]


@router.get("/{serial}", response_model=UnitPublic, summary="One unit",
            description="404 for a serial no unit has, including any value outside the serial rule.")
def get_unit(serial: SerialPath, session: SessionDep, principal: AnyRole) -> UnitPublic:
    unit = service.get(session, serial)
    n = cal_repo.count_for_unit(session, unit.id)
    return service.to_public(unit, n, cal_repo.latest_calibrations(session, [unit.id]).get(unit.id))

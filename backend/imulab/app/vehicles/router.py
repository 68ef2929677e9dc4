from __future__ import annotations

from fastapi import APIRouter, Query, Request

from ..auth.deps import AnyRole, SessionDep, Supervisor
from ..errors import error
from ..params import IdPath
from ..strict_json import StrictJSONRoute
from . import relay, service
from . import undo as undo_writes
from .schemas import ApplyRequest, ApplyResult, UndoRequest, WriteRecord

router = APIRouter(tags=["vehicles"], route_class=StrictJSONRoute)


@router.get("/api/devices/{device_id}/parameters", response_model=dict[str, float],
            summary="A vehicle's parameters",
            responses={409: error("the vehicle did not answer a refresh"),
                       422: error("the device is not a vehicle")},
            description="`{NAME: value}` of a flight controller (or of the vehicle of one of its IMU instances), as "
                        "last received over MAVLink (the whole list is read on connect; every write updates it). "
                        "`refresh=true` reads the whole list from the vehicle again. Integers (PX4's bytewise and "
                        "ArduPilot's cast encodings both decoded) as numbers. Roles: all.")
def get_parameters(device_id: str, request: Request, principal: AnyRole,
                   refresh: bool = Query(False, description="read the list from the vehicle again")) -> dict:
    devices = request.app.state.devices
    if relay.forwarded(devices, device_id):  # relay mode: the station that owns the vehicle reads it
        return relay.call(devices, "vehicle.parameters", device_id, relay.PARAMETERS_TIMEOUT_S, refresh=refresh)
    return service.parameters(devices, device_id, refresh)


@router.post("/api/calibrations/{calibration_id}/apply", response_model=ApplyResult,
             summary="Write an approved calibration into a vehicle and verify it",
             responses={409: error("not approved (a draft or superseded), the vehicle is not answering, or a "
                                   "parameter did not take: `detail` names each, with `previous`"),
                        422: error("the device is not a vehicle carrying this calibration's unit")},
             description="Writes the parameters of the calibration's PX4 or ArduPilot export (the vehicle's "
                         "firmware decides which; renamed to the IMU instance the unit is: CAL_ACC1_* for PX4's "
                         "second IMU, INS_ACC2OFFS_* for ArduPilot's; PX4's device ids set to the sensor's) with "
                         "PARAM_SET, reads every one back and compares it to the precision of its type. 200: "
                         "`written`, `verified` true, `previous` (the values replaced). 409 when a parameter did not "
                         "take (`detail.not_taken`, the others written back to `previous`), when the link was lost "
                         "during the write (`detail.previous` to restore; never reported as a success), or when "
                         "the calibration is not the approved one in force (nothing written). Every write that "
                         "reached the vehicle is kept with an audit entry. Roles: supervisor, admin.")
def apply_calibration(calibration_id: IdPath, body: ApplyRequest, request: Request, session: SessionDep,
                      principal: Supervisor):
    devices = request.app.state.devices
    if relay.forwarded(devices, body.device):  # relay mode: the station that owns the vehicle writes it
        return relay.call(devices, "vehicle.apply", body.device, relay.APPLY_TIMEOUT_S, calibration=calibration_id,
                          principal=relay.principal_args(principal))
    return service.apply(session, devices, calibration_id, body.device, principal)


@router.get("/api/devices/{device_id}/writes", response_model=list[WriteRecord],
            summary="The writes into a vehicle, newest first",
            description="Every write that reached the vehicle (or one of its IMU instances): who, when, which "
                        "calibration, the outcome, the values it replaced and read back, the write it undid "
                        "(`undoes`) and the one that undid it (`undone_by`). Kept also after the vehicle is "
                        "disconnected. Roles: all.")
def list_writes(device_id: str, session: SessionDep, principal: AnyRole) -> list[dict]:
    return undo_writes.writes(session, device_id)


@router.post("/api/vehicles/writes/{write_id}/undo", response_model=ApplyResult,
             summary="Undo a write into a vehicle: the values it replaced written back and verified",
             responses={404: error("no such write"),
                        409: error("the write did not take, was undone already, the vehicle is not connected, its "
                                   "values changed since (`detail.changed`; send `force`), or a parameter did not "
                                   "take")},
             description="Writes the write's `previous` back with the machinery of a calibration's write (present "
                         "values read first, every value read back, the rest written back on a refusal, a lost link "
                         "never a success) and keeps it as a new write that `undoes` the first, with its own "
                         "`previous` (so an undo can be undone) and an audit entry `calibration.undo`. When the "
                         "vehicle no longer holds what the write left, 409 naming each parameter, nothing written, "
                         "unless `force` is true. Roles: supervisor, admin.")
def undo_write(write_id: IdPath, request: Request, session: SessionDep, principal: Supervisor,
               body: UndoRequest | None = None):
    devices = request.app.state.devices
    force = bool(body and body.force)
    device = undo_writes.get(session, write_id).device
    if relay.forwarded(devices, device):  # relay mode: the station that owns the vehicle writes it
        return relay.call(devices, "vehicle.undo", device, relay.APPLY_TIMEOUT_S, write=write_id, force=force,
                          principal=relay.principal_args(principal))
    return undo_writes.undo(session, devices, write_id, principal, force)

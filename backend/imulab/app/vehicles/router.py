from __future__ import annotations

from fastapi import APIRouter, Query, Request

from ..auth.deps import AnyRole, SessionDep, Supervisor
from ..errors import error
from ..params import IdPath
from ..strict_json import StrictJSONRoute
from . import relay, service
from .schemas import ApplyRequest, ApplyResult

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

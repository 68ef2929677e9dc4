from __future__ import annotations

from fastapi import APIRouter, Query, Response

from ..errors import error
from ..jsonarrays import MatrixJSONRoute
from ..params import IdPath
from ..auth.deps import AnyRole, Idem, SessionDep, Writer
from ..exports import formats as export_formats
from ..exports import service as export_service
from ..records import readmodel
from ..units.service import get as get_unit
from . import service
from .schemas import AccelCalibrationCreate, CalibrationPublic, GyroCalibrationCreate, ThermalCalibrationCreate

router = APIRouter(tags=["calibrations"], route_class=MatrixJSONRoute)


@router.post("/api/units/{serial}/accel-calibrations", status_code=201, response_model=CalibrationPublic,
             summary="Six-face accelerometer calibration",
             description="The published six-face method: columns of `matrix` from half the up/down differences "
                         "over g, `bias` the mean of the three up/down half-sums; least-squares uncertainties "
                         "(1 sigma) from the residual noise. Stores the raw captures with the result.")
def create_accel_calibration(serial: str, body: AccelCalibrationCreate, session: SessionDep,
                             principal: Writer, idem: Idem) -> CalibrationPublic:
    return service.create_accel(session, serial, body, principal, idem, render=readmodel.to_public)


@router.post("/api/units/{serial}/gyro-calibrations", status_code=201, response_model=CalibrationPublic,
             summary="Rate-table gyroscope calibration",
             description="The study's rate-table method (per cw/ccw pair: bias = half sum, gain = half difference "
                         "over the reference on the axis with the larger reference) and the full model by least "
                         "squares over all cases, with 1-sigma uncertainties. `cases` and `pairs` in the response "
                         "follow the order given.")
def create_gyro_calibration(serial: str, body: GyroCalibrationCreate, session: SessionDep,
                            principal: Writer, idem: Idem) -> CalibrationPublic:
    return service.create_gyro(session, serial, body, principal, idem, render=readmodel.to_public)


@router.post("/api/units/{serial}/thermal-calibrations", status_code=201, response_model=CalibrationPublic,
             summary="Thermal calibration: bias against temperature",
             description="The unit at rest on one or more faces while its temperature changes (chamber setpoints or "
                         "a slow ramp). Per axis bias(T) = sum c_k (T - reference_c)^k, k <= order (<= 3, chosen by "
                         "cross-validation), in m/s^2 and rad/s with the gravity of the face removed; `accel.scale_poly` "
                         "where opposite faces separate scale from bias. 1-sigma `uncertainty` of the coefficients, a "
                         "band in `details.curve`, warming/cooling hysteresis and checks (range, stillness, "
                         "temperature rate, residuals). Exports: json, px4 (TC_A0_*/TC_G0_*), ardupilot (INS_TCAL1_*).")
def create_thermal_calibration(serial: str, body: ThermalCalibrationCreate, session: SessionDep,
                               principal: Writer, idem: Idem) -> CalibrationPublic:
    return service.create_thermal(session, serial, body, principal, idem, render=readmodel.to_public)


@router.get("/api/units/{serial}/calibrations", response_model=list[CalibrationPublic], summary="A unit's calibrations, newest first")
def list_calibrations(serial: str, session: SessionDep, principal: AnyRole) -> list[CalibrationPublic]:
    return [v.public() for v in readmodel.for_unit(session, get_unit(session, serial))]


@router.get("/api/calibrations/{calibration_id}", response_model=CalibrationPublic, summary="One calibration")
def get_calibration(calibration_id: IdPath, session: SessionDep, principal: AnyRole) -> CalibrationPublic:
    return readmodel.load(session, calibration_id).public()


@router.get("/api/export-formats", summary="Export formats the server can write")
def list_formats(principal: AnyRole) -> list[dict]:
    return export_formats.describe()


@router.get("/api/calibrations/{calibration_id}/export", summary="Export a calibration file",
            response_class=Response,
            responses={200: {"description": "The file, in the format's media type", "content": {
                mt: {} for mt in sorted({f.media_type for f in export_formats.FORMATS.values()})}},
                503: error("the signing key is locked (the message says how to unlock it)")})
def export_calibration(calibration_id: IdPath, session: SessionDep, principal: AnyRole,
                       format: str = Query("json", description="one of GET /api/export-formats")) -> Response:
    view = readmodel.load(session, calibration_id, with_noise=format == "kalibr")
    content, media_type, filename = export_service.export(session, view, format, principal)
    return Response(content=content, media_type=media_type,
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})

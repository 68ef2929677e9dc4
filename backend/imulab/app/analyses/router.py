from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, File, Form, Query, Request, UploadFile
from fastapi.responses import Response

from ..strict_json import StrictJSONRoute
from ..params import IdPath
from ..auth.deps import AnyRole, Idem, SessionDep, Writer
from . import service
from .schemas import NoiseAnalysisCreate, NoiseAnalysisPublic

router = APIRouter(tags=["noise"], route_class=StrictJSONRoute)


@router.post("/api/units/{serial}/noise-analyses", status_code=201, response_model=NoiseAnalysisPublic,
             responses={202: {"model": NoiseAnalysisPublic, "description": "Queued: poll GET /api/noise-analyses/{id}"}},
             summary="Allan-deviation noise analysis of a static record",
             description="Overlapping Allan deviation per axis, white noise (ARW/VRW), bias instability, random walk, "
                         "grade and predicted free-inertial drift. Records up to "
                         f"{service.INLINE_MAX_SAMPLES} samples are analysed at once (201); longer ones run as a "
                         "background job (202 with `id`; poll until `status` is \"done\").")
def create_noise_analysis(serial: str, body: NoiseAnalysisCreate, request: Request, session: SessionDep,
                          principal: Writer, idem: Idem):
    return service.create(session, serial, body, principal, request.app.state.jobs,
                          getattr(request.app.state, "recorder", None), idem=idem)


@router.post("/api/units/{serial}/noise-analyses/upload", status_code=201, response_model=NoiseAnalysisPublic,
             responses={202: {"model": NoiseAnalysisPublic, "description": "Queued: poll GET /api/noise-analyses/{id}"}},
             summary="Noise analysis of a CSV file (long records)",
             description="`file`: CSV with the header t,ax,ay,az,gx,gy,gz (as `imulab capture` writes; the rate comes "
                         "from t unless `rate_hz` is given) or ax,ay,az,gx,gy,gz (then `rate_hz` is required). "
                         "Form fields: rate_hz, accel_units, gyro_units, per_decade.")
async def upload_noise_analysis(serial: str, request: Request, session: SessionDep, principal: Writer,
                                file: UploadFile = File(...),
                                rate_hz: float | None = Form(None, gt=0, le=100_000, allow_inf_nan=False),
                                accel_units: Literal["m/s^2", "g"] = Form("m/s^2"),
                                gyro_units: Literal["rad/s", "deg/s"] = Form("rad/s"),
                                per_decade: int = Form(10, ge=3, le=50)):
    # The form fields carry the constraints of NoiseAnalysisCreate, so a bad one is a 422 naming it.
    samples, rate = service.parse_csv(await file.read(), rate_hz)
    body = NoiseAnalysisCreate.model_validate({"rate_hz": rate, "accel_units": accel_units, "gyro_units": gyro_units,
                                               "per_decade": per_decade})
    return service.create(session, serial, body, principal, request.app.state.jobs,
                          getattr(request.app.state, "recorder", None), samples=samples)


@router.get("/api/units/{serial}/noise-analyses", summary="A unit's noise analyses, newest first (summaries)")
def list_noise_analyses(serial: str, session: SessionDep, principal: AnyRole) -> list[dict]:
    return service.for_unit(session, serial)


@router.get("/api/noise-analyses/{analysis_id}", response_model=NoiseAnalysisPublic, summary="One noise analysis")
def get_noise_analysis(analysis_id: IdPath, session: SessionDep, principal: AnyRole) -> NoiseAnalysisPublic:
    return service.get(session, analysis_id)


@router.get("/api/noise-analyses/{analysis_id}/export", summary="Kalibr imu.yaml from a noise analysis",
            response_class=Response, responses={200: {"description": "imu.yaml",
                                                      "content": {"application/x-yaml": {}}}})
def export_noise_analysis(analysis_id: IdPath, session: SessionDep, principal: AnyRole,
                          format: str = Query("kalibr", description='"kalibr" (imu.yaml)'),
                          rostopic: str = Query("/imu0", description="rostopic written into the file")) -> Response:
    text, filename = service.kalibr_yaml(session, analysis_id, format=format, rostopic=rostopic)
    return Response(text, media_type="application/x-yaml",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})

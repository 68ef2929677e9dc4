from __future__ import annotations

from fastapi import APIRouter, Query
from fastapi.responses import Response

from ..auth.deps import Admin, AnyRole, SessionDep
from ..errors import error
from ..errors import NotFound
from ..strict_json import StrictJSONRoute
from . import service
from .schemas import DueUnit, LabPublic, LabUpdate, LogoSet

router = APIRouter(tags=["lab"], route_class=StrictJSONRoute)


@router.get("/api/lab", response_model=LabPublic, summary="The lab's settings",
            description="Certificate branding (name, address, accreditation, signatory, logo), the approval policy "
                        "(`four_eyes`) and the recalibration intervals.")
def get_lab(session: SessionDep, principal: AnyRole) -> LabPublic:
    return service.public(session)


@router.patch("/api/lab", response_model=LabPublic, summary="Change the lab's settings (admin)",
              description="Fields sent are set; null puts a field back to its default; fields left out are kept. "
                          "`four_eyes` true: whoever recorded a calibration or ran its procedure may not approve it "
                          "(403). Audited.")
def patch_lab(body: LabUpdate, session: SessionDep, principal: Admin) -> LabPublic:
    return service.update(session, body, principal)


@router.put("/api/lab/logo", response_model=LabPublic, summary="Set the certificate logo (admin)",
            description="A PNG or JPEG (checked by its signature, at most 256 KiB) as a data URL. Audited.")
def put_logo(body: LogoSet, session: SessionDep, principal: Admin) -> LabPublic:
    return service.set_logo(session, body.image, principal)


@router.delete("/api/lab/logo", response_model=LabPublic, summary="Remove the certificate logo (admin)")
def delete_logo(session: SessionDep, principal: Admin) -> LabPublic:
    return service.set_logo(session, None, principal)


@router.get("/api/lab/logo", summary="The certificate logo", response_class=Response,
            responses={200: {"content": {"image/png": {}, "image/jpeg": {}}}, 404: error("no logo set")})
def get_logo(session: SessionDep, principal: AnyRole) -> Response:
    row = service.get_row(session)
    if row is None or row.logo is None:
        raise NotFound("logo")
    return Response(row.logo, media_type=row.logo_type, headers={"Content-Disposition": "inline"})


@router.get("/api/recalibration-due", response_model=list[DueUnit], summary="Units due for recalibration",
            description="Each unit's approved calibrations with their due date (calibration date + the interval of "
                        "its model, else the lab's, else 365 days), most urgent first: overdue, never approved, "
                        "then due within `within_days`. `within_days` omitted: every unit.")
def recalibration_due(session: SessionDep, principal: AnyRole,
                      within_days: int | None = Query(None, ge=0, le=3650,
                                                      description="keep units due within this many days")
                      ) -> list[DueUnit]:
    return service.due_units(session, within_days=within_days)

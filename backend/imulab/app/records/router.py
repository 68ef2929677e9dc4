from __future__ import annotations

import hashlib
from typing import Literal

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import HTMLResponse, Response
from starlette.concurrency import run_in_threadpool

from ..security import csp_allowing
from ..strict_json import StrictJSONRoute
from ..errors import error
from ..params import IdPath
from ..auth.deps import Admin, AnyRole, SessionDep, Supervisor, Writer
from ..calibrations.schemas import CalibrationPublic
from . import certificate, certificate_pdf, service
from .schemas import ApproveRequest, CalibrationAnnotate, FleetStats, LimitsPublic, LimitsSet, ModelSummary, UnitHistory

router = APIRouter(tags=["records"], route_class=StrictJSONRoute)


@router.post("/api/calibrations/{calibration_id}/approve", response_model=CalibrationPublic,
             responses={409: error("not a draft, older than the approved revision, or a failed verdict "
                                   "without override_reason")},
             summary="Approve a draft calibration (supervisor or admin)",
             description="Draft -> approved; the unit's previously approved revision of the same kind becomes "
                         "superseded. The verdict and the limits as they stand are frozen with the approval. A failed "
                         "verdict needs `override_reason`. 409 for a calibration that is not a draft, or older than "
                         "the approved revision.")
def approve(calibration_id: IdPath, session: SessionDep, principal: Supervisor,
            body: ApproveRequest | None = Body(None)) -> CalibrationPublic:
    return service.approve(session, calibration_id, body, principal)


@router.patch("/api/calibrations/{calibration_id}", response_model=CalibrationPublic,
              responses={409: error("approved or superseded: immutable")},
              summary="Annotate a draft calibration",
              description="Temperature, equipment, procedure, location, notes (printed on the certificate); a field "
                          "sent as null is cleared. Approved and superseded calibrations are immutable: 409.")
def annotate(calibration_id: IdPath, body: CalibrationAnnotate, session: SessionDep, principal: Writer) -> CalibrationPublic:
    return service.annotate(session, calibration_id, body, principal)


@router.get("/api/calibrations/{calibration_id}/certificate", summary="Printable calibration certificate",
            description="HTML with a print stylesheet (A4), or `format=pdf` printed by headless Chromium in a background "
                        "job (the job engine's workers on PostgreSQL) and served from storage afterwards. Unit, "
                        "method and procedure, equipment, environment (local gravity and its source, latitude, "
                        "temperature), results with standard and expanded uncertainties, checks, verdict, approver.",
            response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {}, "application/pdf": {}}},
                       503: {"description": "no Chromium to render the PDF, or the PDF still being printed "
                                            "(Retry-After)"}})
async def get_certificate(calibration_id: IdPath, session: SessionDep, principal: AnyRole, request: Request,
                          format: Literal["html", "pdf"] = Query("html", description="html or pdf")):
    # async: a PDF's wait for its job holds no thread (certificate_pdf.pdf); the reads and writes run on
    # worker threads, one short call each.
    ctx, html = await run_in_threadpool(_rendered, session, calibration_id, principal)
    cal = ctx["cal"]
    name = certificate.certificate_number(cal)
    if format == "pdf":
        pdf = await certificate_pdf.pdf(session, request.app.state.jobs, ctx, html, principal)  # or a 503 saying why
        await run_in_threadpool(service.audit_certificate, session, cal, principal, "pdf",
                                hashlib.sha256(pdf).hexdigest())
        return Response(pdf, media_type="application/pdf",
                        headers={"Content-Disposition": f'inline; filename="{_safe(name)}.pdf"'})
    await run_in_threadpool(service.audit_certificate, session, cal, principal, "html",
                            hashlib.sha256(html.encode()).hexdigest())
    return HTMLResponse(html, headers={"Content-Disposition": f'inline; filename="{_safe(name)}.html"',
                                       "Content-Security-Policy": csp_allowing(certificate.PRINT_SCRIPT)})


def _rendered(session, calibration_id: int, principal) -> tuple[dict, str]:
    """(context, HTML) of the certificate, its transaction ended (nothing held while a PDF is awaited; the
    commit keeps a signing key made on first use)."""
    ctx = service.certificate_context(session, calibration_id, principal)
    session.commit()
    return ctx, certificate.render_html(ctx)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


@router.get("/api/units/{serial}/history", response_model=UnitHistory, summary="A unit's revisions per kind",
            description="Per kind (accel, gyro): every revision, oldest first, with its status, verdict and "
                        "approval, and `current`, the approved revision in force.")
def unit_history(serial: str, session: SessionDep, principal: AnyRole) -> UnitHistory:
    return service.history(session, serial)


@router.get("/api/models", response_model=list[ModelSummary], summary="Unit models, with their limits")
def list_models(session: SessionDep, principal: AnyRole) -> list[ModelSummary]:
    return service.list_models(session)


@router.get("/api/models/{model}/limits", response_model=LimitsPublic, summary="Pass/fail limits of a model")
def get_limits(model: str, session: SessionDep, principal: AnyRole) -> LimitsPublic:
    return service.get_limits(session, model)


@router.put("/api/models/{model}/limits", response_model=LimitsPublic, summary="Set the pass/fail limits of a model (admin)",
            description="Replaces the model's limits. Per kind (accel, gyro), in SI: `bias_max` (|bias| per axis, "
                        "m/s^2 or rad/s), `scale_error_max` (|scale - 1|), `misalignment_max` (|off-diagonal|, rad), "
                        "`noise_max` (white-noise density, m/s^2/sqrt(Hz) or rad/s/sqrt(Hz)). Every draft's verdict "
                        "follows at once; approved records keep the verdict frozen at approval.")
def set_limits(model: str, body: LimitsSet, session: SessionDep, principal: Admin) -> LimitsPublic:
    return service.set_limits(session, model, body, principal)


@router.get("/api/models/{model}/fleet", response_model=FleetStats, summary="Fleet statistics of a model",
            description="The spread of each parameter across units (the latest approved, or latest of any status, "
                        "per unit: mean, std, min, max, mean +- 3 std) and each unit's history across "
                        "recalibrations with individuals-chart limits (sigma = mean moving range / 1.128) for a "
                        "control chart.")
def get_fleet(model: str, session: SessionDep, principal: AnyRole,
              kind: Literal["accel", "gyro"] = Query("accel"),
              basis: Literal["approved", "latest"] = Query("approved", description="approved: approved and "
                                                                                  "superseded revisions; latest: all")
              ) -> FleetStats:
    return service.fleet(session, model, kind, basis)

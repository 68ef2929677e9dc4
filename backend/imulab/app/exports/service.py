"""Export use cases: the record from the read model, the signed file, the audit entry."""

from __future__ import annotations

import hashlib

from sqlalchemy.orm import Session

from ..audit.repository import record as audit
from ..calibrations.models import THERMAL_KEYS
from ..db import utcnow
from ..records import readmodel
from ..records.readmodel import CalibrationView
from ..signing.service import signer_or_503
from .formats import ExportRecord, get_format, render_record

__all__ = ["build_record", "export", "export_record", "signer_or_503"]


def export_record(view: CalibrationView, *, principal=None, with_noise: bool = False) -> ExportRecord:
    """The :class:`ExportRecord` of a calibration's read model (plain values, SI; no query).

    ``with_noise``: carry the unit's latest noise analysis (Kalibr), which the
    view must have been loaded with (``readmodel.load(..., with_noise=True)``).
    """
    cal = view.cal
    if cal.kind == "thermal":  # no static model; the polynomials travel in ``thermal``
        thermal = {k: cal.parameters.get(k) for k in THERMAL_KEYS}
        eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        bias, matrix, scale, mis = [0.0] * 3, eye, [1.0] * 3, eye
    else:
        thermal = None
        p = cal.parameters
        bias, matrix, scale, mis = p["bias"], p["matrix"], p["scale"], p["misalignment"]
    return ExportRecord(
        id=cal.id, unit=view.unit.serial, unit_model=view.unit.model, kind=cal.kind, revision=cal.revision,
        status=cal.status, method=cal.method, bias=[float(v) for v in bias],
        matrix=[[float(v) for v in r] for r in matrix], scale=[float(v) for v in scale],
        misalignment=[[float(v) for v in r] for r in mis], uncertainty=cal.uncertainty, thermal=thermal,
        conditions=cal.conditions, checks=cal.checks, created_by=cal.created_by, created_at=cal.created_at,
        inputs_sha256=cal.inputs_sha256, captures=[c.model_dump() for c in view.captures],
        g_sensitivity=cal.parameters.get("g_sensitivity"), verdict=view.verdict, approval=view.approval_public(),
        noise=view.noise if with_noise else None,
        exported_at=utcnow().replace(microsecond=0), exported_by=getattr(principal, "name", None),
    )


def _view(session: Session, calibration, with_noise: bool) -> CalibrationView:
    """The read model of ``calibration``: a view, or anything with the calibration's ``id``
    (a ``CalibrationPublic``, a row), loaded once."""
    if isinstance(calibration, CalibrationView) and (not with_noise or calibration.noise is not None):
        return calibration
    return readmodel.load(session, calibration.id, with_noise=with_noise)


def build_record(session: Session, calibration, *, principal=None, with_noise: bool = False) -> ExportRecord:
    """An :class:`ExportRecord` of ``calibration`` (a view, a ``CalibrationPublic`` or a row)."""
    return export_record(_view(session, calibration, with_noise), principal=principal, with_noise=with_noise)


def export(session: Session, calibration, fmt: str, principal=None) -> tuple[bytes, str, str]:
    """(content, media type, file name); signed where the format allows; audited with the file's SHA-256.

    ``calibration``: its read model (:class:`~imulab.app.records.readmodel.CalibrationView`), or
    anything with its ``id``.
    """
    f = get_format(fmt)
    # A format that cannot carry the kind (thermal in a C header) is refused by render_record.
    principal = principal if principal is not None else session.info.get("principal")
    rec = build_record(session, calibration, principal=principal, with_noise=f.name == "kalibr")
    signer = signer_or_503(session) if f.signature != "none" else None
    content, media_type, filename = render_record(f.name, rec, signer)
    if principal is not None:
        audit(session, principal, "calibration.export", "calibration", rec.id, unit_serial=rec.unit,
              inputs_sha256=rec.inputs_sha256,
              detail={"format": f.name, "file": filename, "sha256": hashlib.sha256(content).hexdigest(),
                      "bytes": len(content), "key_id": signer.key_id if signer else None, "status": rec.status,
                      "revision": rec.revision, "kind": rec.kind})
    session.commit()
    return content, media_type, filename

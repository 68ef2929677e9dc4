"""Export use cases: build the record, sign the file, write the audit entry."""

from __future__ import annotations

import hashlib

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..audit.repository import record as audit
from ..db import utcnow
from ..errors import NotFound
from . import signing
from .formats import ExportRecord, get_format, render_record


def signer_or_503(session: Session) -> signing.Signer:
    """The workbench key, or :class:`~imulab.app.exports.signing.SigningKeyUnavailable` (503 saying how to
    unlock it)."""
    return signing.get_signer(session)


def latest_noise(session: Session, unit_id: int) -> dict | None:
    """The unit's most recent finished noise analysis, as a plain dict (None when there is none)."""
    from ..analyses.models import NoiseAnalysis

    row = session.scalar(sa.select(NoiseAnalysis).where(NoiseAnalysis.unit_id == unit_id, NoiseAnalysis.status == "done")
                         .order_by(NoiseAnalysis.created_at.desc(), NoiseAnalysis.id.desc()).limit(1))
    if row is None:
        return None
    return {"id": row.id, "rate_hz": row.rate_hz, "n_samples": row.n_samples, "result": row.result,
            "created_at": row.created_at.isoformat()}


def build_record(session: Session, public, *, principal=None, with_noise: bool = False) -> ExportRecord:
    """An :class:`ExportRecord` from a :class:`CalibrationPublic` (with its verdict and approval)."""
    from ..units.models import Unit

    unit = session.scalar(sa.select(Unit).where(Unit.serial == public.unit))
    if unit is None:  # pragma: no cover - a stored calibration always has its unit
        raise NotFound(f"unit {public.unit!r}")
    extra = public.model_extra or {}
    thermal = None
    if public.kind == "thermal":  # no static model; the polynomials travel in ``thermal``
        thermal = {k: extra.get(k) for k in ("reference_c", "range_c", "order", "accel", "gyro")}
        eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        bias, matrix, scale, mis = [0.0] * 3, eye, [1.0] * 3, eye
    else:
        bias, matrix, scale, mis = public.bias, public.matrix, public.scale, public.misalignment
    return ExportRecord(
        id=public.id, unit=public.unit, unit_model=unit.model, kind=public.kind, revision=public.revision,
        status=public.status, method=public.method, bias=list(bias), matrix=[list(r) for r in matrix],
        scale=list(scale), misalignment=[list(r) for r in mis], uncertainty=public.uncertainty, thermal=thermal,
        conditions=public.conditions, checks=public.checks, created_by=public.created_by,
        created_at=public.created_at, inputs_sha256=public.inputs_sha256,
        captures=[c.model_dump() for c in public.captures],
        g_sensitivity=extra.get("g_sensitivity"), verdict=extra.get("verdict"), approval=extra.get("approval"),
        noise=latest_noise(session, unit.id) if with_noise else None,
        exported_at=utcnow().replace(microsecond=0), exported_by=getattr(principal, "name", None),
    )


def export(session: Session, public, fmt: str, principal=None) -> tuple[bytes, str, str]:
    """(content, media type, file name); signed where the format allows; audited with the file's SHA-256."""
    f = get_format(fmt)
    # A format that cannot carry the kind (thermal in a C header) is refused by render_record.
    principal = principal if principal is not None else session.info.get("principal")
    rec = build_record(session, public, principal=principal, with_noise=f.name == "kalibr")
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

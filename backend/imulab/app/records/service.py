"""Records: approval and immutability, limits and verdicts, history, fleet statistics.

Life of a calibration (one revision per unit and kind)::

    draft --approve (supervisor/admin)--> approved --(a newer revision is approved)--> superseded

Drafts may be annotated (temperature, equipment, procedure); approved and
superseded records never change (409 here, and database triggers refuse the
raw SQL, migration 0003). Every action is written to the audit log in the
same transaction as the change.

The verdict is :mod:`.verdict`'s; every answer about a calibration is rendered
from its read model (:mod:`.readmodel`), loaded in a fixed number of statements.
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
from sqlalchemy.orm import Session

from ..audit.repository import record
from ..calibrations.models import Calibration
from ..captures.repository import for_calibration
from ..db import utcnow
from ..errors import Conflict, NotFound
from ..signing.service import signer_or_503
from ..lab.service import branding, check_four_eyes
from ..units import repository as units_repo
from ..units.models import Unit
from ..units.service import get as get_unit
from ..users.repository import get_user_by_id
from . import readmodel, repository, signature
from .readmodel import LOCKED
from .schemas import (ApproveRequest, CalibrationAnnotate, ControlLimits, FleetStats, HistoryEntry, KindHistory,
                      KindLimits, LimitsPublic, LimitsSet, ModelSummary, Series, UnitHistory, UnitPoint, UnitTrend)
from .verdict import AXES

D2_MOVING_RANGE = 1.128  # E[|x_i - x_{i-1}|] / sigma for normal data (n = 2), Montgomery, SQC, table VI


def live_verdict(session: Session, cal: Calibration, unit: Unit) -> dict:
    """The verdict of draft ``cal`` against its model's limits as they stand now (:mod:`.verdict`)."""
    return readmodel.view_of(session, cal, unit).verdict


# --------------------------------------------------------------------------- approval, annotation
def _locked_message(cal: Calibration, doing: str) -> str:
    when = f" by {cal.approved_by} at {cal.approved_at.isoformat()}" if cal.approved_by and cal.approved_at else ""
    return (f"calibration {cal.id} (revision {cal.revision}) is {cal.status}{when}; approved records are immutable, "
            f"so it cannot be {doing}; record a new calibration (a new revision) instead")


def _get(session: Session, calibration_id: int, *, for_update: bool = False) -> tuple[Calibration, Unit]:
    cal = repository.get_calibration(session, calibration_id, for_update=for_update)
    if cal is None:
        raise NotFound(f"calibration {calibration_id}")
    return cal, session.get(Unit, cal.unit_id)


def _public(session: Session, cal: Calibration, unit: Unit):
    return readmodel.to_public(session, cal, unit)


def approve(session: Session, calibration_id: int, body: ApproveRequest | None, principal):
    body = body or ApproveRequest()
    cal, unit = _get(session, calibration_id)
    # Lock the unit, then the calibration (the order calibration creation locks in): approvals
    # of one unit are serialised on PostgreSQL.
    units_repo.get_by_serial(session, unit.serial, for_update=True)
    cal = repository.get_calibration(session, calibration_id, for_update=True)
    session.refresh(cal)
    if cal.status != "draft":
        raise Conflict(_locked_message(cal, "approved again"))
    check_four_eyes(session, cal, principal)  # the lab's approval policy (four-eyes by default)
    current = repository.approved_of(session, cal.unit_id, cal.kind)
    newer = [c for c in current if c.revision > cal.revision]
    if newer:
        raise Conflict(f"revision {newer[0].revision} (calibration {newer[0].id}) of unit {unit.serial} {cal.kind} is "
                       f"approved already and is newer than revision {cal.revision}; approving an older revision "
                       "would put it back in force; record a new calibration instead")
    verdict = live_verdict(session, cal, unit)
    if not verdict["passed"] and not body.override_reason:
        raise Conflict(f"calibration {cal.id} fails its verdict: {'; '.join(verdict['reasons'])}. A supervisor may "
                       "still approve it, giving the reason why it may ship "
                       "({\"override_reason\": \"why it may ship\"})")
    signer = signer_or_503(session)  # before any change: a locked key stores nothing
    t = utcnow()
    superseded = [c for c in current if c.revision < cal.revision]
    for old in superseded:
        old.status = "superseded"
        record(session, principal, "calibration.supersede", "calibration", old.id, unit_serial=unit.serial,
               inputs_sha256=old.inputs_sha256, detail={"revision": old.revision, "kind": old.kind,
                                                        "superseded_by": cal.id})
    session.flush()
    display = None
    if getattr(principal, "user_id", None) is not None:
        u = get_user_by_id(session, principal.user_id)
        display = (u.display_name or None) if u else None
    limits_row = repository.get_limits(session, unit.model)
    # The approval row first, signed over the numbers as they will stand: the database lets a draft
    # become approved only beside a signed approval row of the same approver and time (migration 0006).
    fields = dict(calibration_id=cal.id, approved_by=principal.name, display_name=display, role=principal.role,
                  token_id=principal.token_id, user_id=getattr(principal, "user_id", None), approved_at=t,
                  verdict=verdict, limits=(limits_row.limits if limits_row else None), comment=body.comment,
                  override_reason=body.override_reason if not verdict["passed"] else None,
                  supersedes_id=superseded[0].id if superseded else None, key_id=signer.key_id, signed_at=t)
    as_approved = {k: getattr(cal, k) for k in signature.CALIBRATION_FIELDS} | {"approved_by": principal.name,
                                                                                 "approved_at": t}
    sig = signature.sign(signer, as_approved, for_calibration(session, cal.id), fields)
    repository.add_approval(session, **fields, signature=sig)
    cal.status = "approved"
    cal.approved_by = principal.name
    cal.approved_at = t
    session.flush()
    record(session, principal, "calibration.approve", "calibration", cal.id, unit_serial=unit.serial,
           inputs_sha256=cal.inputs_sha256,
           detail={"revision": cal.revision, "kind": cal.kind, "verdict_passed": verdict["passed"],
                   "reasons": verdict["reasons"], "override_reason": body.override_reason if not verdict["passed"]
                   else None, "comment": body.comment, "superseded": [c.id for c in superseded]})
    session.commit()
    return _public(session, cal, unit)


ANNOTATION_KEYS = ("temperature_c", "equipment", "procedure", "location", "notes")


def annotate(session: Session, calibration_id: int, body: CalibrationAnnotate, principal):
    cal, unit = _get(session, calibration_id, for_update=True)
    if cal.status != "draft":
        raise Conflict(_locked_message(cal, "changed"))
    sent = {k: getattr(body, k) for k in body.model_fields_set if k in ANNOTATION_KEYS}
    before = {k: (cal.conditions or {}).get(k) for k in sent}
    conditions = dict(cal.conditions or {})
    for k, v in sent.items():
        if v is None:
            conditions.pop(k, None)
        else:
            conditions[k] = v
    cal.conditions = conditions  # a new dict, so the JSON column is written
    record(session, principal, "calibration.annotate", "calibration", cal.id, unit_serial=unit.serial,
           inputs_sha256=cal.inputs_sha256, detail={"before": before, "after": sent})
    session.commit()
    return _public(session, cal, unit)


# --------------------------------------------------------------------------- limits
def _limits_public(model: str, row) -> LimitsPublic:
    if row is None:
        return LimitsPublic(model=model)
    lim = row.limits or {}
    return LimitsPublic(model=model, accel=KindLimits(**lim["accel"]) if lim.get("accel") else None,
                        gyro=KindLimits(**lim["gyro"]) if lim.get("gyro") else None, updated_by=row.updated_by,
                        updated_at=row.updated_at)


def get_limits(session: Session, model: str) -> LimitsPublic:
    return _limits_public(model, repository.get_limits(session, model))


def set_limits(session: Session, model: str, body: LimitsSet, principal) -> LimitsPublic:
    doc = {k: v.model_dump(exclude_none=True) for k in ("accel", "gyro") if (v := getattr(body, k)) is not None}
    doc = {k: v for k, v in doc.items() if v}
    row = repository.get_limits(session, model, for_update=True)
    before = row.limits if row is not None else None
    t = utcnow()
    if row is None:
        row = repository.add_limits(session, model=model, limits=doc, updated_by=principal.name, updated_at=t)
    else:
        row.limits, row.updated_by, row.updated_at = doc, principal.name, t
    record(session, principal, "limits.set", "model", model, detail={"before": before, "after": doc,
                                                                      "units_of_model": repository.count_units(session,
                                                                                                              model)})
    session.commit()
    return _limits_public(model, row)


def list_models(session: Session) -> list[ModelSummary]:
    lim = repository.all_limits(session)
    out = [ModelSummary(model=m, units=u, calibrations=c, limits=_limits_public(m, lim.get(m)) if m in lim else None)
           for m, u, c in repository.model_summaries(session)]
    known = {s.model for s in out}
    out += [ModelSummary(model=m, units=0, calibrations=0, limits=_limits_public(m, r)) for m, r in lim.items()
            if m not in known]
    return out


# --------------------------------------------------------------------------- history
def history(session: Session, serial: str) -> UnitHistory:
    unit = get_unit(session, serial)
    kinds: dict[str, KindHistory] = {}
    for view in readmodel.load_many(session, repository.for_unit_kind(session, unit.id), units=[unit]):
        cal = view.cal
        h = kinds.setdefault(cal.kind, KindHistory(revisions=[]))
        passed = view.verdict.get("passed", True)
        h.revisions.append(HistoryEntry(id=cal.id, revision=cal.revision, status=cal.status, method=cal.method,
                                        created_by=cal.created_by, created_at=cal.created_at,
                                        approved_by=cal.approved_by, approved_at=cal.approved_at, passed=passed,
                                        inputs_sha256=cal.inputs_sha256,
                                        superseded_by=view.superseded_by if cal.status == "superseded" else None))
        if cal.status == "approved":
            h.current = cal.id
    return UnitHistory(unit=unit.serial, model=unit.model, kinds=kinds)


# --------------------------------------------------------------------------- fleet
PARAM_UNITS = {"accel": {"bias": "m/s^2", "scale": "1", "misalignment": "rad"},
               "gyro": {"bias": "rad/s", "scale": "1", "misalignment": "rad"}}


def parameter_values(cal: Calibration) -> dict[str, float]:
    """Flat named components: bias.x.., scale.x.., misalignment.xy (row x, column y) ..."""
    p = cal.parameters
    out = {f"bias.{a}": float(v) for a, v in zip(AXES, p["bias"])}
    out.update({f"scale.{a}": float(v) for a, v in zip(AXES, p["scale"])})
    m = p["misalignment"]
    out.update({f"misalignment.{AXES[i]}{AXES[j]}": float(m[i][j]) for i in range(3) for j in range(3) if i != j})
    return out


def _series(name: str, unit: str, values: list[float]) -> Series:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return Series(name=name, unit=unit, n=0, mean=None, std=None, min=None, max=None)
    mean = float(a.mean())
    std = float(a.std(ddof=1)) if a.size > 1 else None
    return Series(name=name, unit=unit, n=int(a.size), mean=mean, std=std, min=float(a.min()), max=float(a.max()),
                  lcl=mean - 3 * std if std is not None else None, ucl=mean + 3 * std if std is not None else None)


def individuals_chart(ids: list[int], values: list[float]) -> ControlLimits | None:
    """Shewhart individuals chart: center = mean, sigma = mean moving range / d2 (d2 = 1.128).

    Needs at least 3 points (2 moving ranges). A unit's drift across
    recalibrations shows as points beyond center +- 3 sigma or a run on one side.
    """
    if len(values) < 3:
        return None
    x = np.asarray(values, dtype=float)
    mr = np.abs(np.diff(x))
    sigma = float(mr.mean() / D2_MOVING_RANGE)
    center = float(x.mean())
    lcl, ucl = center - 3 * sigma, center + 3 * sigma
    out = [i for i, v in zip(ids, x) if v < lcl or v > ucl] if sigma > 0 else []
    return ControlLimits(center=center, sigma=sigma, lcl=lcl, ucl=ucl, out_of_control=out)


def fleet(session: Session, model: str, kind: str, basis: str) -> FleetStats:
    if repository.count_units(session, model) == 0:
        raise NotFound(f"model {model!r} (no unit of that model is registered)")
    statuses = LOCKED if basis == "approved" else None
    rows = repository.fleet_calibrations(session, model, kind, statuses)
    units = {"bias": PARAM_UNITS[kind]["bias"], "scale": "1", "misalignment": "rad"}
    names: list[str] = []
    per_unit: dict[str, list[Calibration]] = {}
    for serial, cal in rows:
        if cal.conditions.get("units") == "counts":
            continue  # counts are not comparable across units
        per_unit.setdefault(serial, []).append(cal)
    latest, trends = [], []
    for serial, cals in per_unit.items():
        pick = [c for c in cals if c.status == "approved"] if basis == "approved" else cals
        if pick:
            c = pick[-1]
            vals = parameter_values(c)
            names = names or list(vals)
            latest.append({"serial": serial, "calibration_id": c.id, "revision": c.revision, "status": c.status,
                           "created_at": c.created_at.isoformat(), "values": vals})
        points = [UnitPoint(calibration_id=c.id, revision=c.revision, status=c.status, created_at=c.created_at,
                            approved_at=c.approved_at, values=parameter_values(c)) for c in cals]
        names = names or (list(points[0].values) if points else [])
        control = {}
        for name in names:
            ch = individuals_chart([p.calibration_id for p in points], [p.values[name] for p in points])
            if ch is not None:
                control[name] = ch
        trends.append(UnitTrend(serial=serial, points=points, control=control))
    if not names:
        names = [f"bias.{a}" for a in AXES] + [f"scale.{a}" for a in AXES] + \
                [f"misalignment.{AXES[i]}{AXES[j]}" for i in range(3) for j in range(3) if i != j]
    unit_of = {n: units[n.split(".")[0]] for n in names}
    spread = [_series(n, unit_of[n], [row["values"][n] for row in latest]) for n in names]
    lim_row = repository.get_limits(session, model)
    lim_doc = (lim_row.limits or {}).get(kind) if lim_row else None
    return FleetStats(model=model, kind=kind, basis=basis, parameters=names, units=unit_of, latest=latest,
                      spread=spread, trends=trends, limits=KindLimits(**lim_doc) if lim_doc else None)


# --------------------------------------------------------------------------- certificate
def certificate_context(session: Session, calibration_id: int, principal) -> dict:
    """Everything the certificate prints: the calibration's read model rendered once, the key, the issue."""
    view = readmodel.load(session, calibration_id)
    signer = signer_or_503(session)
    return {"cal": view.public(), "unit": view.unit, "view": view, "key_id": signer.key_id,
            "issued_at": utcnow().replace(microsecond=0), "issued_by": principal.name, "lab": branding(session)}


def audit_certificate(session: Session, public, principal, fmt: str, sha256: str) -> None:
    record(session, principal, "calibration.certificate", "calibration", public.id, unit_serial=public.unit,
           inputs_sha256=public.inputs_sha256, detail={"format": fmt, "sha256": sha256, "status": public.status,
                                                       "revision": public.revision})
    session.commit()


def now() -> datetime:
    return utcnow()

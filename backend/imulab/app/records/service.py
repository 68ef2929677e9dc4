"""Records: approval and immutability, limits and verdicts, history, fleet statistics.

Life of a calibration (one revision per unit and kind)::

    draft --approve (supervisor/admin)--> approved --(a newer revision is approved)--> superseded

Drafts may be annotated (temperature, equipment, procedure); approved and
superseded records never change (409 here, and database triggers refuse the
raw SQL, migration 0003). Every action is written to the audit log in the
same transaction as the change.

Verdict
    ``{passed, reasons, warnings, limits, basis}``: failed error checks and
    every parameter outside its model's limit are reasons (with the value,
    the limit and their units); a warning check, a parameter within 2 sigma of
    its limit, or a limit that could not be assessed are warnings. The
    verdict of an approved record is the one frozen at approval.
"""

from __future__ import annotations

from datetime import datetime

import numpy as np
from sqlalchemy.orm import Session

from ..audit.repository import record
from ..calibrations.models import Calibration
from ..db import utcnow
from ..errors import Conflict, NotFound
from ..units.models import Unit
from . import repository
from .schemas import (ApproveRequest, CalibrationAnnotate, ControlLimits, FleetStats, HistoryEntry, KindHistory,
                      KindLimits, LimitsPublic, LimitsSet, ModelSummary, Series, UnitHistory, UnitPoint, UnitTrend)

AXES = "xyz"
LOCKED = ("approved", "superseded")
#: A parameter this many sigma from its limit gets a warning (about 95 % two-sided).
GUARD_SIGMA = 2.0
D2_MOVING_RANGE = 1.128  # E[|x_i - x_{i-1}|] / sigma for normal data (n = 2), Montgomery, SQC, table VI


# --------------------------------------------------------------------------- verdict
def _si_unit(kind: str) -> str:
    return "m/s^2" if kind == "accel" else "rad/s"


def _bias_friendly(kind: str, v: float) -> str:
    return f"{v / 9.80665e-3:.3g} mg" if kind == "accel" else f"{np.degrees(v) * 3600:.3g} deg/h"


def _noise_from(kind: str, cal: Calibration, noise: dict | None) -> tuple[float | None, str]:
    """The white-noise density to hold against ``noise_max``, and where it came from."""
    if noise and noise.get("result"):
        group = (noise["result"] or {}).get(kind) or {}
        from ..exports.formats import worst_axis

        v = worst_axis(group.get("vrw" if kind == "accel" else "arw"))
        if v is not None:
            return v, f"noise analysis {noise.get('id')}"
    faces = (cal.details or {}).get("faces") if kind == "accel" else None
    rate = (cal.conditions or {}).get("rate_hz")
    if faces and rate and (cal.conditions or {}).get("units") != "counts":
        stds = [np.asarray(f.get("std"), dtype=float) for f in faces.values() if f.get("std") is not None]
        if stds:
            # White noise of density N sampled at fs has per-sample sigma N sqrt(fs) (sim.py, docs/formats.md §3).
            return float(np.max(np.median(np.vstack(stds), axis=0)) / np.sqrt(rate)), \
                "the calibration's static captures (median per-face std / sqrt(rate))"
    return None, ""


def evaluate(cal: Calibration, unit_model: str, limits_row, noise: dict | None = None) -> dict:
    """The verdict of ``cal`` against the checks and its model's limits (a JSON-ready dict)."""
    reasons: list[str] = []
    warnings: list[str] = []
    for c in cal.checks or []:
        if c.get("passed", True):
            continue
        where = f" ({c['subject']})" if c.get("subject") else ""
        text = f"check {c.get('name')}{where}: {c.get('detail', 'failed')}"
        (warnings if c.get("severity") == "warning" else reasons).append(text)
    kind = cal.kind
    lim_doc = (limits_row.limits or {}).get(kind) if limits_row is not None else None
    lim = KindLimits(**lim_doc) if lim_doc else None
    unit = _si_unit(kind)
    p = cal.parameters
    u = cal.uncertainty or {}
    counts = (cal.conditions or {}).get("units") == "counts"
    if lim is not None and counts:
        warnings.append("limits not applied: this calibration maps raw counts, the limits are in SI units")
        lim = None
    if lim is not None:
        bias = np.asarray(p["bias"], dtype=float)
        sb = np.asarray(u.get("bias", np.zeros(3)), dtype=float)
        if lim.bias_max is not None:
            for i, a in enumerate(AXES):
                if abs(bias[i]) > lim.bias_max:
                    reasons.append(f"bias {a} = {bias[i]:+.4g} {unit} ({_bias_friendly(kind, bias[i])}) exceeds the "
                                   f"limit +-{lim.bias_max:.4g} {unit} ({_bias_friendly(kind, lim.bias_max)})")
                elif abs(bias[i]) + GUARD_SIGMA * sb[i] > lim.bias_max:
                    warnings.append(f"bias {a} = {bias[i]:+.4g} {unit} is within {GUARD_SIGMA:g} sigma "
                                    f"({sb[i]:.2g} {unit}) of its limit {lim.bias_max:.4g} {unit}")
        if lim.scale_error_max is not None:
            scale = np.asarray(p["scale"], dtype=float)
            ss = np.asarray(u.get("scale", np.zeros(3)), dtype=float)
            for i, a in enumerate(AXES):
                err = scale[i] - 1.0
                if abs(err) > lim.scale_error_max:
                    reasons.append(f"scale {a} = {scale[i]:.6f} ({err * 1e6:+.0f} ppm) is off by more than the limit "
                                   f"{lim.scale_error_max * 1e6:.0f} ppm")
                elif abs(err) + GUARD_SIGMA * ss[i] > lim.scale_error_max:
                    warnings.append(f"scale {a} error {err * 1e6:+.0f} ppm is within {GUARD_SIGMA:g} sigma of its "
                                    f"limit {lim.scale_error_max * 1e6:.0f} ppm")
        if lim.misalignment_max is not None:
            m = np.asarray(p["misalignment"], dtype=float)
            for i in range(3):
                for j in range(3):
                    if i != j and abs(m[i, j]) > lim.misalignment_max:
                        reasons.append(f"misalignment {AXES[i]}{AXES[j]} = {m[i, j]:+.3g} rad "
                                       f"({np.degrees(m[i, j]):+.3g} deg) exceeds the limit "
                                       f"{lim.misalignment_max:.3g} rad ({np.degrees(lim.misalignment_max):.3g} deg)")
        if lim.noise_max is not None:
            n, source = _noise_from(kind, cal, noise)
            nunit = "m/s^2/sqrt(Hz)" if kind == "accel" else "rad/s/sqrt(Hz)"
            if n is None:
                warnings.append(f"noise not assessed: no noise analysis of this unit (limit {lim.noise_max:.3g} "
                                f"{nunit}); run one to check it")
            elif n > lim.noise_max:
                reasons.append(f"white-noise density {n:.3g} {nunit} (from {source}) exceeds the limit "
                               f"{lim.noise_max:.3g} {nunit}")
    return {
        "passed": not reasons,
        "reasons": reasons,
        "warnings": warnings,
        "limits": ({"model": unit_model, "kind": kind, **lim.model_dump(),
                    "updated_at": limits_row.updated_at.isoformat(), "updated_by": limits_row.updated_by}
                   if lim is not None else None),
        "basis": "live",
    }


def _noise(session: Session, unit_id: int) -> dict | None:
    from ..exports.service import latest_noise

    return latest_noise(session, unit_id)


def live_verdict(session: Session, cal: Calibration, unit: Unit) -> dict:
    limits = repository.get_limits(session, unit.model)
    wants_noise = limits is not None and ((limits.limits or {}).get(cal.kind) or {}).get("noise_max") is not None
    return evaluate(cal, unit.model, limits, _noise(session, unit.id) if wants_noise else None)


def approval_public(session: Session, row, cal: Calibration) -> dict:
    return {"approved_by": row.approved_by, "display_name": row.display_name, "role": row.role,
            "approved_at": row.approved_at.isoformat(), "comment": row.comment, "override_reason": row.override_reason,
            "token_id": row.token_id, "user_id": row.user_id, "supersedes": row.supersedes_id,
            "key_id": row.key_id,
            "superseded_by": repository.superseded_by(session, cal.id)}


def decorate(session: Session, cal: Calibration, unit: Unit) -> dict:
    """Extra fields of every calibration response: ``verdict``, ``approval``, ``unit_model``."""
    approval = repository.approval_for(session, cal.id) if cal.status in LOCKED else None
    if approval is not None:
        verdict = {**approval.verdict, "basis": "at approval"}
        appr = approval_public(session, approval, cal)
    else:
        verdict, appr = live_verdict(session, cal, unit), None
    return {"verdict": verdict, "approval": appr, "unit_model": unit.model}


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
    from ..calibrations.service import to_public

    return to_public(session, cal, unit)


def approve(session: Session, calibration_id: int, body: ApproveRequest | None, principal):
    body = body or ApproveRequest()
    cal, unit = _get(session, calibration_id)
    # Lock the unit, then the calibration (the order calibration creation locks in): approvals
    # of one unit are serialised on PostgreSQL.
    from ..units import repository as units_repo

    units_repo.get_by_serial(session, unit.serial, for_update=True)
    cal = repository.get_calibration(session, calibration_id, for_update=True)
    session.refresh(cal)
    if cal.status != "draft":
        raise Conflict(_locked_message(cal, "approved again"))
    from ..lab.service import check_four_eyes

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
                       "still approve it with {\"override_reason\": \"why it may ship\"}")
    from ..captures.repository import for_calibration
    from ..exports.service import signer_or_503
    from . import signature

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
        from ..users.repository import get_user_by_id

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
    from ..units.service import get as get_unit

    unit = get_unit(session, serial)
    kinds: dict[str, KindHistory] = {}
    for cal in repository.for_unit_kind(session, unit.id):
        h = kinds.setdefault(cal.kind, KindHistory(revisions=[]))
        approval = repository.approval_for(session, cal.id) if cal.status in LOCKED else None
        passed = approval.verdict.get("passed", True) if approval else live_verdict(session, cal, unit)["passed"]
        h.revisions.append(HistoryEntry(id=cal.id, revision=cal.revision, status=cal.status, method=cal.method,
                                        created_by=cal.created_by, created_at=cal.created_at,
                                        approved_by=cal.approved_by, approved_at=cal.approved_at, passed=passed,
                                        inputs_sha256=cal.inputs_sha256,
                                        superseded_by=repository.superseded_by(session, cal.id)
                                        if cal.status == "superseded" else None))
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
    """Everything the certificate prints, and an audit entry of its issue (committed)."""
    from ..calibrations.service import get as get_cal

    cal, unit = get_cal(session, calibration_id)
    public = _public(session, cal, unit)
    from ..exports.service import signer_or_503

    signer = signer_or_503(session)
    from ..lab.service import branding

    return {"cal": public, "unit": unit, "key_id": signer.key_id, "issued_at": utcnow().replace(microsecond=0),
            "issued_by": principal.name, "lab": branding(session)}


def audit_certificate(session: Session, public, principal, fmt: str, sha256: str) -> None:
    record(session, principal, "calibration.certificate", "calibration", public.id, unit_serial=public.unit,
           inputs_sha256=public.inputs_sha256, detail={"format": fmt, "sha256": sha256, "status": public.status,
                                                       "revision": public.revision})
    session.commit()


def now() -> datetime:
    return utcnow()

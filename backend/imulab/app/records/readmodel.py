"""The read model of a calibration: the row and everything its answers print, loaded once.

A :class:`CalibrationView` holds the calibration row, its unit, its captures
(metadata only, never the sample blobs), its approval and the approval that
superseded it, its model's limits, the unit's latest noise analysis where the
verdict or an export needs it, and the verdict. The JSON answer
(:meth:`CalibrationView.public`, ``CalibrationPublic``), the certificate
(:mod:`.certificate`) and every export (:func:`imulab.app.exports.service.export_record`)
render from that one object and query nothing more.

:func:`load_many` costs a fixed number of statements whatever the number of
calibrations (one per table: units, captures, approvals, supersessions, limits,
noise analyses), so a list of 100 costs what a list of 10 does.

Dependency direction: this module reads the tables of ``calibrations``,
``captures``, ``units``, ``analyses`` and ``records``; ``records.service``,
``exports`` and the routers import it, it imports none of them (docs/architecture.md §2).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..analyses.models import NoiseAnalysis
from ..calibrations import repository as calibrations_repo
from ..calibrations.models import PARAMETER_KEYS, THERMAL_KEYS, Calibration
from ..calibrations.schemas import CalibrationPublic, CapturePublic
from ..captures.models import Capture
from ..errors import NotFound
from ..units.models import Unit
from .models import CalibrationApproval, ModelLimits
from .verdict import evaluate, wants_noise

#: Statuses whose verdict is the one frozen at approval.
LOCKED = ("approved", "superseded")
#: The capture columns an answer prints (the ``data`` blob is never loaded here).
CAPTURE_COLUMNS = (Capture.id, Capture.calibration_id, Capture.label, Capture.rate_hz, Capture.units,
                   Capture.n_samples, Capture.n_channels, Capture.sha256, Capture.status)


def noise_public(row: NoiseAnalysis | None) -> dict | None:
    """A finished noise analysis as the verdict and the Kalibr export read it (None when there is none)."""
    if row is None:
        return None
    return {"id": row.id, "rate_hz": row.rate_hz, "n_samples": row.n_samples, "result": row.result,
            "created_at": row.created_at.isoformat()}


@dataclass(frozen=True)
class CalibrationView:
    """One calibration with everything its JSON answer, certificate and exports print."""

    cal: Calibration
    unit: Unit
    captures: tuple[CapturePublic, ...]
    approval: CalibrationApproval | None
    superseded_by: int | None
    limits: ModelLimits | None
    noise: dict | None
    verdict: dict

    @property
    def id(self) -> int:
        return self.cal.id

    @property
    def passed(self) -> bool:
        """The checks' pass flag of ``CalibrationPublic.passed`` (warnings do not fail)."""
        return all(c.get("passed", True) or c.get("severity") == "warning" for c in self.cal.checks)

    def approval_public(self) -> dict | None:
        row = self.approval
        if row is None:
            return None
        return {"approved_by": row.approved_by, "display_name": row.display_name, "role": row.role,
                "approved_at": row.approved_at.isoformat(), "comment": row.comment,
                "override_reason": row.override_reason, "token_id": row.token_id, "user_id": row.user_id,
                "supersedes": row.supersedes_id, "key_id": row.key_id, "superseded_by": self.superseded_by}

    def public(self) -> CalibrationPublic:
        """The JSON answer of every calibration endpoint (docs/contract.md §2.2)."""
        cal = self.cal
        extra = {}
        # Gyro results carry their per-case table and cw/ccw pairs at the top level (docs/contract.md §2.2).
        for key in ("cases", "pairs"):
            if key in cal.details:
                extra[key] = cal.details[key]
        if "g_sensitivity" in cal.parameters:
            extra["g_sensitivity"] = cal.parameters["g_sensitivity"]
        extra.update(verdict=self.verdict, approval=self.approval_public(), unit_model=self.unit.model)
        keys = THERMAL_KEYS if cal.kind == "thermal" else PARAMETER_KEYS
        return CalibrationPublic(id=cal.id, unit=self.unit.serial, kind=cal.kind, revision=cal.revision,
                                 status=cal.status, method=cal.method, **{k: cal.parameters[k] for k in keys},
                                 uncertainty=cal.uncertainty, checks=cal.checks, conditions=cal.conditions,
                                 details={k: v for k, v in cal.details.items() if k not in extra},
                                 inputs_sha256=cal.inputs_sha256, captures=list(self.captures),
                                 created_by=cal.created_by, created_at=cal.created_at, approved_by=cal.approved_by,
                                 approved_at=cal.approved_at, passed=self.passed, **extra)


def _latest_noise(session: Session, unit_ids: set[int]) -> dict[int, dict]:
    """The most recent finished noise analysis of each unit (one statement)."""
    if not unit_ids:
        return {}
    rank = sa.func.row_number().over(partition_by=NoiseAnalysis.unit_id,
                                     order_by=(NoiseAnalysis.created_at.desc(), NoiseAnalysis.id.desc()))
    ranked = (sa.select(NoiseAnalysis.id, rank.label("rank"))
              .where(NoiseAnalysis.unit_id.in_(unit_ids), NoiseAnalysis.status == "done").subquery())
    rows = session.scalars(sa.select(NoiseAnalysis).join(ranked, ranked.c.id == NoiseAnalysis.id)
                           .where(ranked.c.rank == 1))
    return {r.unit_id: noise_public(r) for r in rows}


def load_many(session: Session, cals: Iterable[Calibration], *, units: Iterable[Unit] = (),
              with_noise: bool = False) -> list[CalibrationView]:
    """The views of ``cals``, in their order, in a fixed number of statements.

    ``units``: unit rows already at hand (the rest are loaded in one statement).
    ``with_noise``: load the latest noise analysis of every unit (the Kalibr
    export); otherwise only where a verdict holds it against ``noise_max``.
    """
    cals = list(cals)
    if not cals:
        return []
    ids = [c.id for c in cals]
    unit_of = {u.id: u for u in units}
    missing = {c.unit_id for c in cals} - set(unit_of)
    if missing:
        unit_of.update({u.id: u for u in session.scalars(sa.select(Unit).where(Unit.id.in_(missing)))})
    caps: dict[int, list[CapturePublic]] = {i: [] for i in ids}
    for r in session.execute(sa.select(*CAPTURE_COLUMNS).where(Capture.calibration_id.in_(ids))
                             .order_by(Capture.calibration_id, Capture.seq)):
        caps[r.calibration_id].append(CapturePublic(id=r.id, label=r.label, rate_hz=r.rate_hz, units=r.units,
                                                    n_samples=r.n_samples, n_channels=r.n_channels,
                                                    sha256=r.sha256, status=r.status))
    locked = [c.id for c in cals if c.status in LOCKED]
    approvals = ({a.calibration_id: a for a in session.scalars(
        sa.select(CalibrationApproval).where(CalibrationApproval.calibration_id.in_(locked)))} if locked else {})
    superseded_by = ({old: new for new, old in session.execute(
        sa.select(CalibrationApproval.calibration_id, CalibrationApproval.supersedes_id)
        .where(CalibrationApproval.supersedes_id.in_(ids)))} if approvals or any(
        c.status == "superseded" for c in cals) else {})
    models = {unit_of[c.unit_id].model for c in cals}
    limits = {r.model: r for r in session.scalars(sa.select(ModelLimits).where(ModelLimits.model.in_(models)))}
    needs = {c.unit_id for c in cals if with_noise or (c.id not in approvals
                                                        and wants_noise(c.kind, limits.get(unit_of[c.unit_id].model)))}
    noise = _latest_noise(session, needs)
    out = []
    for c in cals:
        unit = unit_of[c.unit_id]
        lim = limits.get(unit.model)
        approval = approvals.get(c.id)
        if approval is not None:
            verdict = {**approval.verdict, "basis": "at approval"}
        else:
            verdict = evaluate(c, unit.model, lim, noise.get(c.unit_id) if wants_noise(c.kind, lim) else None)
        out.append(CalibrationView(cal=c, unit=unit, captures=tuple(caps[c.id]), approval=approval,
                                   superseded_by=superseded_by.get(c.id), limits=lim, noise=noise.get(c.unit_id),
                                   verdict=verdict))
    return out


def view_of(session: Session, cal: Calibration, unit: Unit | None = None, *, with_noise: bool = False
            ) -> CalibrationView:
    """The view of a calibration row at hand."""
    return load_many(session, [cal], units=[unit] if unit is not None else (), with_noise=with_noise)[0]


def load(session: Session, calibration_id: int, *, with_noise: bool = False) -> CalibrationView:
    """The view of calibration ``calibration_id`` (404 when there is none)."""
    row = session.execute(sa.select(Calibration, Unit).join(Unit, Unit.id == Calibration.unit_id)
                          .where(Calibration.id == calibration_id)).first()
    if row is None:
        raise NotFound(f"calibration {calibration_id}")
    return view_of(session, row[0], row[1], with_noise=with_noise)


def for_unit(session: Session, unit: Unit) -> list[CalibrationView]:
    """A unit's calibrations, newest first."""
    return load_many(session, calibrations_repo.for_unit(session, unit.id), units=[unit])


def to_public(session: Session, cal: Calibration, unit: Unit | None = None) -> CalibrationPublic:
    """The JSON answer of one calibration row (:meth:`CalibrationView.public`)."""
    return view_of(session, cal, unit).public()

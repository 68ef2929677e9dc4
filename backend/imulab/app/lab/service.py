"""Lab settings, the four-eyes approval rule, certificate branding and recalibration due dates."""

from __future__ import annotations

import base64
import binascii
from datetime import datetime, timedelta

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..audit.repository import record
from ..calibrations.models import Calibration
from ..config import get_settings
from ..db import utcnow
from ..errors import FieldError, Forbidden
from ..procedures.models import Procedure, ProcedureEvent
from ..units.models import Unit
from .models import LabSettings
from .schemas import DueCalibration, DueUnit, LabPublic, LabUpdate

#: Recalibration interval while the lab has set none: a yearly calibration, the usual interval.
DEFAULT_RECALIBRATION_DAYS = 365
#: "Due" this many days before the due date (the overdue list's look-ahead).
DUE_SOON_DAYS = 30
LOGO_MAX_BYTES = 256 * 1024
#: Image type from the file's own signature, never from what the sender claims.
LOGO_SIGNATURES = {b"\x89PNG\r\n\x1a\n": "image/png", b"\xff\xd8\xff": "image/jpeg"}
ROW_ID = 1


def get_row(session: Session) -> LabSettings | None:
    return session.get(LabSettings, ROW_ID)


def _env_four_eyes() -> bool:
    """The four-eyes default while no admin has set it (``IMULAB_APPROVAL_FOUR_EYES``, on unless 0)."""
    return get_settings().approval_four_eyes


def four_eyes_required(session: Session) -> bool:
    row = get_row(session)
    return row.four_eyes if row is not None and row.four_eyes is not None else _env_four_eyes()


def public(session: Session) -> LabPublic:
    row = get_row(session)
    if row is None:
        return LabPublic(four_eyes=_env_four_eyes(), four_eyes_source="default",
                         recalibration_days=DEFAULT_RECALIBRATION_DAYS)
    return LabPublic(lab_name=row.lab_name, accreditation=row.accreditation, signatory=row.signatory,
                     address=row.address, has_logo=row.logo is not None, logo_type=row.logo_type,
                     four_eyes=four_eyes_required(session),
                     four_eyes_source="setting" if row.four_eyes is not None else "default",
                     recalibration_days=row.recalibration_days or DEFAULT_RECALIBRATION_DAYS,
                     model_recalibration_days=row.model_recalibration_days or {}, updated_by=row.updated_by,
                     updated_at=row.updated_at)


def _row_for_update(session: Session, principal) -> LabSettings:
    row = get_row(session)
    if row is None:
        row = LabSettings(id=ROW_ID)
        session.add(row)
    row.updated_by = principal.name
    row.updated_at = utcnow()
    return row


def update(session: Session, body: LabUpdate, principal) -> LabPublic:
    changed = {k: getattr(body, k) for k in body.model_fields_set}
    row = _row_for_update(session, principal)
    for key, value in changed.items():
        setattr(row, key, value)
    session.flush()
    record(session, principal, "lab.settings", "lab", ROW_ID, detail={"changed": changed})
    session.commit()
    return public(session)


def decode_logo(image: str) -> tuple[bytes, str]:
    """The bytes and type of a ``data:image/...;base64,`` URL; a 422 naming ``image`` otherwise."""
    def bad(msg: str):
        return FieldError("image", msg, type="value_error")

    head, sep, data = image.partition(",")
    if not sep or not head.startswith("data:") or not head.endswith(";base64"):
        raise bad("send the logo as a data URL (data:image/png;base64,...)")
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise bad("the logo's base64 text is damaged; choose the file again") from None
    if len(raw) > LOGO_MAX_BYTES:
        raise bad(f"the logo is {len(raw) // 1024} KiB; at most {LOGO_MAX_BYTES // 1024} KiB (a smaller PNG or JPEG)")
    kind = next((t for sig, t in LOGO_SIGNATURES.items() if raw.startswith(sig)), None)
    if kind is None:
        raise bad("the logo must be a PNG or JPEG image")
    return raw, kind


def set_logo(session: Session, image: str | None, principal) -> LabPublic:
    raw, kind = decode_logo(image) if image is not None else (None, None)
    row = _row_for_update(session, principal)
    row.logo, row.logo_type = raw, kind
    session.flush()
    record(session, principal, "lab.logo", "lab", ROW_ID,
           detail={"type": kind, "bytes": len(raw) if raw else 0})
    session.commit()
    return public(session)


def branding(session: Session) -> dict:
    """What a certificate prints of the lab (plain values; the certificate escapes them)."""
    row = get_row(session)
    if row is None:
        return {}
    logo = (f"data:{row.logo_type};base64,{base64.b64encode(row.logo).decode('ascii')}"
            if row.logo is not None and row.logo_type in LOGO_SIGNATURES.values() else None)
    return {"lab_name": row.lab_name, "accreditation": row.accreditation, "signatory": row.signatory,
            "address": row.address, "logo_data_uri": logo}


# --------------------------------------------------------------------------- four eyes
def people_behind(session: Session, cal) -> set[str]:
    """Who recorded ``cal``: its creator, and everyone who acted in the procedure that produced it."""
    names = {cal.created_by}
    procs = session.execute(sa.select(Procedure.id, Procedure.created_by, Procedure.operator)
                            .where(Procedure.calibration_id == cal.id)).all()
    for pid, created_by, operator in procs:
        names |= {created_by, operator}
        names |= set(session.scalars(sa.select(ProcedureEvent.actor).where(ProcedureEvent.procedure_id == pid)))
    return names


def check_four_eyes(session: Session, cal, principal) -> None:
    """403 when the lab asks for four eyes and ``principal`` recorded ``cal`` or ran its procedure."""
    if not four_eyes_required(session) or principal.name not in people_behind(session, cal):
        return
    raise Forbidden((
        f"Another person must approve this calibration: {principal.name} recorded it or ran its procedure, and "
        "this lab requires a second person's approval (four-eyes rule). Ask another supervisor; an admin can change "
        "the rule in the lab settings."))


# --------------------------------------------------------------------------- due dates
def interval_days(row: LabSettings | None, model: str) -> int:
    if row is None:
        return DEFAULT_RECALIBRATION_DAYS
    return (row.model_recalibration_days or {}).get(model) or row.recalibration_days or DEFAULT_RECALIBRATION_DAYS


def _state(days_left: int) -> str:
    return "overdue" if days_left < 0 else ("due" if days_left <= DUE_SOON_DAYS else "ok")


RANK = {"ok": 0, "due": 1, "never": 2, "overdue": 3}


def due_units(session: Session, *, within_days: int | None = DUE_SOON_DAYS, now: datetime | None = None) -> list[DueUnit]:
    """Every unit with the due date of each approved calibration (calibration date + the model's interval).

    One query for all units. ``within_days`` keeps the units due within that many days, overdue, or
    never approved; None keeps all. Most urgent first.
    """
    now = now or utcnow()
    row = get_row(session)
    rows = session.execute(
        sa.select(Unit.serial, Unit.model, Calibration.kind, Calibration.id, Calibration.created_at)
        .outerjoin(Calibration, sa.and_(Calibration.unit_id == Unit.id, Calibration.status == "approved"))
        .order_by(Unit.serial, Calibration.kind)).all()
    units: dict[str, DueUnit] = {}
    for serial, model, kind, cal_id, created_at in rows:
        u = units.get(serial)
        if u is None:
            u = units[serial] = DueUnit(serial=serial, model=model, interval_days=interval_days(row, model),
                                        state="never", calibrations=[])
        if cal_id is None:
            continue
        due_at = created_at + timedelta(days=u.interval_days)
        days_left = (due_at - now).days  # floor: negative once the due time has passed
        u.calibrations.append(DueCalibration(kind=kind, calibration_id=cal_id, calibrated_at=created_at,
                                             due_at=due_at, days_left=days_left, state=_state(days_left)))
    out = []
    for u in units.values():
        if u.calibrations:
            first = min(u.calibrations, key=lambda c: c.due_at)
            u.due_at, u.days_left = first.due_at, first.days_left
            u.state = max((c.state for c in u.calibrations), key=RANK.get)
        if within_days is None or u.state in ("never", "overdue") or (u.days_left is not None
                                                                      and u.days_left <= within_days):
            out.append(u)
    out.sort(key=lambda u: (-RANK[u.state], u.days_left if u.days_left is not None else 0, u.serial))
    return out

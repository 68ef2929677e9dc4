"""Where a verified export stands in the records: current, draft or superseded.

An intact signature says the bytes are what this workbench wrote; it does not say
the numbers may go into a vehicle. That needs the revision to be approved and
still the one in force. The calibration of a file is found from the signed
document itself (JSON, YAML: its ``id``) or, for the text and binary formats,
from the export's audit entry, which records the SHA-256 of every file the
workbench handed out.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..audit.models import AuditEvent
from ..calibrations.models import Calibration
from ..units.models import Unit

#: The verdicts, in the words the CLI and the Verify page print.
CURRENT, DRAFT, SUPERSEDED, UNKNOWN = "current", "draft", "superseded", "unknown"


@dataclass(frozen=True)
class Standing:
    """The record behind a file: its calibration, revision, status and verdict."""

    verdict: str
    calibration_id: int | None = None
    revision: int | None = None
    status: str | None = None
    unit: str | None = None
    kind: str | None = None
    #: The approved revision of the same unit and kind that is in force (for a superseded file).
    in_force_id: int | None = None
    in_force_revision: int | None = None

    @property
    def usable(self) -> bool:
        return self.verdict == CURRENT

    def message(self) -> str:
        what = f"{self.unit} {self.kind} calibration #{self.calibration_id} revision {self.revision}"
        if self.verdict == CURRENT:
            return f"{what} is approved and in force"
        if self.verdict == DRAFT:
            return f"{what} is a DRAFT: not approved; do not load it into a vehicle"
        if self.verdict == SUPERSEDED:
            if self.in_force_id is None:
                return f"{what} is SUPERSEDED by a newer approved revision; use that one"
            return (f"{what} is SUPERSEDED: revision {self.in_force_revision} (calibration #{self.in_force_id}) "
                    "is approved and in force; use that one")
        return "the workbench has no record of this file (exported from another database?)"

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "calibration_id": self.calibration_id, "revision": self.revision,
                "status": self.status, "unit": self.unit, "kind": self.kind, "in_force_id": self.in_force_id,
                "in_force_revision": self.in_force_revision, "message": self.message()}


def _calibration_id(session: Session, data: bytes, document: dict | None) -> int | None:
    if isinstance(document, dict) and isinstance(document.get("id"), int) and not isinstance(document["id"], bool):
        return document["id"]
    digest = hashlib.sha256(data).hexdigest()
    q = (sa.select(AuditEvent.entity_id)
         .where(AuditEvent.action == "calibration.export", AuditEvent.detail["sha256"].as_string() == digest)
         .order_by(AuditEvent.id.desc()).limit(1))
    found = session.scalar(q)
    return int(found) if found is not None and str(found).isdigit() else None


def standing(session: Session, data: bytes, document: dict | None = None) -> Standing:
    """The standing of the (already verified) file ``data``."""
    cid = _calibration_id(session, data, document)
    cal = session.get(Calibration, cid) if cid is not None and 0 < cid < 2**63 else None
    if cal is None:
        return Standing(UNKNOWN, calibration_id=cid)
    unit = session.get(Unit, cal.unit_id)
    verdict = {"approved": CURRENT, "superseded": SUPERSEDED}.get(cal.status, DRAFT)
    in_force = None
    if verdict == SUPERSEDED:
        in_force = session.scalars(sa.select(Calibration).where(
            Calibration.unit_id == cal.unit_id, Calibration.kind == cal.kind, Calibration.status == "approved")
            .order_by(Calibration.revision.desc()).limit(1)).first()
    return Standing(verdict, calibration_id=cal.id, revision=cal.revision, status=cal.status,
                    unit=unit.serial if unit else None, kind=cal.kind,
                    in_force_id=in_force.id if in_force else None,
                    in_force_revision=in_force.revision if in_force else None)


def standing_from_document(document: dict | None) -> Standing:
    """Without a database: what the signed document says of itself (a draft stays a draft)."""
    if not isinstance(document, dict):
        return Standing(UNKNOWN)
    status = document.get("status")
    verdict = {"approved": CURRENT, "superseded": SUPERSEDED, "draft": DRAFT}.get(status, UNKNOWN)
    return Standing(verdict, calibration_id=document.get("id"), revision=document.get("revision"), status=status,
                    unit=(document.get("unit") or {}).get("serial"), kind=document.get("kind"))

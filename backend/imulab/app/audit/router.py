from __future__ import annotations

from fastapi import APIRouter, Query

from ..auth.deps import AnyRole, SessionDep
from .repository import list_events

router = APIRouter(prefix="/api/audit", tags=["audit"])


@router.get("", summary="Audit entries (who, what, when), newest first")
def audit(session: SessionDep, principal: AnyRole, unit: str | None = Query(None, description="unit serial")) -> list[dict]:
    return [{"id": e.id, "at": e.at.isoformat(), "actor": e.actor, "role": e.role, "token_id": e.token_id,
             "action": e.action, "entity": e.entity, "entity_id": e.entity_id, "unit": e.unit_serial,
             "inputs_sha256": e.inputs_sha256, "detail": e.detail} for e in list_events(session, unit_serial=unit)]

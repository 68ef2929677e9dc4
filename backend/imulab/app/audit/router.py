from __future__ import annotations

from fastapi import APIRouter, Query

from ..auth.deps import AnyRole, SessionDep
from .repository import list_events

router = APIRouter(prefix="/api/audit", tags=["audit"])


@router.get("", summary="Audit entries (who, what, when), newest first",
            description="Every action (create, annotate, approve, supersede, export with the file's SHA-256, "
                        "certificate, limits, users, sessions, tokens) with the actor, role, token or user, and "
                        "the SHA-256 of the inputs. The log is append-only (database triggers).")
def audit(session: SessionDep, principal: AnyRole, unit: str | None = Query(None, description="unit serial"),
          entity: str | None = Query(None, description="calibration, unit, user, api_token, model, ..."),
          entity_id: str | None = Query(None, description="the entity's id (with entity)"),
          actor: str | None = Query(None, description="token name or username"),
          limit: int = Query(500, ge=1, le=5000)) -> list[dict]:
    return [{"id": e.id, "at": e.at.isoformat(), "actor": e.actor, "role": e.role, "token_id": e.token_id,
             "user_id": e.user_id,
             "action": e.action, "entity": e.entity, "entity_id": e.entity_id, "unit": e.unit_serial,
             "inputs_sha256": e.inputs_sha256, "detail": e.detail}
            for e in list_events(session, unit_serial=unit, limit=limit, entity=entity, entity_id=entity_id,
                                 actor=actor)]

from __future__ import annotations

from fastapi import APIRouter, Query

from ..auth.deps import SessionDep, Supervisor
from ..tools.audit_verify import verify as verify_trail
from .repository import list_events

router = APIRouter(prefix="/api/audit", tags=["audit"])


@router.get("", summary="Audit entries (who, what, when), newest first (supervisor or admin)",
            description="Every action (create, annotate, approve, supersede, export with the file's SHA-256, "
                        "certificate, limits, users, sessions, tokens) with the actor, role, token or user, and "
                        "the SHA-256 of the inputs. The log is append-only (database triggers) and hash-chained: "
                        "`seq` numbers the entries, `prev_hash` is the previous entry's `hash` "
                        "(GET /api/audit/verify checks it). Supervisors and admins only (403 for others): it holds "
                        "failed-login usernames with client addresses and token names.")
def audit(session: SessionDep, principal: Supervisor, unit: str | None = Query(None, description="unit serial"),
          entity: str | None = Query(None, description="calibration, unit, user, api_token, model, ..."),
          entity_id: str | None = Query(None, description="the entity's id (with entity)"),
          actor: str | None = Query(None, description="token name or username"),
          limit: int = Query(500, ge=1, le=5000)) -> list[dict]:
    return [{"id": e.id, "at": e.at.isoformat(), "actor": e.actor, "role": e.role, "token_id": e.token_id,
             "user_id": e.user_id,
             "action": e.action, "entity": e.entity, "entity_id": e.entity_id, "unit": e.unit_serial,
             "inputs_sha256": e.inputs_sha256, "detail": e.detail, "seq": e.seq, "prev_hash": e.prev_hash,
             "hash": e.hash}
            for e in list_events(session, unit_serial=unit, limit=limit, entity=entity, entity_id=entity_id,
                                 actor=actor)]


@router.get("/verify", summary="Check the audit trail and every approval (supervisor or admin)",
            description="Walks the audit hash chain and re-checks the signature of every approval against the "
                        "calibration, its captures and the approval as they are now (the REST twin of "
                        "`imulab audit verify`). `intact` is false when anything was changed, removed or forged; "
                        "`first_broken` names the first broken entry (`entity`, `id`, `problem`), `problems` "
                        "the first 100; `checked` counts the events, approvals and captures examined; `head` is "
                        "the chain's last seq and hash (note it elsewhere to anchor the trail); `legacy` lists "
                        "records older than the signed trail.")
def verify(session: SessionDep, principal: Supervisor) -> dict:
    return verify_trail(session)

"""What every procedure kind's state machine shares: load a procedure, move it, send it to positioning.

:mod:`.service` (six-face, rate-table) and :mod:`.thermal_service` (thermal)
both build on this module; it imports neither, so the two never import each
other. Each transition is logged in ``procedure_events`` by :func:`move`; the
caller commits.
"""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy.orm import Session

from ..db import utcnow
from ..errors import NotFound
from . import repository
from .models import Procedure

#: The actor of automatic transitions (detection, end of capture, the thermal runner).
SYSTEM = "imulab"


def move(session: Session, proc: Procedure, to_state: str, *, actor: str, action: str, message: str,
         detail: dict | None = None) -> None:
    """Change the state (and log it); the caller commits."""
    now = utcnow()
    repository.add_event(session, procedure_id=proc.id, at=now, actor=actor, action=action, from_state=proc.state,
                         to_state=to_state, step_index=proc.step_index, attempt=proc.attempt, detail=detail or {})
    if to_state != proc.state:
        proc.state_changed_at = now
    proc.state = to_state
    proc.updated_at = now
    proc.message = message[:1000]
    if actor != SYSTEM:
        proc.operator = actor
    if to_state in ("done", "aborted"):
        proc.finished_at = now


def next_attempt(session: Session, proc: Procedure, index: int) -> int:
    cap = repository.latest_capture(session, proc.id, index)
    return 1 if cap is None else cap.attempt + 1


def go_positioning(session: Session, proc: Procedure, index: int, message: Callable[[Procedure], str], *,
                   actor: str, action: str, note: str = "", detail: dict | None = None) -> None:
    """Step ``index``, next attempt, to ``positioning``; ``message(proc)`` words it for the kind."""
    proc.step_index = index
    proc.attempt = next_attempt(session, proc, index)
    proc.error = None
    move(session, proc, "positioning", actor=actor, action=action, message=note + message(proc), detail=detail)


def load(session: Session, procedure_id: int, *, for_update: bool = False) -> Procedure:
    """The procedure, or 404; ``for_update`` takes the write lock first."""
    if for_update:
        repository.begin_write(session)
    proc = repository.get(session, procedure_id, for_update=for_update)
    if proc is None:
        raise NotFound(f"procedure {procedure_id}")
    return proc


def equipment(imu: dict, table: dict | None) -> list[str]:
    """The devices of a procedure in words: model, serial, firmware, and whether simulated."""
    def one(role: str, d: dict) -> str:
        bits = [f"{role}: {d.get('model') or d.get('kind')}"]
        if d.get("serial"):
            bits.append(f"serial {d['serial']}")
        if d.get("firmware"):
            bits.append(f"firmware {d['firmware']}")
        bits.append(f"device {d['id']}")
        text = ", ".join(bits)
        return f"{text} (SIMULATED)" if d.get("simulated") else text

    out = [one("IMU", imu)]
    if table is not None:
        out.append(one("Rate table", table))
    return out

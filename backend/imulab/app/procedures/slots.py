"""A procedure's slots: one unit and the IMU that reads it each, all on one fixture, table or chamber.

Every procedure has slots (docs/batches.md); a one-unit procedure has one,
so the six-face, rate-table and thermal state machines (service.py,
thermal_service.py) and the runners (engine.py, thermal_runner.py) know
only slots. This module holds what they share:

* :func:`resolve`: the slots of a request checked (units registered, IMUs
  connected and streaming at one rate, no serial or IMU twice);
* :func:`capturing`: which slots the current step captures (the active slots
  without a usable capture of it: after a partial retake, only the failed
  ones);
* :func:`retake_scope`: whether a retake may re-capture only the failed slots;
* :func:`slot_state`: a slot's public state from its lifecycle and captures;
* :func:`drop`: an operator takes a slot out without aborting the others.

A slot's captures are rows of ``procedure_captures`` with its
``slot_index``; the step's attempt (``Procedure.attempt``) is shared, each
slot capturing at most once per attempt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy.orm import Session, object_session

from ...core.errors import InputError
from ..audit.repository import record
from ..db import utcnow
from ..errors import Conflict, NotFound
from ..units import repository as units_repo
from . import repository
from .models import Procedure, ProcedureSlot
from .transitions import move

#: Most slots of one procedure (an 8-slot fixture, a 32-board chamber).
MAX_SLOTS = 32


@dataclass(frozen=True)
class Resolved:
    """One checked slot of a request: its unit row and its IMU's device dict."""

    serial: str
    unit: object
    device: dict


def one_slot_field(i: int, name: str) -> str:
    """Field names of ``POST /api/units/{serial}/procedures`` (its one slot is ``imu``)."""
    return name


def batch_field(i: int, name: str) -> str:
    """Field names of ``POST /api/procedures``: ``slots[i].imu``."""
    return f"slots[{i}].{name}"


def check_imu(dm, imu: str, field: str) -> dict:
    """The device dict of a connected, streaming IMU with a sample rate, else InputError naming ``field``."""
    devices = dm.devices() if dm is not None else []
    try:
        dev = dm.get(imu) if dm is not None else None
    except KeyError:
        dev = None
    if dev is None:
        imus = [d["id"] for d in devices if d["kind"] == "imu"]
        raise InputError(field, f"no IMU {imu!r} is connected (IMUs: {', '.join(imus) or 'none'}); connect it "
                                "first")
    if dev["kind"] != "imu":
        raise InputError(field, f"{imu} is a {dev['kind']}, not an IMU; give the IMU's id")
    if dev.get("status") != "streaming":
        raise InputError(field, f"{imu} is not streaming ({dev.get('status')}: {dev.get('message') or 'no data'}); "
                                "check its cable and wait until it streams")
    if not float(dev.get("rate_hz") or 0.0) > 0:
        raise InputError(field, f"{imu} reports no sample rate; reconnect it")
    return dev


def resolve(session: Session, engine, pairs: list[tuple[str, str]],
            field: Callable[[int, str], str] = one_slot_field) -> list[Resolved]:
    """Check the (serial, imu) pairs of a request (module docstring); 404 for a serial not registered."""
    if not pairs:
        raise InputError("slots", "give at least one slot: [{\"serial\": ..., \"imu\": ...}]")
    if len(pairs) > MAX_SLOTS:
        raise InputError("slots", f"{len(pairs)} slots; one procedure takes at most {MAX_SLOTS}")
    seen_serial: dict[str, int] = {}
    seen_imu: dict[str, int] = {}
    for i, (serial, imu) in enumerate(pairs):
        if serial in seen_serial:
            raise InputError(field(i, "serial"), f"unit {serial} is already in slot {seen_serial[serial]}; "
                                                 "give each unit once")
        if imu in seen_imu:
            raise InputError(field(i, "imu"), f"IMU {imu} already reads slot {seen_imu[imu]}; one IMU reads "
                                              "one unit")
        seen_serial[serial], seen_imu[imu] = i, i
    out = []
    for i, (serial, imu) in enumerate(pairs):
        unit = units_repo.get_by_serial(session, serial)
        if unit is None:
            raise NotFound(f"unit {serial!r}", detail=f"unit {serial!r} not found (slot {i}); register it first "
                                                      "(POST /api/units)")
        out.append(Resolved(serial, unit, check_imu(engine.devices, imu, field(i, "imu"))))
    first = out[0].device
    for i, r in enumerate(out[1:], start=1):
        if abs(float(r.device["rate_hz"]) - float(first["rate_hz"])) > 1e-6 * float(first["rate_hz"]):
            raise InputError(field(i, "imu"), f"{r.device['id']} samples at {float(r.device['rate_hz']):g} Hz, "
                                              f"slot 0's {first['id']} at {float(first['rate_hz']):g} Hz; set "
                                              "every IMU of a batch to one rate")
        if bool(r.device.get("simulated")) != bool(first.get("simulated")):
            raise InputError(field(i, "imu"), "simulated and real IMUs cannot share one fixture; make the batch "
                                              "all simulated or all real")
    for i, r in enumerate(out):
        busy = repository.active_on_device(session, r.device["id"])
        if busy is not None:
            raise Conflict(f"{field(i, 'imu')} {r.device['id']} is in use by procedure {busy.id} ({busy.kind}, "
                           f"{busy.state}, step {busy.step_index + 1} of {len(busy.plan)}); finish or abort it "
                           "first")
    return out


def add_all(session: Session, proc: Procedure, resolved: list[Resolved]) -> list[ProcedureSlot]:
    """The slot rows of a new procedure (flushed)."""
    rows = [repository.add_slot(session, procedure_id=proc.id, slot_index=i, unit_id=r.unit.id,
                                imu_device=r.device["id"], imu_serial=r.device.get("serial"),
                                imu_model=r.device.get("model") or "", simulated=bool(r.device.get("simulated")),
                                status="active")
            for i, r in enumerate(resolved)]
    session.flush()
    return rows


def of(session: Session | None, proc: Procedure) -> list[ProcedureSlot]:
    """The procedure's slots (from its own session when none is given)."""
    return repository.slots(session or object_session(proc), proc.id)


def active(rows: list[ProcedureSlot]) -> list[ProcedureSlot]:
    return [r for r in rows if r.status == "active"]


def usable(cap) -> bool:
    """A capture that counts for its step: accepted, or pending and passed (awaiting ready)."""
    return cap.status == "accepted" or (cap.status == "pending" and cap.passed)


def latest_by_slot(caps, step_index: int) -> dict[int, object]:
    """slot index -> its latest capture of the step (captures in slot, step, attempt order)."""
    out = {}
    for c in caps:
        if c.step_index == step_index and c.status != "retaken":
            out[c.slot_index] = c
    return out


def capturing(session: Session, proc: Procedure, rows: list[ProcedureSlot] | None = None) -> list[int]:
    """The slots the current step captures: the active ones without a usable capture of it."""
    rows = of(session, proc) if rows is None else rows
    latest = latest_by_slot(repository.capture_summaries(session, proc.id), proc.step_index)
    return [r.slot_index for r in active(rows)
            if r.slot_index not in latest or not usable(latest[r.slot_index])]


def retake_scope(proc: Procedure) -> str:
    """"failed" when a retake may re-capture the failed slots only, else "all" (docs/batches.md).

    The fixture, table or chamber puts every unit back where the step had it,
    so the passed captures stay valid; a thermal ramp cannot be run again for
    some units only.
    """
    if proc.kind == "thermal" and (proc.conditions.get("thermal") or {}).get("mode") == "ramp":
        return "all"
    return "failed"


def slot_state(proc: Procedure, row: ProcedureSlot, latest, capturing_now: bool) -> str:
    """A slot's public state (docs/batches.md): its lifecycle, else where it stands in the step."""
    if row.status != "active":
        return row.status
    st = proc.state
    if st == "awaiting_operator":
        return "awaiting_operator"
    if st == "awaiting_acceptance":
        return "failed" if row.result is None else "awaiting_acceptance"
    if st in ("positioning", "capturing") and capturing_now:
        return st
    if latest is None:
        return "positioning" if st in ("positioning", "capturing") else "failed"
    return "captured" if usable(latest) else "failed"


def drop(session: Session, proc: Procedure, index: int | None, principal, reason: str | None) -> ProcedureSlot:
    """Take slot ``index`` out (not committed); the last active slot dropped aborts the procedure."""
    rows = of(session, proc)
    if index is None:
        raise InputError("slot", f"say which slot to drop (0..{len(rows) - 1})")
    if not 0 <= index < len(rows):
        raise InputError("slot", f"slot {index} does not exist; slots are 0..{len(rows) - 1}")
    row = rows[index]
    if row.status != "active":
        raise Conflict(f"slot {index} ({repository.unit_serial(session, row.unit_id)}) is {row.status} already")
    who = principal.name
    row.status = "dropped"
    row.dropped = {"by": who, "at": utcnow().isoformat(), "reason": (reason or "")[:500]}
    serial = repository.unit_serial(session, row.unit_id)
    left = active(rows)
    note = f"Slot {index} ({serial}) dropped by {who}" + (f": {reason}" if reason else "") + "."
    record(session, principal, "procedure.drop_slot", "procedure", proc.id, unit_serial=serial,
           detail={"slot": index, "reason": reason or "", "step": proc.step_index})
    if not left:
        move(session, proc, "aborted", actor=who, action="drop",
             message=f"{note} No slot is left; the procedure is aborted.", detail={"slot": index})
        return row
    move(session, proc, proc.state, actor=who, action="drop", message=f"{note} {proc.message}",
         detail={"slot": index, "reason": reason or ""})
    return row

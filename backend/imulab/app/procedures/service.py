"""The procedure state machine. Every transition is one committed transaction.

States (``Procedure.state``)::

    awaiting_operator --ready--> positioning --(in place and still, settle_s)--> capturing
        --(capture_s of samples, capture stored)--> reviewing
    reviewing --ready (checks passed)--> positioning of the next step
              --ready after the last step--> awaiting_acceptance (result computed, not stored)
              --retake--> positioning of the same step (attempt + 1)
    awaiting_acceptance --accept | ready--> done (a draft calibration, ``calibration_id``)
                        --retake {step}--> positioning of that step; its review leads back here
    any active state --abort--> aborted
    positioning / capturing --retake--> positioning (the partial capture is dropped)

"ready" always means "the unit is (being) placed for what the page shows: go
on". With a simulated IMU "ready" also makes the simulated fixture turn the
unit to the step's face (six-face), and a rate table with a driver (the
simulated one included) takes the step's case; without a driver the operator
sets the table and presses ready.

Review before saving: the result is computed when the last step is accepted
and shown in ``awaiting_acceptance``; nothing is stored as a calibration until
``accept`` (or ``ready``). Then the calibration goes through the same code as
the REST endpoints (:func:`imulab.app.calibrations.service.store`), with the
accelerometer (six-face) or gyro (rate-table) channels of the accepted
captures as its raw captures, so posting those captures to
``/accel-calibrations`` or ``/gyro-calibrations`` gives the same numbers and
the same ``inputs_sha256``.

A server restart: captures are committed when they end, so finished steps are
never lost. A procedure that was positioning or capturing goes back to
positioning of the same step (a simulated unit is placed again) and carries
on by itself; the other states wait for the operator as before.

Who: the creator is ``created_by``; every action records its actor in
``procedure_events`` and as the procedure's ``operator``; automatic
transitions (detection, end of capture) are logged with actor "imulab".
"""

from __future__ import annotations

import logging
import math

import numpy as np
from sqlalchemy.orm import Session

from ...core import calibration as core_cal
from ...core import earth, ratetable
from ...core.errors import InputError
from ...core.lazy import lazy
from ..audit.repository import record
from ..calibrations.service import RawCapture, store
from ..idempotency import Idempotency
from ..db import utcnow
from ..errors import Conflict, NotFound
from ..units import repository as units_repo
from ..units.models import Unit
from . import detect, plans, repository, slots, thermal_service
from .models import ACTIVE_STATES, Procedure
from .schemas import (BatchCreate, ProcedureAction, ProcedureCreate, ProcedureOptions, ProcedurePublic,
                      ProcedureSummary, SlotPublic, StepPublic, StepRecord)
from .results import TITLES, slot_conditions
from .transitions import SYSTEM, equipment, go_positioning, load, move

stats = lazy("scipy.stats")  # loaded at first use: a server's start never calls it (core/lazy.py)

log = logging.getLogger("imulab.procedures")

#: Fields only a thermal procedure takes (thermal_service.py).
THERMAL_FIELDS = ("chamber", "setpoints_c", "mode", "ramp_c_min", "ramp_step_c", "faces", "soak_window_s",
                  "soak_rate_c_min", "max_soak_s", "end_c")
ACTIONS_BY_STATE = {
    "awaiting_operator": ["ready", "abort"],
    "positioning": ["ready", "retake", "abort"],
    "capturing": ["retake", "abort"],
    "reviewing": ["ready", "retake", "abort"],
    "awaiting_acceptance": ["accept", "ready", "retake", "abort"],
    "done": [],
    "aborted": [],
}


# ---------------------------------------------------------------- helpers
def positioner(proc: Procedure) -> str:
    if proc.kind == "thermal":
        return thermal_service.positioner(proc)
    if proc.kind == "six-face":
        return "simulated fixture" if proc.simulated else "operator"
    if proc.table_device:
        return "simulated rate table" if proc.simulated else "rate-table driver"
    return "operator"


def _step(proc: Procedure, index: int | None = None) -> dict:
    return proc.plan[proc.step_index if index is None else index]


def _n(proc: Procedure) -> int:
    return len(proc.plan)


def _where(proc: Procedure, index: int | None = None) -> str:
    i = proc.step_index if index is None else index
    return f"Step {i + 1} of {_n(proc)} ({proc.plan[i]['label']})"


def _place_hint(proc: Procedure, step: dict) -> str:
    who = positioner(proc)
    if proc.kind == "six-face":
        if who == "simulated fixture":
            return f"Press Ready: the simulated fixture turns the unit {step['face']} up."
        return "Press Ready, then place the unit; the capture starts by itself once it is in place and still."
    c = step["case"]
    if who == "operator":
        return "Press Ready when the table turns steadily; the capture starts once the rate is detected."
    return (f"Press Ready: the {who} takes {c['rpm']:g} rpm {plans.DIRECTION_TEXT[c['direction']]}"
            + (" (mount the unit first)." if step.get("remount") and who == "rate-table driver" else "."))


def _awaiting_message(proc: Procedure, prefix: str = "") -> str:
    if proc.kind == "thermal":
        return thermal_service.awaiting_message(proc, prefix)
    step = _step(proc)
    return f"{prefix}{_where(proc)}: {step['instruction']} {_place_hint(proc, step)}"


def _positioning_message(proc: Procedure) -> str:
    if proc.kind == "thermal":
        return thermal_service.positioning_message(proc)
    step = _step(proc)
    if proc.kind == "six-face":
        return (f"{_where(proc)}: waiting for the unit to rest {step['face']} up and still "
                f"({proc.settle_s:g} s). {step['instruction']}")
    c = step["case"]
    return (f"{_where(proc)}: waiting for the table to turn {c['rpm']:g} rpm {plans.DIRECTION_TEXT[c['direction']]} "
            f"with the unit {step.get('mount', '')}. {step['instruction']}")


def _accepted(session: Session, proc: Procedure, slot_index: int = 0) -> dict[int, object]:
    """step index -> the slot's accepted capture (with data)."""
    return {c.step_index: c for c in repository.captures(session, proc.id, slot_index) if c.status == "accepted"}


def _next_step(session: Session, proc: Procedure, also: int | None = None) -> int | None:
    """The first step some active slot has not had accepted (``also``: count that step as accepted)."""
    live = {r.slot_index for r in slots.active(slots.of(session, proc))}
    done: dict[int, set] = {}
    for c in repository.capture_summaries(session, proc.id):
        if c.status == "accepted":
            done.setdefault(c.step_index, set()).add(c.slot_index)
    for i in range(_n(proc)):
        if i != also and not live <= done.get(i, set()):
            return i
    return None


def _go_positioning(session, proc, index, *, actor, action, note="", detail=None):
    go_positioning(session, proc, index, _positioning_message, actor=actor, action=action, note=note,
                   detail=detail)


# ---------------------------------------------------------------- create
def create(session: Session, engine, serial: str, body: ProcedureCreate, principal, idem: Idempotency | None = None):
    """Start a procedure of one unit (the batch of one slot): the rendered 201 answer (a Response)."""
    options = body.model_dump(exclude={"imu"})
    return start(session, engine, [(serial, body.imu)], options, principal, idem, field=slots.one_slot_field)


def create_batch(session: Session, engine, body: BatchCreate, principal, idem: Idempotency | None = None):
    """Start a procedure of several units on one fixture (docs/batches.md): the rendered 201 answer."""
    options = body.model_dump(exclude={"slots"})
    return start(session, engine, [(s.serial, s.imu) for s in body.slots], options, principal, idem,
                 field=slots.batch_field)


def start(session: Session, engine, pairs: list[tuple[str, str]], options: dict, principal,
          idem: Idempotency | None = None, *, field=slots.one_slot_field):
    """Start a procedure with the (serial, imu) ``pairs`` as its slots; ``options`` the rest of the request."""
    body = ProcedureOptions(**options)
    if body.kind == "thermal":
        return thermal_service.create(session, engine, pairs, body, principal, idem, render=to_public, field=field)
    for name in THERMAL_FIELDS:
        if getattr(body, name) is not None:
            raise InputError(name, f"only a thermal procedure takes {name}; leave it out")
    idem = idem or Idempotency()
    idem.lookup(session)
    repository.begin_write(session)
    idem.claim(session)
    resolved = slots.resolve(session, engine, pairs, field)
    dev = resolved[0].device
    dm = engine.devices
    table = body.table
    tdev = None
    if body.kind == "six-face" and table is not None:
        raise InputError("table", "a six-face procedure uses no rate table; leave table out")
    if body.kind == "rate-table":
        tables = [d["id"] for d in dm.devices() if d["kind"] == "rate-table"]
        if table is not None:
            try:
                tdev = dm.get(table)
            except KeyError:
                raise InputError("table", f"no rate table {table!r} is connected (rate tables: "
                                          f"{', '.join(tables) or 'none'}); leave table out to set the table by hand")
            if tdev["kind"] != "rate-table":
                raise InputError("table", f"{table} is a {tdev['kind']}, not a rate table")
        elif dev.get("simulated"):
            raise InputError("table", f"{dev['id']} is simulated: only a simulated rate table can turn it; give "
                                      f"table ({', '.join(tables) or 'none connected'})")
    if table is not None:
        busy = repository.active_on_device(session, table)
        if busy is not None:
            raise Conflict(f"table {table} is in use by procedure {busy.id} ({busy.kind}, {busy.state}, step "
                           f"{busy.step_index + 1} of {len(busy.plan)}); finish or abort it first "
                           f"(POST /api/procedures/{busy.id}/actions {{\"action\": \"abort\"}})")
    capture_s = float(body.capture_s if body.capture_s is not None else plans.DEFAULT_CAPTURE_S[body.kind])
    rate_hz = float(dev["rate_hz"])
    if capture_s * rate_hz < ratetable.MIN_SAMPLES:
        raise InputError("capture_s", f"{capture_s:g} s at {rate_hz:g} Hz is {capture_s * rate_hz:.0f} samples; "
                                      f"capture at least {ratetable.MIN_SAMPLES / rate_hz:g} s")
    gravity, gsource = earth.resolve_gravity(body.gravity, body.latitude_deg, body.altitude_m)
    # What the certificate names (ISO/IEC 17025 7.8.2: the equipment used), kept at the
    # start so a device unplugged later does not lose it; one list per slot.
    used = [equipment(r.device, tdev if body.kind == "rate-table" and table is not None else None) for r in resolved]
    conditions = {"gravity": gravity, "gravity_source": gsource, "latitude_deg": body.latitude_deg,
                  "altitude_m": body.altitude_m, "gravity_given": body.gravity, "equipment": used[0],
                  "equipment_by_slot": used}
    plan = plans.build(body.kind, capture_s)
    now = utcnow()
    proc = repository.add(
        session, unit_id=resolved[0].unit.id, kind=body.kind, state="awaiting_operator", imu_device=dev["id"],
        imu_serial=dev.get("serial"), imu_model=dev.get("model") or "", simulated=bool(dev.get("simulated")),
        table_device=table, capture_s=capture_s, settle_s=float(body.settle_s), rate_hz=rate_hz, plan=plan,
        step_index=0, attempt=1, message="", error=None, conditions=conditions, result=None, calibration_id=None,
        created_by=principal.name, operator=principal.name, created_at=now, updated_at=now, state_changed_at=now)
    slots.add_all(session, proc, resolved)
    proc.message = _awaiting_message(proc)
    detail = {"kind": body.kind, "imu": dev["id"], "imu_serial": proc.imu_serial, "table": table,
              "capture_s": capture_s, "rate_hz": rate_hz,
              "slots": [{"serial": r.serial, "imu": r.device["id"], "imu_serial": r.device.get("serial")}
                        for r in resolved]}
    repository.add_event(session, procedure_id=proc.id, at=now, actor=principal.name, action="create", from_state=None,
                         to_state=proc.state, step_index=0, attempt=1, detail=detail)
    for i, r in enumerate(resolved):
        record(session, principal, "procedure.create", "procedure", proc.id, unit_serial=r.serial,
               detail={"kind": body.kind, "imu": r.device["id"], "imu_serial": r.device.get("serial"),
                       "table": table, "capture_s": capture_s, "slot": i, "slots": len(resolved)})
    session.flush()
    response = idem.commit(session, to_public(session, engine, proc, resolved[0].unit), 201)
    try:
        engine.notify(proc)
    except Exception:  # stored and answered: the runner finds it at its next poll or start
        log.exception("procedure %s: notify failed", proc.id)
    return response


# ---------------------------------------------------------------- operator actions
def act(session: Session, engine, procedure_id: int, body: ProcedureAction, principal) -> ProcedurePublic:
    with engine.lock(procedure_id):
        proc = load(session, procedure_id, for_update=True)
        place = _act(session, engine, proc, body, principal)
        session.commit()
        engine.notify(proc, place=place)
        if proc.state in ("done", "aborted"):
            engine.release(proc)
    return to_public(session, engine, proc)


def _act(session, engine, proc: Procedure, body: ProcedureAction, principal) -> bool:
    """Apply one action (not committed). Returns True when the units must be (re)placed for the step."""
    a, state, who = body.action, proc.state, principal.name
    if state in ("done", "aborted"):
        extra = f" as calibration {proc.calibration_id}" if proc.calibration_id else ""
        raise Conflict(f"procedure {proc.id} is {state}{extra}; nothing more can be done with it (start a new one)")
    if body.step is not None and not (0 <= body.step < _n(proc)):
        raise InputError("step", f"step {body.step} does not exist; steps are 0..{_n(proc) - 1}")
    rows = slots.of(session, proc)
    if body.slot is not None and not (0 <= body.slot < len(rows)):
        raise InputError("slot", f"slot {body.slot} does not exist; slots are 0..{len(rows) - 1}")
    if a == "drop":
        slots.drop(session, proc, body.slot, principal, body.reason)
        if proc.state == "aborted":
            _end_slots(rows, "aborted")
        return False
    if a == "abort":
        move(session, proc, "aborted", actor=who, action="abort",
             message=f"Aborted by {who} at {_where(proc).lower()}. The captures so far are kept with the procedure.")
        _end_slots(rows, "aborted")
        for r in rows:
            record(session, principal, "procedure.abort", "procedure", proc.id,
                   unit_serial=repository.unit_serial(session, r.unit_id), detail={"step": proc.step_index,
                                                                                   "slot": r.slot_index})
        return False
    if a == "accept" or (a == "ready" and state == "awaiting_acceptance"):
        if state != "awaiting_acceptance":
            raise Conflict(f"nothing to accept yet: the procedure is {state} at {_where(proc).lower()}; "
                           "accept comes after the last step, when the result is shown")
        _accept(session, proc, rows, principal, action=a)
        return False
    if a == "ready":
        return _ready(session, proc, rows, who)
    return _retake(session, proc, rows, body, who)


def _end_slots(rows, status: str) -> None:
    for r in slots.active(rows):
        r.status = status


def _slot_name(session, row) -> str:
    return f"slot {row.slot_index} ({repository.unit_serial(session, row.unit_id)})"


def _ready(session, proc: Procedure, rows, who: str) -> bool:
    state = proc.state
    if state == "awaiting_operator":
        _go_positioning(session, proc, proc.step_index, actor=who, action="ready")
        return True
    if state == "positioning":
        move(session, proc, "positioning", actor=who, action="ready", message=_positioning_message(proc))
        return True
    if state == "capturing":
        raise Conflict(f"a capture is running ({_where(proc).lower()}); wait for it to end, or retake to start "
                       "it again")
    # reviewing: every active slot's capture of the step must pass
    latest = slots.latest_by_slot(repository.capture_summaries(session, proc.id), proc.step_index)
    live = slots.active(rows)
    missing = [r for r in live if r.slot_index not in latest]
    if missing:
        raise Conflict(f"{_where(proc)} has no capture of {', '.join(_slot_name(session, r) for r in missing)}; "
                       "retake it")
    bad = [r for r in live if not slots.usable(latest[r.slot_index])]
    if bad:
        why = []
        for r in bad:
            failed = [c["detail"] for c in latest[r.slot_index].checks
                      if not c["passed"] and c.get("severity") != "warning"]
            why.append(("" if len(rows) == 1 else f"{_slot_name(session, r)}: ") + "; ".join(failed))
        tail = "retake it" if len(rows) == 1 else "retake the failed slots or drop them"
        raise Conflict(f"{_where(proc)} did not pass its checks ({' | '.join(why)}); {tail}")
    accepted = []
    for r in live:
        cap = latest[r.slot_index]
        if cap.status == "pending":
            cap.status = "accepted"
            accepted.append(cap.id)
    session.flush()
    nxt = _next_step(session, proc)
    if nxt is None:
        _finish(session, proc, rows, actor=who)
        return False
    detail = {"accepted_capture": accepted[0]} if len(accepted) == 1 else {"accepted_captures": accepted}
    _go_positioning(session, proc, nxt, actor=who, action="ready", detail=detail, note=f"{_where(proc)} accepted. ")
    return True


def _retake(session, proc: Procedure, rows, body: ProcedureAction, who: str) -> bool:
    """Capture a step again: the failed slots only when the scope allows (slots.retake_scope), else all."""
    state = proc.state
    index = proc.step_index if body.step is None else body.step
    if state == "awaiting_operator":
        raise Conflict(f"{_where(proc)} has not been captured yet; press ready to capture it")
    live = slots.active(rows)
    if body.slot is not None and rows[body.slot].status != "active":
        raise Conflict(f"{_slot_name(session, rows[body.slot])} is {rows[body.slot].status}; it takes no retake")
    scope = slots.retake_scope(proc)
    caps = repository.capture_summaries(session, proc.id)
    if state in ("positioning", "capturing", "reviewing"):
        if index != proc.step_index:
            raise Conflict(f"finish {_where(proc).lower()} first (ready or retake it); earlier steps can be retaken "
                           "when the result is shown at the end")
        if state == "reviewing":
            latest = slots.latest_by_slot(caps, index)
            failed = [r.slot_index for r in live if r.slot_index in latest and not slots.usable(latest[r.slot_index])]
            if body.slot is not None and scope == "failed":
                targets = {body.slot}
            elif failed and scope == "failed":
                targets = set(failed)
            else:
                targets = {r.slot_index for r in live}
            for i, cap in latest.items():
                if i in targets and cap.status == "pending":
                    cap.status = "retaken"
        session.flush()
        _go_positioning(session, proc, index, actor=who, action="retake",
                        note="Retake: " if state == "reviewing" else "Restarted: ",
                        detail={"slots": sorted(slots.capturing(session, proc, rows))} if len(rows) > 1 else None)
        return True
    # awaiting_acceptance: any step, one slot or all
    targets = {body.slot} if body.slot is not None and scope == "failed" else {r.slot_index for r in live}
    for cap in caps:
        if cap.step_index == index and cap.status == "accepted" and cap.slot_index in targets:
            cap.status = "retaken"
    proc.result = None
    for r in live:
        r.result, r.error = None, None
    session.flush()
    _go_positioning(session, proc, index, actor=who, action="retake", note="Retake: ",
                    detail={"step": index, **({"slots": sorted(targets)} if len(rows) > 1 else {})})
    return True


# ---------------------------------------------------------------- automatic transitions (runner thread)
def _with_die_temperature(summary: dict, engine, imu: str) -> dict:
    """The capture's summary with the temperature its IMU reports (a flight controller's die), when it does:
    a vehicle write refers the offsets to it (docs/vehicles.md §3.1)."""
    dm = getattr(engine, "devices", None)
    try:
        t = dm.get(imu).get("temperature_c") if dm is not None else None
    except KeyError:
        t = None
    return summary if t is None else {**summary, "temperature_c": float(t)}


def positioned(factory, engine, procedure_id: int, key: tuple, detection: dict) -> bool:
    """The unit is in place: start capturing (if nothing changed meanwhile)."""
    with engine.lock(procedure_id), factory() as s:
        proc = load(s, procedure_id, for_update=True)
        if (proc.state, proc.step_index, proc.attempt) != key:
            return False
        step = _step(proc)
        move(s, proc, "capturing", actor=SYSTEM, action="positioned",
             message=f"{_where(proc)}: capturing {step['capture_s']:g} s. Do not touch the unit.",
             detail={"detection": {k: detection.get(k) for k in ("message", "face", "tilt_deg", "rpm", "direction")
                                   if k in detection}})
        s.commit()
        engine.notify(proc)
    return True


def captured(factory, engine, procedure_id: int, key: tuple, taken: dict) -> bool:
    """A capture ended: store each slot's with its checks and show them for review.

    ``taken``: slot index -> (samples, missing, started_at), every slot the step captured.
    """
    with engine.lock(procedure_id), factory() as s:
        proc = load(s, procedure_id, for_update=True)
        if (proc.state, proc.step_index, proc.attempt) != ("capturing", key[1], key[2]):
            return False
        step = _step(proc)
        rows = slots.of(s, proc)
        many = len(rows) > 1
        ids, fails, n_samples, n_missing = [], [], 0, 0
        for i, (samples, missing, started_at) in sorted(taken.items()):
            if rows[i].status != "active":
                continue  # dropped while capturing
            expected = int(samples.shape[0] + missing)
            checks, summary = detect.step_checks(proc.kind, step, samples[:, 1:4], samples[:, 4:7], missing=missing,
                                                 expected=expected, limits=engine.limits)
            summary = _with_die_temperature(summary, engine, rows[i].imu_device)
            ok = detect.passed(checks)
            cap = repository.add_capture(s, procedure_id=proc.id, slot_index=i, step_index=proc.step_index,
                                         attempt=proc.attempt, label=step["label"], rate_hz=proc.rate_hz,
                                         samples=samples, missing=missing, summary=summary, checks=checks, passed=ok,
                                         started_at=started_at)
            ids.append(cap.id)
            n_samples, n_missing = n_samples + int(samples.shape[0]), n_missing + int(missing)
            if not ok:
                failed = [c["detail"] for c in checks if not c["passed"] and c.get("severity") != "warning"]
                fails.append((f"{_slot_name(s, rows[i])}: " if many else "") + "; ".join(failed))
        nxt = _next_step(s, proc, also=proc.step_index)
        if not fails:
            then = "see the result" if nxt is None else f"go on to step {nxt + 1}"
            # No button name: the page's button reads "Next step" or "See the result", a fixture sends ready.
            msg = f"{_where(proc)} captured; all checks passed. Now {then}, or retake it."
        elif many:
            msg = (f"{_where(proc)}: {len(fails)} of {len(slots.active(rows))} slots failed ({' | '.join(fails)}). "
                   "Retake the failed slots or drop them.")
        else:
            msg = f"{_where(proc)} failed: {fails[0]}. Retake it."
        detail = {"passed": not fails, "n_samples": n_samples, "missing": n_missing}
        detail.update({"capture_id": ids[0]} if not many and ids else {"capture_ids": ids})
        move(s, proc, "reviewing", actor=SYSTEM, action="captured", message=msg, detail=detail)
        s.commit()
        engine.notify(proc)
    return True


def resume_on_start(factory, engine, procedure_id: int) -> bool:
    """After a server start: positioning/capturing go back to positioning of the same step. Returns place?"""
    with engine.lock(procedure_id), factory() as s:
        proc = load(s, procedure_id, for_update=True)
        place = False
        if proc.state in ("positioning", "capturing"):
            was = proc.state
            note = ("The server restarted during the capture; it starts again. " if was == "capturing"
                    else "The server restarted. ")
            move(s, proc, "positioning", actor=SYSTEM, action="resume", message=note + _positioning_message(proc),
                 detail={"was": was})
            s.commit()
            place = True
        engine.notify(proc, place=place)
        return place


# ---------------------------------------------------------------- result
def _field_step(proc: Procedure, field: str) -> int | None:
    """The step an InputError's field points at (faces.+y, cases[3].samples)."""
    if field.startswith("faces."):
        face = field.split(".")[1]
        for s in proc.plan:
            if s.get("face") == face:
                return s["index"]
    if field.startswith("cases[") and "]" in field:
        try:
            return int(field[6:field.index("]")])
        except ValueError:
            return None
    return None


def _compute(proc: Procedure, caps: dict, row=None, n_slots: int = 1) -> tuple[dict, list[RawCapture], dict]:
    """The result of one slot (``row``; None: the procedure's own IMU) from its accepted captures ``caps``."""
    cond = proc.conditions
    if proc.kind == "six-face":
        by_face = {proc.plan[i]["face"]: repository.samples(c) for i, c in caps.items()}
        faces = {f: np.ascontiguousarray(by_face[f][:, 1:4]) for f in earth.FACES}
        result = core_cal.six_face(faces, proc.rate_hz, gravity=cond["gravity"], gravity_source=cond["gravity_source"],
                                   units="m/s^2").to_dict()
        raw = [RawCapture(f, faces[f], "m/s^2", proc.rate_hz) for f in earth.FACES]
        conditions = {"rate_hz": proc.rate_hz, "units": "m/s^2", "gravity": cond["gravity"],
                      "gravity_source": cond["gravity_source"], "latitude_deg": cond.get("latitude_deg"),
                      "altitude_m": cond.get("altitude_m"), "result_units": "SI"}
    else:
        cases, raw = [], []
        for i in range(_n(proc)):
            c = proc.plan[i]["case"]
            g = np.ascontiguousarray(repository.samples(caps[i])[:, 4:7])
            raw.append(RawCapture(f"{c['direction']}-{c['rpm']:g}rpm-r{c['roll_deg']:g}-p{c['pitch_deg']:g}", g,
                                  "rad/s", proc.rate_hz))
            cases.append(ratetable.Case(c["roll_deg"], c["pitch_deg"], c["rpm"], c["direction"], g))
        result = ratetable.rate_table(cases, proc.rate_hz, latitude_deg=cond.get("latitude_deg"),
                                      gravity=cond["gravity"], units="rad/s", require_pairs=True).to_dict()
        conditions = {"rate_hz": proc.rate_hz, "units": "rad/s", "latitude_deg": cond.get("latitude_deg"),
                      "gravity": cond["gravity"], "gravity_source": cond["gravity_source"], "result_units": "SI"}
    temps = [c.summary.get("temperature_c") for c in caps.values()]
    if temps and all(t is not None for t in temps):  # the die temperature of the captures (a vehicle's IMU)
        conditions["temperature_c"] = float(np.mean(temps))
    conditions.update(slot_conditions(proc, row, n_slots))
    return result, raw, conditions


def _finish(session: Session, proc: Procedure, rows, *, actor: str) -> None:
    """Every step accepted: compute each slot's result for review (awaiting_acceptance), or send back a step."""
    back = None
    for row in slots.active(rows):
        caps = _accepted(session, proc, row.slot_index)
        try:
            row.result, _, _ = _compute(proc, caps, row, len(rows))
            row.error = None
        except InputError as e:
            row.result, row.error = None, e.to_dict()
            i = _field_step(proc, e.field)
            if i is None:
                continue
            cap = caps[i]
            cap.status = "pending"
            cap.passed = False
            cap.checks = [*cap.checks, {"name": "solver", "passed": False, "detail": e.message, "subject": cap.label,
                                        "value": None, "limit": None, "severity": "error"}]
            if back is None or i < back[0]:
                back = (i, cap, e, row)
    live = slots.active(rows)
    single = len(rows) == 1
    if back is not None:
        i, cap, e, row = back
        proc.step_index = i
        proc.attempt = max(c.attempt for c in repository.capture_summaries(session, proc.id) if c.step_index == i)
        proc.error = e.to_dict()
        who = "" if single else f" for {_slot_name(session, row)}"
        move(session, proc, "reviewing", actor=actor, action="ready",
             message=f"{_where(proc)} was refused by the calibration{who}: {e.message}. Retake it"
                     + ("." if single else " or drop the slot."),
             detail={"error": e.to_dict(), **({} if single else {"slot": row.slot_index})})
        return
    broken = [r for r in live if r.result is None]
    proc.result = rows[0].result if single else None
    proc.step_index = _n(proc) - 1
    if broken:
        proc.error = broken[0].error
        if single:
            msg = f"The calibration could not be computed: {proc.error['message']}. Retake a step or abort."
        else:
            msg = ("The calibration of " + ", ".join(f"{_slot_name(session, r)} ({r.error['message']})" for r in broken)
                   + " could not be computed. Retake a step or drop those slots.")
        move(session, proc, "awaiting_acceptance", actor=actor, action="ready", message=msg,
             detail={"error": proc.error})
        return
    proc.error = None
    passed = all(c["passed"] or c.get("severity") == "warning" for r in live for c in r.result["checks"])
    move(session, proc, "awaiting_acceptance", actor=actor, action="ready",
         message=("All steps captured. Review the result" + ("" if single else "s") + " and press Accept to store "
                  + ("it" if single else "one calibration per unit")
                  + ("" if passed else " (some checks failed: retake the steps they name, or store it as failed)")
                  + ", or retake a step."),
         detail={"passed": passed})


def _accept(session: Session, proc: Procedure, rows, principal, *, action: str) -> None:
    live = slots.active(rows)
    broken = [r for r in live if r.result is None]
    if broken:
        err = broken[0].error or proc.error
        raise Conflict("there is no computed result to accept" + ("" if len(rows) == 1 else
                       f" for {', '.join(_slot_name(session, r) for r in broken)}")
                       + (f" ({err['message']})" if err else "") + "; retake a step"
                       + (" or abort" if len(rows) == 1 else ", or drop those slots"))
    stored = []
    for row in live:
        unit = repository.unit_of_slot(session, row, for_update=True)
        caps = _accepted(session, proc, row.slot_index)
        result, raw, conditions = _compute(proc, caps, row, len(rows))  # the numbers reviewed (deterministic)
        cal = store(session, unit, kind="accel" if proc.kind == "six-face" else "gyro", result=result,
                    conditions=conditions, raw=raw, principal=principal)
        session.flush()
        row.calibration_id, row.result, row.status = cal.id, result, "done"
        stored.append((row, unit, cal))
        record(session, principal, "procedure.accept", "procedure", proc.id, unit_serial=unit.serial,
               detail={"calibration_id": cal.id, "kind": proc.kind, "slot": row.slot_index})
    sensor = "accelerometer" if proc.kind == "six-face" else "gyroscope"
    if len(rows) == 1:
        cal = stored[0][2]
        proc.calibration_id, proc.result = cal.id, stored[0][0].result
        msg = (f"Stored as {sensor} calibration #{cal.id} (revision {cal.revision}, draft). A supervisor approves it "
               "on the calibration page.")
        detail = {"calibration_id": cal.id}
    else:
        msg = (f"Stored {len(stored)} {sensor} calibrations (drafts): "
               + ", ".join(f"{u.serial} #{c.id}" for _, u, c in stored)
               + ". A supervisor approves them on the calibration pages.")
        detail = {"calibration_ids": [c.id for _, _, c in stored]}
    move(session, proc, "done", actor=principal.name, action=action, message=msg, detail=detail)


# ---------------------------------------------------------------- reading
def get(session: Session, engine, procedure_id: int) -> ProcedurePublic:
    """One procedure, as it stands."""
    return to_public(session, engine, load(session, procedure_id))


async def await_change(engine, procedure_id: int, known: str, wait_s: float) -> None:
    """Return when the procedure's ``known`` ("state:step:attempt") changes, or after ``wait_s`` (at most 5 s):
    a long poll, so a page sees the end of a capture at once. Awaited on the event loop: no thread held."""
    try:
        state, step, attempt = known.split(":")
        key = (state, int(step), int(attempt))
    except ValueError:
        raise InputError("known", f"{known!r} is not state:step:attempt (e.g. capturing:2:1)") from None
    await engine.await_change(procedure_id, key, min(float(wait_s), 5.0))


def for_unit(session: Session, serial: str) -> list[ProcedureSummary]:
    unit = units_repo.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    rows = repository.for_unit(session, unit.id)
    serials = repository.slot_serials(session, (p.id for p in rows))
    return [summary(p, serials.get(p.id) or [unit.serial]) for p in rows]


def listing(session: Session, active: bool | None) -> list[ProcedureSummary]:
    rows = repository.listing(session, active=active)
    serials = repository.slot_serials(session, (p.id for p in rows))
    first = repository.serials(session, (p.unit_id for p in rows))
    return [summary(p, serials.get(p.id) or [first.get(p.unit_id, "?")]) for p in rows]


def summary(p: Procedure, serials: list[str]) -> ProcedureSummary:
    return ProcedureSummary(id=p.id, unit=serials[0], serials=serials, kind=p.kind, state=p.state,
                            step_index=p.step_index, total=len(p.plan), label=p.plan[p.step_index]["label"],
                            calibration_id=p.calibration_id, imu=p.imu_device, created_by=p.created_by,
                            operator=p.operator, created_at=p.created_at, updated_at=p.updated_at)


def events(session: Session, procedure_id: int):
    load(session, procedure_id)
    return repository.events(session, procedure_id)


def _truth_comparison(proc: Procedure, result: dict | None, truth: dict | None) -> dict | None:
    """Simulated unit: (estimate - truth) / sigma of bias and matrix (the simulator's true parameters)."""
    if truth is None or result is None:
        return None
    if proc.kind == "thermal":
        return thermal_service.truth_comparison(proc, result, truth)
    r = result
    key = "accel" if proc.kind == "six-face" else "gyro"
    t = truth.get(key) or {}
    tb, tm = np.asarray(t.get("bias"), float), np.asarray(t.get("matrix"), float)
    if key == "gyro" and r.get("g_sensitivity") is None and r.get("bias_up") is not None and "g_sensitivity" in t:
        # The cases determine the bias with 1 g along bias_up (ratetable.rate_table): compare like with like.
        tb = tb + np.asarray(t["g_sensitivity"], float) @ (proc.conditions["gravity"] * np.asarray(r["bias_up"]))
    out = {"sensor": key, "bound": agreement_bound(r.get("dof"), n_values=tb.size + tm.size)}
    for name, true in (("bias", tb), ("matrix", tm)):
        est = np.asarray(r[name], float)
        sig = np.asarray(r["uncertainty"][name], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(sig > 0, (est - true) / sig, np.nan)
        out[name] = {"truth": true.tolist(), "error": (est - true).tolist(),
                     "z": [None if not math.isfinite(v) else float(v) for v in np.ravel(z)],
                     "max_abs_z": float(np.nanmax(np.abs(z))) if np.isfinite(z).any() else None}
    worst = max((out[n]["max_abs_z"] or 0.0) for n in ("bias", "matrix"))
    out["agrees"] = bool(worst <= out["bound"])
    return out


#: Chance that a correct estimate is called "off" the simulator's truth (per result, all its values).
FALSE_ALARM = 1e-3


def _numbers(x) -> list[float]:
    """The numbers of a nested list (None and text left out)."""
    if isinstance(x, (list, tuple)):
        return [v for e in x for v in _numbers(e)]
    return [float(x)] if isinstance(x, (int, float)) and not isinstance(x, bool) else []


def agreement_bound(dof, n_values: int, false_alarm: float = FALSE_ALARM) -> float:
    """Largest |error| / sigma a correct result shows with probability 1 - ``false_alarm`` over ``n_values``.

    The stated sigma of a value with ``nu`` degrees of freedom is the Student-t
    standard deviation s sqrt(nu / (nu - 2)) (core.calibration ``_NU_MIN``), so
    error / sigma = t_nu sqrt((nu - 2) / nu), and with a Bonferroni split of
    ``false_alarm`` over the values the bound is

        z_max = t_nu^-1(1 - false_alarm / (2 n_values)) sqrt((nu - 2) / nu),

    the normal quantile when nu is infinite. The smallest nu of the result is
    used (the widest tails). A six-face on six faces has nu near 5: its bound is
    about 8, where a flat 4 sigma would call one correct batch slot in ten "off".
    """
    vals = [v for v in _numbers(dof) if math.isfinite(v)]
    nu = min(vals) if vals else math.inf
    q = 1.0 - false_alarm / (2.0 * max(int(n_values), 1))
    if not math.isfinite(nu) or nu > 1e6:
        return float(stats.norm.ppf(q))
    nu = max(nu, 2.5)
    return float(stats.t.ppf(q, nu) * math.sqrt((nu - 2.0) / nu))


def _step_records(proc: Procedure, caps) -> list[StepRecord]:
    """One slot's steps (``caps``: that slot's captures)."""
    by_step: dict[int, list] = {}
    for c in caps:
        by_step.setdefault(c.step_index, []).append(c)
    out = []
    for s in proc.plan:
        lst = by_step.get(s["index"], [])
        acc = [c for c in lst if c.status == "accepted"]
        pend = [c for c in lst if c.status == "pending"]
        shown = acc[-1] if acc else (pend[-1] if pend else None)
        status = "accepted" if acc else ("captured" if pend and pend[-1].passed else ("failed" if pend else "todo"))
        out.append(StepRecord(index=s["index"], label=s["label"], status=status, attempts=len(lst),
                              capture_id=shown.id if shown else None, checks=shown.checks if shown else [],
                              summary=shown.summary if shown else None))
    return out


def _batch_records(proc: Procedure, per_slot: list[list[StepRecord]]) -> list[StepRecord]:
    """The steps of a batch: a step is accepted when every active slot's is, failed when any slot's is."""
    if len(per_slot) == 1:
        return per_slot[0]
    out = []
    for s in proc.plan:
        recs = [r[s["index"]] for r in per_slot]
        st = {r.status for r in recs}
        status = ("accepted" if st == {"accepted"} else "failed" if "failed" in st else
                  "captured" if st <= {"accepted", "captured"} else "todo")
        out.append(StepRecord(index=s["index"], label=s["label"], status=status,
                              attempts=max((r.attempts for r in recs), default=0),
                              checks=[{**c, "slot": k} for k, r in enumerate(recs) for c in r.checks]))
    return out


def _slot_live(live: dict | None, index: int) -> dict | None:
    for one in (live or {}).get("slots") or []:
        if one.get("index") == index:
            return {k: v for k, v in one.items() if k != "index"}
    return None


def _slot_views(session, engine, proc: Procedure, rows, caps, live) -> tuple[list[SlotPublic], list]:
    """Every slot's public view, and each one's step records (for the procedure's own)."""
    capturing_now = set(slots.capturing(session, proc, rows)) if proc.state in ("positioning", "capturing") else set()
    latest = slots.latest_by_slot(caps, proc.step_index)
    views, records = [], []
    serials = repository.slot_serials(session, [proc.id]).get(proc.id, [])
    for row in rows:
        mine = [c for c in caps if c.slot_index == row.slot_index]
        rec = _step_records(proc, mine)
        if row.status != "dropped":
            records.append(rec)
        state = slots.slot_state(proc, row, latest.get(row.slot_index), row.slot_index in capturing_now)
        cap = latest.get(row.slot_index)
        result = row.result if row.result is not None and proc.state in ("awaiting_acceptance", "done") else None
        if result is not None and row.simulated:
            cmp = _truth_comparison(proc, result, engine.truth_of(row.imu_device, row.imu_serial))
            if cmp is not None:
                result = {**result, "simulator_truth": cmp}
        if row.status == "dropped":
            msg = f"Dropped by {row.dropped.get('by')}" + (f": {row.dropped['reason']}" if row.dropped.get("reason")
                                                          else "") + "."
        elif state == "failed" and row.error:
            msg = f"The calibration could not be computed: {row.error['message']}"
        elif cap is not None and state in ("captured", "failed"):
            failed = [c["detail"] for c in cap.checks if not c["passed"] and c.get("severity") != "warning"]
            msg = f"{cap.label} " + (f"failed: {'; '.join(failed)}." if failed else "captured; all checks passed.")
        elif row.calibration_id:
            msg = f"Stored as calibration #{row.calibration_id} (draft)."
        else:
            msg = ""
        done = sum(r.status == "accepted" for r in rec)
        views.append(SlotPublic(
            index=row.slot_index, serial=serials[row.slot_index] if row.slot_index < len(serials) else "?",
            imu=row.imu_device, imu_serial=row.imu_serial, simulated=row.simulated, state=state, status=row.status,
            live_url=f"/api/devices/{row.imu_device}/live", live=_slot_live(live, row.slot_index),
            checks=cap.checks if cap is not None else [], steps=rec,
            progress={"steps_done": int(done), "total": _n(proc)}, result=result, calibration_id=row.calibration_id,
            error=row.error, dropped=row.dropped, message=msg))
    return views, records or [views[0].steps]


def to_public(session: Session, engine, proc: Procedure, unit: Unit | None = None) -> ProcedurePublic:
    unit = unit or repository.unit_of(session, proc)
    caps = repository.capture_summaries(session, proc.id)
    rows = slots.of(session, proc)
    live = engine.live(proc.id) if proc.state in ACTIVE_STATES else None
    slot_views, per_slot = _slot_views(session, engine, proc, rows, caps, live)
    records = _batch_records(proc, per_slot)
    step = _step(proc)
    time_left = None
    if proc.state == "capturing" and live and live.get("captured_s") is not None:
        time_left = max(0.0, step["capture_s"] - live["captured_s"])
    elif proc.state == "capturing":
        time_left = step["capture_s"]
    remaining = 0.0
    if proc.state in ACTIVE_STATES:
        for s, rec in zip(proc.plan, records):
            if rec.status == "accepted":
                continue
            if s["index"] == proc.step_index:
                if proc.state == "capturing":
                    remaining += time_left or 0.0
                elif proc.state in ("awaiting_operator", "positioning") or rec.status == "failed":
                    remaining += s["capture_s"]
            else:
                remaining += s["capture_s"]
    done = sum(r.status == "accepted" for r in records)
    checks = []
    if proc.state in ("reviewing",):
        checks = records[proc.step_index].checks
    elif proc.state in ("awaiting_acceptance", "done") and proc.result is not None:
        checks = proc.result.get("checks", [])
    elif proc.state in ("awaiting_acceptance", "done") and len(rows) > 1:
        checks = [{**c, "slot": v.index} for v in slot_views if v.result for c in v.result.get("checks", [])]
    result = slot_views[0].result if len(rows) == 1 else None
    public_step = StepPublic(index=proc.step_index, total=_n(proc), label=step["label"],
                             instruction=step["instruction"], title=step.get("title", ""), face=step.get("face"),
                             case=step.get("case"), capture_s=step["capture_s"], revolutions=step.get("revolutions"),
                             attempt=proc.attempt, positioner=positioner(proc), mount=step.get("mount"),
                             heading=step.get("heading") or step["label"],
                             remount=step.get("remount"), reverse=step.get("reverse"))
    extra = {}
    if proc.kind == "thermal":
        extra["thermal"] = thermal_service.public_extra(session, engine, proc, live)
        extra["chamber"] = proc.chamber_device
        if extra["thermal"]["eta_s"] is not None:
            remaining = extra["thermal"]["eta_s"]
    return ProcedurePublic(
        id=proc.id, unit=unit.serial, kind=proc.kind, title=TITLES[proc.kind], state=proc.state, step=public_step,
        progress={"steps_done": int(done), "total": _n(proc), "fraction": done / _n(proc)},
        time_left_s=time_left, remaining_s=float(remaining), message=proc.message, error=proc.error,
        actions=_actions(proc, rows), checks=checks, steps=records, live=live, result=result,
        calibration_id=proc.calibration_id, imu=proc.imu_device, imu_serial=proc.imu_serial,
        simulated=proc.simulated, table=proc.table_device, capture_s=proc.capture_s, settle_s=proc.settle_s,
        rate_hz=proc.rate_hz, conditions=proc.conditions, created_by=proc.created_by, operator=proc.operator,
        created_at=proc.created_at, updated_at=proc.updated_at, finished_at=proc.finished_at,
        plan=[{k: s.get(k) for k in ("index", "label", "heading", "title", "face", "case", "capture_s", "revolutions",
                                     "mount", "remount", "setpoint_c", "soak", "trigger_c") if k in s or k not in
               ("setpoint_c", "soak", "trigger_c")} for s in proc.plan], batch=len(rows) > 1,
        retake_scope=slots.retake_scope(proc), slots=slot_views, **extra)


def _actions(proc: Procedure, rows) -> list[str]:
    """The actions of the state; "drop" while a batch of several has a slot to take out."""
    out = list(ACTIONS_BY_STATE[proc.state])
    if out and len(rows) > 1 and slots.active(rows):
        out.insert(len(out) - 1, "drop")
    return out

"""The thermal procedure's transitions, result and words (the state machine of service.py, thermal kind).

States are the other procedures' (service.py): ``awaiting_operator`` (put the
unit in the chamber, press Ready) -> ``positioning`` (the chamber goes to
the step's setpoint and the unit soaks; :mod:`.thermal_runner` decides when
it may capture) -> ``capturing`` -> the next step's ``positioning``, with no
operator in between: an overnight run goes on by itself.

* A capture that fails its checks is taken again automatically, up to
  :data:`.thermal_plan.MAX_ATTEMPTS` attempts; then the run goes on without
  that step (it shows as failed, and the fit uses the others).
* After the last step the fit (:func:`imulab.core.thermal.fit_thermal`) is
  computed and stored at once as a draft thermal calibration through the same
  code as ``POST /api/units/{serial}/thermal-calibrations``
  (:func:`imulab.app.calibrations.service.store`, same raw captures, same
  ``inputs_sha256``), so the verdict and its checks wait for the morning.
  If the fit cannot be computed the run stops in ``awaiting_acceptance`` with
  the reason; the operator retakes setpoints or aborts.
* The end (stored or aborted) sends the chamber to ``end_c``.
* A restart: ``positioning``/``capturing`` go back to ``positioning`` of the
  same step (service.resume_on_start), i.e. the current setpoint soaks again.
"""

from __future__ import annotations

import logging
import math
from datetime import datetime, timedelta, timezone

import numpy as np
from sqlalchemy.orm import Session

from ...core import earth
from ...core import thermal as core_thermal
from ...core.checks import Check
from ...core.errors import InputError
from ..audit.repository import record
from ..calibrations.service import RawCapture, store
from ..db import utcnow
from ..errors import Conflict
from ..idempotency import Idempotency
from . import detect, repository, slots, transitions
from .results import slot_conditions
from . import thermal_plan as tp
from .models import ACTIVE_STATES
from .transitions import SYSTEM, load, move

log = logging.getLogger("imulab.procedures")

TITLE = "thermal calibration (bias against temperature)"
STAGE_TEXT = {
    "ramping": "the chamber is moving to the setpoint",
    "soaking": "the unit is soaking at the setpoint",
    "settling": "waiting for the unit to be still",
    "capturing": "capturing",
    "waiting": "waiting",
}


def _where(proc, index: int | None = None) -> str:
    i = proc.step_index if index is None else index
    return f"Step {i + 1} of {len(proc.plan)} ({proc.plan[i]['label']})"


def positioner(proc) -> str:
    return "simulated chamber" if proc.simulated else "temperature chamber"


def awaiting_message(proc, prefix: str = "") -> str:
    th = proc.conditions["thermal"]
    first = proc.plan[0]
    return (f"{prefix}Put the unit in the chamber {first['title'].lower()} ({first['face']} up), connect its "
            f"cable, close the door and press Ready. The chamber then visits {len(th['setpoints_c'])} "
            f"temperatures ({', '.join(f'{v:g}' for v in th['setpoints_c'])} C) by itself; the result is stored "
            "at the end.")


def positioning_message(proc) -> str:
    step = proc.plan[proc.step_index]
    if step.get("trigger_c") is not None:
        return (f"{_where(proc)}: the chamber ramps towards {step['chamber_c']:g} C; the capture starts when the "
                f"unit reaches {step['trigger_c']:g} C.")
    if step.get("soak"):
        return (f"{_where(proc)}: the chamber goes to {step['chamber_c']:g} C; the capture starts once the unit "
                "has soaked (its temperature steady).")
    return f"{_where(proc)}: the fixture turns the unit {step['face']} up; the capture starts once it is still."


# ---------------------------------------------------------------- create
def _require_held(dm, drv, body, devices, resolved, field) -> None:
    """A simulated chamber heats only the simulated units put in it: refuse another (422 on the slot's IMU).

    Without this a thermal run on an IMU outside it would visit every setpoint while that IMU
    stays at one temperature, and fail only at the end. ``serve --simulate`` puts its GX3-25s and
    its simulated vehicle (every IMU instance) in the chamber (:meth:`SimulatedChamber.holds`).
    """
    if getattr(drv, "imus", None) is None or not getattr(drv, "simulated", False):
        return  # a real chamber: the operator puts the unit in it
    inside = [d["id"] for d in devices if d["kind"] == "imu" and drv.holds(dm.simulator(d["id"]))]
    for i, r in enumerate(resolved):
        imu = r.device["id"]
        if drv.holds(dm.simulator(imu)):
            continue
        name = "chamber" if len(resolved) == 1 else field(i, "imu")
        raise InputError(name, f"the simulated chamber {body.chamber} does not hold the IMU {imu}: it heats "
                               f"only {', '.join(inside) or 'no unit'}, so {imu} would stay at one "
                               "temperature. Run the thermal procedure on a unit in that chamber")


def _thermal_settings(body, chamber: dict, dev: dict) -> dict:
    mode = body.mode or "setpoints"
    faces = list(body.faces or ["-z"])
    if len(set(faces)) != len(faces):
        raise InputError("faces", "a face is listed twice; give each face once")
    pts = [float(v) for v in body.setpoints_c]
    if any(not math.isfinite(v) for v in pts):
        raise InputError("setpoints_c", "every setpoint must be a finite number of degrees C")
    lo, hi = chamber.get("min_c"), chamber.get("max_c")
    for k, v in enumerate(pts):
        if lo is not None and not (lo <= v <= hi):
            raise InputError(f"setpoints_c[{k}]", f"{v:g} C is outside the chamber's {lo:g}..{hi:g} C")
    if max(pts) - min(pts) < core_thermal.MIN_RANGE_C:
        raise InputError("setpoints_c", f"the setpoints span {max(pts) - min(pts):g} C; the fit needs at least "
                                        f"{core_thermal.MIN_RANGE_C:g} C (spread them over the unit's operating "
                                        "range)")
    if any(abs(a - b) < 1e-9 for a, b in zip(pts[:-1], pts[1:])):
        raise InputError("setpoints_c", "two consecutive setpoints are equal; give each temperature once")
    ramp = float(body.ramp_c_min if body.ramp_c_min is not None else tp.DEFAULT_RAMP_C_MIN)
    max_ramp = chamber.get("max_ramp_c_min")
    if max_ramp is not None and ramp > max_ramp:
        raise InputError("ramp_c_min", f"{ramp:g} C/min is faster than this chamber ramps ({max_ramp:g} C/min)")
    if mode == "ramp":
        if len(faces) > 1:
            raise InputError("faces", "a ramp is captured on one face; give one face (or use mode setpoints)")
        if ramp > tp.MAX_RAMP_CAPTURE_C_MIN:
            raise InputError("ramp_c_min", f"a ramp captured on the way is at most {tp.MAX_RAMP_CAPTURE_C_MIN:g} "
                                           "C/min (faster, the sensor lags its temperature reading); give a slower "
                                           "ramp or use mode setpoints")
    elif body.ramp_step_c is not None:
        raise InputError("ramp_step_c", "only a ramp takes a ramp step (ramp_step_c); leave it out, or choose the ramp mode")
    if len(faces) > 1 and not dev.get("simulated"):
        raise InputError("faces", "the workbench cannot turn a unit inside a closed chamber; give one face (a "
                                  "simulated unit's fixture can turn it)")
    return {"mode": mode, "setpoints_c": pts, "faces": faces, "ramp_c_min": ramp,
            "ramp_step_c": float(body.ramp_step_c or tp.DEFAULT_RAMP_STEP_C),
            "soak_window_s": float(body.soak_window_s or tp.DEFAULT_SOAK_WINDOW_S),
            "soak_rate_c_min": float(body.soak_rate_c_min or tp.DEFAULT_SOAK_RATE_C_MIN),
            "max_soak_s": float(body.max_soak_s or tp.DEFAULT_MAX_SOAK_S),
            "end_c": float(body.end_c if body.end_c is not None else tp.DEFAULT_END_C),
            "chamber": chamber["id"], "chamber_model": chamber.get("model")}


def create(session: Session, engine, pairs, body, principal, idem: Idempotency | None = None, *, render,
           field=slots.one_slot_field):
    """Start a thermal procedure of the (serial, imu) ``pairs`` (a chamber full of boards): the rendered 201 answer.

    ``render(session, engine, proc, unit)`` is the procedure's public view
    (:func:`.service.to_public`, handed in: service builds on this module).
    """
    idem = idem or Idempotency()
    idem.lookup(session)
    repository.begin_write(session)
    idem.claim(session)
    resolved = slots.resolve(session, engine, pairs, field)
    unit, dev = resolved[0].unit, resolved[0].device
    if body.table is not None:
        raise InputError("table", "a thermal procedure uses no rate table; leave table out")
    dm = engine.devices
    devices = dm.devices() if dm is not None else []
    chambers = [d["id"] for d in devices if d["kind"] == "chamber"]
    if body.chamber is None:
        raise InputError("chamber", f"a thermal procedure needs a temperature chamber; give chamber "
                                    f"({', '.join(chambers) or 'none connected'})")
    try:
        cdev = dm.get(body.chamber)
    except KeyError:
        cdev = None
    if cdev is None or cdev["kind"] != "chamber":
        what = "is not connected" if cdev is None else f"is a {cdev['kind']}, not a temperature chamber"
        raise InputError("chamber", f"{body.chamber!r} {what} (chambers: {', '.join(chambers) or 'none'})")
    if dev.get("simulated") and not cdev.get("simulated"):
        raise InputError("chamber", f"{dev['id']} is simulated: only a simulated chamber heats it; give a simulated "
                                    "chamber")
    if body.setpoints_c is None:
        raise InputError("setpoints_c", "give the chamber setpoints in order, C (e.g. [-10, 5, 20, 35, 50])")
    drv = dm.chamber(body.chamber)
    _require_held(dm, drv, body, devices, resolved, field)
    cinfo = {**cdev, "min_c": float(drv.min_c), "max_c": float(drv.max_c),
             "max_ramp_c_min": float(drv.max_ramp_c_min)}
    settings = _thermal_settings(body, cinfo, dev)
    for dev_id, fld in ((body.chamber, "chamber"),):
        busy = repository.active_on_device(session, dev_id)
        if busy is not None:
            raise Conflict(f"{fld} {dev_id} is in use by procedure {busy.id} ({busy.kind}, {busy.state}, step "
                           f"{busy.step_index + 1} of {len(busy.plan)}); finish or abort it first")
    capture_s = float(body.capture_s if body.capture_s is not None else tp.DEFAULT_CAPTURE_S)
    rate_hz = float(dev["rate_hz"])
    # The fit averages blocks of block_s; at least 4 per capture so each setpoint shows its spread.
    block_s = float(min(10.0, capture_s / 4.0))
    if capture_s * rate_hz < 40:
        raise InputError("capture_s", f"{capture_s:g} s at {rate_hz:g} Hz is {capture_s * rate_hz:.0f} samples; "
                                      f"capture at least {40 / rate_hz:g} s")
    settings["block_s"] = block_s
    # Chamber seconds per real second (a simulated chamber's speed-up; the unit's lags run as fast).
    settings["speed"] = float(getattr(drv, "speed", 1.0) or 1.0)
    settings["chunk_s"] = float(max(core_thermal_chunk_s(capture_s), 1.0))
    if settings["mode"] == "ramp":
        plan = tp.ramp_plan(settings["setpoints_c"], settings["faces"][0], capture_s, settings["ramp_step_c"])
    else:
        plan = tp.setpoint_plan(settings["setpoints_c"], settings["faces"], capture_s)
    gravity, gsource = earth.resolve_gravity(body.gravity, body.latitude_deg, body.altitude_m)
    ce = f"Temperature chamber: {cdev.get('model') or 'chamber'}, device {cdev['id']}"
    ce += " (SIMULATED)" if cdev.get("simulated") else ""
    used = [[*transitions.equipment(r.device, None), ce] for r in resolved]
    conditions = {"gravity": gravity, "gravity_source": gsource, "latitude_deg": body.latitude_deg,
                  "altitude_m": body.altitude_m, "gravity_given": body.gravity, "equipment": used[0],
                  "equipment_by_slot": used, "thermal": settings}
    now = utcnow()
    proc = repository.add(
        session, unit_id=unit.id, kind="thermal", state="awaiting_operator", imu_device=dev["id"],
        imu_serial=dev.get("serial"), imu_model=dev.get("model") or "", simulated=bool(dev.get("simulated")),
        table_device=None, chamber_device=body.chamber, capture_s=capture_s, settle_s=float(body.settle_s),
        rate_hz=rate_hz, plan=plan, step_index=0, attempt=1, message="", error=None, conditions=conditions,
        result=None, calibration_id=None, created_by=principal.name, operator=principal.name, created_at=now,
        updated_at=now, state_changed_at=now)
    slots.add_all(session, proc, resolved)
    proc.message = awaiting_message(proc)
    detail = {"kind": "thermal", "imu": dev["id"], "imu_serial": proc.imu_serial, "chamber": body.chamber,
              "capture_s": capture_s, "rate_hz": rate_hz, "mode": settings["mode"],
              "setpoints_c": settings["setpoints_c"], "faces": settings["faces"],
              "slots": [{"serial": r.serial, "imu": r.device["id"], "imu_serial": r.device.get("serial")}
                        for r in resolved]}
    repository.add_event(session, procedure_id=proc.id, at=now, actor=principal.name, action="create",
                         from_state=None, to_state=proc.state, step_index=0, attempt=1, detail=detail)
    for i, r in enumerate(resolved):
        record(session, principal, "procedure.create", "procedure", proc.id, unit_serial=r.serial,
               detail={**detail, "imu": r.device["id"], "imu_serial": r.device.get("serial"), "slot": i})
    session.flush()
    response = idem.commit(session, render(session, engine, proc, unit), 201)
    try:
        engine.notify(proc)
    except Exception:
        log.exception("procedure %s: notify failed", proc.id)
    return response


def core_thermal_chunk_s(capture_s: float) -> float:
    """Chunks of the fit: one per capture (a capture is one point of bias(T) with its own wander)."""
    return float(capture_s) + 1.0


# ---------------------------------------------------------------- automatic transitions (runner thread)
def positioned(factory, engine, procedure_id: int, key: tuple, info: dict) -> bool:
    with engine.lock(procedure_id), factory() as s:
        proc = load(s, procedure_id, for_update=True)
        if (proc.state, proc.step_index, proc.attempt) != key:
            return False
        step = proc.plan[proc.step_index]
        note = " (the soak took longer than allowed; capturing anyway)" if info.get("soak_timeout") else ""
        move(s, proc, "capturing", actor=SYSTEM, action="positioned",
             message=f"{_where(proc)}: capturing {step['capture_s']:g} s at "
                     f"{_fmt(info.get('imu_c'))} C{note}. Keep the chamber closed.",
             detail={k: info.get(k) for k in ("soak_s", "soak_timeout", "unit_rate_c_min", "air_c", "imu_c")})
        s.commit()
        engine.notify(proc)
    return True


def _fmt(v, nd=1) -> str:
    return "?" if v is None or not math.isfinite(float(v)) else f"{float(v):.{nd}f}"


def capture_checks(proc, step: dict, samples: np.ndarray, missing: int, info: dict, limits) -> tuple[list, dict]:
    """The six-face rules on the capture (face, stillness, drift, continuity) plus temperature and soak."""
    accel, gyro, temp = samples[:, 1:4], samples[:, 4:7], samples[:, 7]
    checks, summary = detect.step_checks("six-face", {"label": step["label"], "face": step["face"]}, accel, gyro,
                                         missing=missing, expected=int(samples.shape[0] + missing), limits=limits)
    known = bool(np.all(np.isfinite(temp)))
    checks.append(Check("temperature", known, "the unit reported its temperature throughout the capture" if known
                        else "the unit did not report its temperature (0xD1); check the unit and its firmware",
                        subject=step["label"]).to_dict())
    if step.get("soak"):
        timeout = bool(info.get("soak_timeout"))
        rate = info.get("unit_rate_c_min")
        th = proc.conditions["thermal"]
        checks.append(Check(
            "soak", not timeout,
            (f"the unit soaked: temperature rate {_fmt(rate, 3)} C/min over {th['soak_window_s'] / 60:g} min "
             f"(limit {th['soak_rate_c_min']:g})") if not timeout else
            (f"the unit did not soak within {th['max_soak_s'] / 3600:g} h (rate {_fmt(rate, 3)} C/min, limit "
             f"{th['soak_rate_c_min']:g}); captured anyway, the point may sit off the curve"),
            subject=step["label"], value=None if rate is None else float(rate), limit=th["soak_rate_c_min"],
            severity="warning").to_dict())
    g = proc.conditions["gravity"]
    up = np.asarray(core_thermal.FACE_UP[step["face"]])
    bias = np.concatenate([accel.mean(axis=0) - g * up, gyro.mean(axis=0)])
    summary["thermal"] = {"temperature_c": float(np.nanmean(temp)) if known else None,
                          "temperature_range_c": [float(np.nanmin(temp)), float(np.nanmax(temp))] if known else None,
                          "bias": bias.tolist(), "face": step["face"],
                          **{k: info.get(k) for k in ("soak_s", "soak_timeout", "unit_rate_c_min", "air_c")}}
    return checks, summary


def _given_up(caps, index: int, slot_index: int | None = None) -> bool:
    """The step is over for the slot (of ``caps``' only slot when None): accepted, or failed MAX_ATTEMPTS times."""
    mine = [c for c in caps if c.step_index == index and (slot_index is None or c.slot_index == slot_index)]
    if any(c.status == "accepted" for c in mine):
        return True
    return bool(mine) and max(c.attempt for c in mine) >= tp.MAX_ATTEMPTS and not mine[-1].passed


def _next_index(session, proc, rows) -> int | None:
    """The first step some active slot is not over with."""
    caps = repository.capture_summaries(session, proc.id)
    live = [r.slot_index for r in slots.active(rows)]
    for i in range(len(proc.plan)):
        if not all(_given_up(caps, i, k) for k in live):
            return i
    return None


def captured(factory, engine, procedure_id: int, key: tuple, taken: dict) -> bool:
    """A capture ended: store each slot's; go on to the next step, take the failed slots again, or finish.

    ``taken``: slot index -> (samples with the temperature column, missing, started_at, soak info).
    """
    finished = None
    with engine.lock(procedure_id), factory() as s:
        proc = load(s, procedure_id, for_update=True)
        if (proc.state, proc.step_index, proc.attempt) != ("capturing", key[1], key[2]):
            return False
        step = proc.plan[proc.step_index]
        rows = slots.of(s, proc)
        many = len(rows) > 1
        failed_caps, fails, ids, n = [], [], [], 0
        for i, (samples, missing, started_at, info) in sorted(taken.items()):
            if rows[i].status != "active":
                continue  # dropped while capturing
            checks, summary = capture_checks(proc, step, samples, missing, info, engine.limits)
            ok = detect.passed(checks)
            cap = repository.add_capture(s, procedure_id=proc.id, slot_index=i, step_index=proc.step_index,
                                         attempt=proc.attempt, label=step["label"], rate_hz=proc.rate_hz,
                                         samples=samples, missing=missing, summary=summary, checks=checks,
                                         passed=ok, started_at=started_at)
            ids.append(cap.id)
            n += int(samples.shape[0])
            if ok:
                cap.status = "accepted"
            else:
                failed_caps.append(cap)
                why = "; ".join(c["detail"] for c in checks if not c["passed"] and c.get("severity") != "warning")
                fails.append((f"slot {i} ({repository.unit_serial(s, rows[i].unit_id)}): " if many else "") + why)
        where = _where(proc)
        move(s, proc, "reviewing", actor=SYSTEM, action="captured",
             message=f"{where} captured." if not fails else f"{where} failed: {' | '.join(fails)}.",
             detail={"passed": not fails, "n_samples": n,
                     **({"capture_ids": ids} if many else {"capture_id": ids[0] if ids else None})})
        s.flush()
        if fails and proc.attempt < tp.MAX_ATTEMPTS:
            again = failed_caps if slots.retake_scope(proc) == "failed" else [
                c for c in repository.capture_summaries(s, proc.id) if c.step_index == proc.step_index
                and c.status != "retaken"]
            for c in again:
                c.status = "retaken"
            s.flush()
            transitions.go_positioning(s, proc, proc.step_index, positioning_message, actor=SYSTEM, action="retake",
                                       note=f"{where} failed ({' | '.join(fails)}); taking it again "
                                            f"(attempt {proc.attempt + 1} of {tp.MAX_ATTEMPTS}). ")
        else:
            note = f"{where} captured. " if not fails else (
                f"{where} failed {tp.MAX_ATTEMPTS} times ({' | '.join(fails)}); going on without it. ")
            nxt = _next_index(s, proc, rows)
            if nxt is None:
                finished = finish(s, engine, proc, note=note)
            else:
                transitions.go_positioning(s, proc, nxt, positioning_message, actor=SYSTEM, action="next", note=note)
        s.commit()
        engine.notify(proc, place=False)
        if proc.state in ("done", "aborted"):
            engine.release(proc)
    return finished is not False


# ---------------------------------------------------------------- result
def _segments(session, proc, slot_index: int = 0):
    """A slot's accepted captures in plan order: core segments and the raw captures as the REST endpoint stores them."""
    caps = {c.step_index: c for c in repository.captures(session, proc.id, slot_index) if c.status == "accepted"}
    segs, raw, used = [], [], []
    for i in range(len(proc.plan)):
        c = caps.get(i)
        if c is None:
            continue
        x = repository.samples(c)
        face = proc.plan[i]["face"]
        segs.append(core_thermal.ThermalSegment(np.ascontiguousarray(x[:, 1:7]), np.ascontiguousarray(x[:, 7]), face))
        # the same label, columns and units as POST .../thermal-calibrations (calibrations.service.prepare_thermal)
        raw.append(RawCapture(f"thermal{len(raw)}{face}", np.column_stack([x[:, 7], x[:, 1:7]]), "C,m/s^2,rad/s",
                              proc.rate_hz))
        used.append(i)
    return segs, raw, used


def compute(session, proc, row=None, n_slots: int = 1) -> tuple[dict, list[RawCapture], dict]:
    """One slot's fit (``row``; None: slot 0) from its accepted captures."""
    th = proc.conditions["thermal"]
    segs, raw, used = _segments(session, proc, 0 if row is None else row.slot_index)
    if not segs:
        raise InputError("segments", "no setpoint was captured successfully")
    g = proc.conditions["gravity"]
    # The rate limit is per minute of chamber time: a simulated chamber at speed S moves the
    # temperature (and the unit's lags) S times faster per sample than the physics it stands for.
    speed = float(th.get("speed", 1.0))
    fit = core_thermal.fit_thermal(segs, proc.rate_hz, block_s=th["block_s"], chunk_s=th["chunk_s"], gravity=g,
                                   max_rate_c_min=1.0 * speed)
    result = fit.to_dict()
    result["method"] = "thermal-polynomial"
    if speed != 1.0:
        result["checks"] = [_in_chamber_time(c, speed) if c["name"] == "temperature_rate" else c
                            for c in result["checks"]]
    missed = [proc.plan[i]["label"] for i in range(len(proc.plan)) if i not in used]
    result["checks"].append(Check("setpoints", not missed,
                                  f"{len(used)} of {len(proc.plan)} steps captured" +
                                  (f"; missing: {', '.join(missed)}" if missed else ""),
                                  value=float(len(used)), limit=float(len(proc.plan)),
                                  severity="warning").to_dict())
    cond = proc.conditions
    own = slot_conditions(proc, row, n_slots)
    conditions = {"rate_hz": proc.rate_hz, "accel_units": "m/s^2", "gyro_units": "rad/s", "gravity": g,
                  "gravity_source": cond["gravity_source"], "latitude_deg": cond.get("latitude_deg"),
                  "altitude_m": cond.get("altitude_m"), "faces": [s.face for s in segs], "reference_c": None,
                  "block_s": th["block_s"], "chunk_s": th["chunk_s"], "max_order": core_thermal.MAX_ORDER,
                  "order": None, "result_units": "SI", **own, "chamber": proc.chamber_device,
                  "setpoints_c": th["setpoints_c"], "mode": th["mode"],
                  "procedure": f"guided thermal procedure #{proc.id} (imulab)"
                               + (f", slot {own['batch']['slot']} of {n_slots}" if n_slots > 1 else "")
                               + f", {th['mode']} {', '.join(f'{v:g}' for v in th['setpoints_c'])} C, "
                                 f"{len(proc.plan)} captures of {proc.capture_s:g} s, operator {proc.operator}"}
    return result, raw, conditions


def _in_chamber_time(check: dict, speed: float) -> dict:
    """The temperature-rate check of a sped-up simulated chamber, stated per minute of chamber time."""
    rate = float(check["value"]) / speed
    limit = float(check["limit"]) / speed
    return {**check, "value": rate, "limit": limit,
            "detail": f"fastest temperature change {rate:.3f} C/min of chamber time (limit {limit:g} C/min; the "
                      f"simulated chamber runs {speed:g} times faster than real time); faster ramps let the sensor "
                      "lag its temperature sensor"}


def finish(session, engine, proc, *, note: str = "") -> bool:
    """Every step done: fit and store each slot's (done), or stop with the reason (awaiting_acceptance).

    A slot whose fit cannot be computed is not stored and shows its error; the
    others are. Not committed.
    """
    proc.step_index = len(proc.plan) - 1
    rows = slots.of(session, proc)
    live = slots.active(rows)
    fits = {}
    for row in live:
        try:
            fits[row.slot_index] = compute(session, proc, row, len(rows))
            row.error = None
        except InputError as e:
            row.result, row.error = None, e.to_dict()
    if not fits:
        err = live[0].error if live else {"field": "slots", "message": "no slot is left"}
        proc.error = err
        proc.result = None
        move(session, proc, "awaiting_acceptance", actor=SYSTEM, action="finish",
             message=f"{note}The thermal calibration could not be computed: {err['message']}. Retake setpoints or "
                     "abort.", detail={"error": err})
        return False
    principal = _Actor(proc.created_by)
    stored, failed_n, warned_n = [], 0, 0
    for row in live:
        if row.slot_index not in fits:
            continue
        result, raw, conditions = fits[row.slot_index]
        unit = repository.unit_of_slot(session, row, for_update=True)
        cal = store(session, unit, kind="thermal", result=result, conditions=conditions, raw=raw, principal=principal)
        session.flush()
        row.calibration_id, row.result, row.status = cal.id, result, "done"
        stored.append((unit, cal))
        failed_n += any(not c["passed"] and c.get("severity") != "warning" for c in result["checks"])
        warned_n += any(not c["passed"] and c.get("severity") == "warning" for c in result["checks"])
        record(session, principal, "procedure.accept", "procedure", proc.id, unit_serial=unit.serial,
               detail={"calibration_id": cal.id, "kind": "thermal", "slot": row.slot_index})
    at = datetime.now(timezone.utc).strftime("%H:%M UTC")
    proc.error = None
    if len(rows) == 1:
        unit, cal = stored[0]
        proc.calibration_id, proc.result = cal.id, rows[0].result
        failed = [c for c in proc.result["checks"] if not c["passed"] and c.get("severity") != "warning"]
        warned = [c for c in proc.result["checks"] if not c["passed"] and c.get("severity") == "warning"]
        verdict = ("All checks passed" if not failed and not warned else
                   f"{len(failed)} check(s) failed" if failed else f"all checks passed, {len(warned)} warning(s)")
        msg = (f"{note}Finished at {at}. {verdict}. Stored as thermal calibration #{cal.id} (revision "
               f"{cal.revision}, draft); a supervisor approves it on the calibration page.")
        detail = {"calibration_id": cal.id, "passed": not failed}
    else:
        unstored = [r for r in live if r.slot_index not in fits]
        msg = (f"{note}Finished at {at}. Stored {len(stored)} thermal calibrations (drafts): "
               + ", ".join(f"{u.serial} #{c.id}" for u, c in stored)
               + (f"; {failed_n} with failed checks" if failed_n else "")
               + (f"; not computed for {', '.join(f'slot {r.slot_index}' for r in unstored)}" if unstored else "")
               + ". A supervisor approves them on the calibration pages.")
        detail = {"calibration_ids": [c.id for _, c in stored], "passed": not failed_n and not unstored}
    move(session, proc, "done", actor=SYSTEM, action="finish", message=msg, detail=detail)
    return True


class _Actor:
    """Who stored an automatically finished run: the person who started it (``created_by``), acting
    through the workbench (no token of theirs is involved)."""

    def __init__(self, name: str):
        self.name = name
        self.role = SYSTEM
        self.token_id = None
        self.user_id = None


# ---------------------------------------------------------------- reading
def public_extra(session, engine, proc, live: dict | None) -> dict:
    """The ``thermal`` block of GET /api/procedures/{id}: settings, stage, points, ETA."""
    th = proc.conditions["thermal"]
    caps = repository.capture_summaries(session, proc.id)
    points = []
    for c in caps:
        t = (c.summary or {}).get("thermal")
        if c.status in ("accepted", "pending") and t and t.get("temperature_c") is not None:
            points.append({"step": c.step_index, "slot": c.slot_index, "label": c.label,
                           "accepted": c.status == "accepted",
                           "temperature_c": t["temperature_c"], "bias": t["bias"], "face": t.get("face")})
    measured = [((c.summary or {}).get("thermal") or {}).get("soak_s") for c in caps
                if c.status == "accepted" and proc.plan[c.step_index].get("soak") and c.step_index > 0
                and c.slot_index == 0]
    soak_est = tp.soak_estimate_s(measured)
    live = live or {}
    speed = float(live.get("speed") or th.get("speed") or 1.0)
    eta = None
    if proc.state in ACTIVE_STATES and proc.state != "awaiting_acceptance":
        mine = [c for c in caps if c.slot_index == 0]
        todo = {i for i in range(len(proc.plan)) if not _given_up(mine, i)}
        soak = live.get("soak") or {}
        air = (live.get("chamber") or {}).get("air_c")
        eta = tp.eta_s(proc.plan, current=proc.step_index, todo=todo, state=proc.state, start_c=air,
                       ramp_c_min=th["ramp_c_min"], speed=speed, soak_s=soak_est,
                       elapsed_s=float(soak.get("elapsed_s") or 0.0), captured_s=float(live.get("captured_s") or 0.0))
    end = (datetime.now(timezone.utc) + timedelta(seconds=eta)).isoformat() if eta is not None else None
    stage = live.get("stage")
    return {"mode": th["mode"], "setpoints_c": th["setpoints_c"], "faces": th["faces"],
            "ramp_c_min": th["ramp_c_min"], "soak_window_s": th["soak_window_s"],
            "soak_rate_c_min": th["soak_rate_c_min"], "max_soak_s": th["max_soak_s"], "end_c": th["end_c"],
            "chamber": proc.chamber_device, "stage": stage, "stage_text": STAGE_TEXT.get(stage or "", ""),
            "eta_s": eta, "estimated_end": end, "soak_estimate_s": soak_est, "speed": speed, "points": points}


def truth_comparison(proc, result: dict | None, truth: dict | None) -> dict | None:
    """Simulated unit: the fitted bias(T) against the simulator's, over the calibrated range.

    Compared is the change of bias with temperature, ``b(T) - b(T0)``, per
    axis: the constant part seen on a face also holds the face's scale and
    misalignment (accelerometer) and the g-sensitivity and Earth rate (gyro),
    which a six-face and a rate-table calibration determine. The true
    accelerometer change adds the scale change on the face's axis
    (``sa(T) g u``) when the simulator reports it. ``z`` is the error over
    the stated 1-sigma band of b(T) (conservative for a change).
    """
    if truth is None or result is None or "thermal" not in truth:
        return None
    r = result
    th = truth["thermal"]
    lo, hi = r["range_c"]
    grid = np.linspace(lo, hi, 21)
    t0 = float(r["reference_c"])
    est = core_thermal.poly_eval(np.vstack([r["accel"]["bias_poly"], r["gyro"]["bias_poly"]]), grid - t0)
    est = est - core_thermal.poly_eval(np.vstack([r["accel"]["bias_poly"], r["gyro"]["bias_poly"]]), [0.0])
    tr = core_thermal.poly_eval(np.vstack([th["accel_bias_poly"], th["gyro_bias_poly"]]), grid - th["reference_c"])
    tr = tr - core_thermal.poly_eval(np.vstack([th["accel_bias_poly"], th["gyro_bias_poly"]]),
                                     [t0 - th["reference_c"]])
    faces = set(proc.conditions.get("thermal", {}).get("faces") or ["-z"])
    if th.get("accel_scale_poly") is not None and len(faces) == 1:
        up = np.asarray(core_thermal.FACE_UP[next(iter(faces))])
        g = proc.conditions["gravity"]
        sp = np.asarray(th["accel_scale_poly"], dtype=float)
        d = core_thermal.poly_eval(sp, grid - th["reference_c"]) - core_thermal.poly_eval(sp, [t0 - th["reference_c"]])
        tr[:, :3] += d * g * up[None, :]
    err = est - tr
    sig = np.asarray(r["curve"]["sigma"], dtype=float)
    sig = np.array([np.interp(grid, r["curve"]["temperature_c"], sig[:, i]) for i in range(6)]).T
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sig > 0, err / sig, np.nan)
    span_true = np.ptp(tr, axis=0)
    resid_ptp = np.ptp(err, axis=0)
    return {"sensor": "thermal", "channels": list(core_thermal.CHANNELS), "temperature_c": grid.tolist(),
            "truth_change": tr.tolist(), "error": err.tolist(),
            "max_abs_error": np.max(np.abs(err), axis=0).tolist(),
            "true_variation": span_true.tolist(), "residual_variation": resid_ptp.tolist(),
            "residual_fraction": [float(a / b) if b > 0 else None for a, b in zip(resid_ptp, span_true)],
            "max_abs_z": float(np.nanmax(np.abs(z))) if np.isfinite(z).any() else None,
            "max_abs_z_per_channel": [float(np.nanmax(np.abs(z[:, i]))) if np.isfinite(z[:, i]).any() else None
                                      for i in range(6)]}

"""Vehicle use cases: read a flight controller's parameters; write an approved calibration and verify it.

The write (:func:`apply`), in order, so that nothing is left half-applied without saying so:

1. refuse before touching the vehicle: a calibration that is not the approved one in force,
   a device that is not a vehicle carrying the calibrated unit, parameters the vehicle lacks;
2. read every parameter's present value from the vehicle (``previous``: what undoes the write);
3. PARAM_SET each (retried until the vehicle answers with the value it now holds);
4. read every one back (PARAM_REQUEST_READ) and compare with the parameter type's precision
   (:func:`imulab.devices.mavproto.same_value`);
5. a refused or changed value: the parameters that took are written back to ``previous``, and
   the answer is 409 naming what did not take; a link lost on the way: 409 with ``previous`` for
   the rollback, never a success.

Every attempt that reached the vehicle is kept (``vehicle_writes``) with an audit entry
``calibration.apply``: who wrote what to which vehicle. :mod:`.undo` writes ``previous`` back
through :func:`write` too.
"""

from __future__ import annotations

import logging
import threading
from contextlib import contextmanager
from typing import NamedTuple

from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from ...core.errors import InputError
from ...devices.errors import DeviceError
from ..audit.repository import record as audit
from ..calibrations import service as calibrations
from ..db import utcnow
from ..errors import Conflict, NotFound
from . import params as vparams
from .compose import compose
from .models import VehicleWrite

log = logging.getLogger("imulab.vehicles")

_locks: dict[int, threading.Lock] = {}
_locks_mu = threading.Lock()


def vehicle(devices, device_id: str, field: str = "device"):
    """(vehicle link, its device dict) for a vehicle id or one of its IMU instances' ids."""
    try:
        d = devices.get(device_id)
    except KeyError:
        raise NotFound(f"device {device_id!r}") from None
    if d["kind"] == "imu" and d.get("vehicle"):
        return vehicle(devices, d["vehicle"], field)
    if d["kind"] != "vehicle":
        vehicles = [x["id"] for x in devices.devices() if x["kind"] == "vehicle"]
        raise InputError(field, f"{device_id} is a {d['kind']}, not a vehicle (flight controller); vehicles "
                                f"connected: {', '.join(vehicles) or 'none'}")
    return devices.stream(d["id"]), d


def parameters(devices, device_id: str, refresh: bool = False) -> dict:
    """``{NAME: value}`` of a vehicle (as last heard; ``refresh`` reads the whole list again)."""
    link, _ = vehicle(devices, device_id, "device_id")
    if refresh:
        try:
            return link.fetch_parameters()
        except DeviceError as e:
            raise Conflict(f"the parameters of {device_id} could not be read: {e.message}") from None
    return {k: v for k, (v, _) in sorted(link.params.items())}


def _lock(link) -> threading.Lock:
    with _locks_mu:
        return _locks.setdefault(id(link), threading.Lock())


def refuse(message: str, **extra) -> JSONResponse:
    return JSONResponse(status_code=409, content={"detail": {"msg": message, **extra}})


def apply(session: Session, devices, calibration_id: int, device_id: str, principal):
    """Write calibration ``calibration_id`` into vehicle ``device_id`` (see the module docstring)."""
    cal, unit = calibrations.get(session, calibration_id)
    if cal.status != "approved":
        why = ("a draft: a supervisor approves it first" if cal.status == "draft" else
               "superseded by a newer approved revision; write that one")
        raise Conflict(f"calibration {calibration_id} is {why}. Only the approved calibration in force is "
                       "written into a vehicle")
    link, vdev = vehicle(devices, device_id)
    require_streaming(link, vdev)
    imu = next((i for i in link.imus if i.serial == unit.serial), None)
    if imu is None:
        have = ", ".join(f"{i.link_id} (unit {i.serial})" for i in link.imus) or "none"
        raise InputError("device", f"calibration {calibration_id} is of unit {unit.serial}, which is not an IMU of "
                                   f"vehicle {vdev['id']} (its IMUs: {have}); give the vehicle that carries it")
    autopilot = link.autopilot
    try:
        base = vparams.export_parameters(session, calibration_id, autopilot)
    except InputError as e:  # the export refuses values the firmware would not accept
        raise InputError("calibration", e.message) from None
    wanted = vparams.for_instance(base, autopilot, cal.kind, imu.index, imu.device_id)
    # The constant counted once with what the vehicle holds already (compose.py, docs/vehicles.md §3.1).
    wanted = compose(wanted, autopilot=autopilot, kind=cal.kind, index=imu.index, sensor_id=imu.device_id,
                     present={k: v for k, (v, _) in link.params.items()},
                     thermal=cal.parameters if cal.kind == "thermal" else None,
                     temperature_c=_static_temperature(cal, imu))
    require_parameters(link, vdev, [n for n, _ in wanted],
                        f"Is its firmware the {autopilot} the vehicle reports, and IMU {imu.index} enabled?")
    with held(link, vdev):
        previous = read_present(link, vdev, [n for n, _ in wanted])
        return write(session, link, vdev, Target(cal, unit, imu.link_id, imu.index), wanted, previous, principal)


class Target(NamedTuple):
    """What a write belongs to: the calibration, its unit, the IMU instance; ``undoes`` the write it undoes."""

    cal: object
    unit: object
    imu_id: str
    instance: int | None
    undoes: int | None = None


def require_streaming(link, vdev) -> None:
    if link.status != "streaming":
        raise Conflict(f"vehicle {vdev['id']} is {link.status} ({link.message or 'no message'}); nothing was "
                       "written. Check its cable or radio and try again")


def require_parameters(link, vdev, names: list[str], hint: str) -> None:
    missing = [n for n in names if n not in link.params]
    if missing:
        raise Conflict(f"vehicle {vdev['id']} ({link.autopilot_label} {link.firmware or ''}) has no parameter "
                       f"{', '.join(missing)}; nothing was written. {hint}")


@contextmanager
def held(link, vdev):
    """The vehicle's write lock (one write at a time per link), or a 409 while another write runs."""
    lock = _lock(link)
    if not lock.acquire(blocking=False):
        raise Conflict(f"a calibration is being written to vehicle {vdev['id']} now; wait for it to finish")
    try:
        yield
    finally:
        lock.release()


def _static_temperature(cal, imu) -> float | None:
    """The die temperature a six-face / gyro calibration was measured at: its record's, else the IMU's now."""
    if cal.kind == "thermal":
        return None
    t = (cal.conditions or {}).get("temperature_c")
    if t is None and imu.temperature:
        t = imu.temperature.get("imu_c")
    return None if t is None else float(t)


def read_present(link, vdev, names: list[str]) -> dict:
    """``{NAME: value}`` the vehicle holds now (read from it, not the cached list): what undoes the write."""
    try:
        return {n: link.read_param(n) for n in names}
    except (DeviceError, KeyError) as e:
        raise Conflict(f"vehicle {vdev['id']} stopped answering while its present values were read "
                       f"({getattr(e, 'message', e)}); nothing was written") from None


def _send(link, wanted) -> tuple[str, str | None, list[str], dict, list]:
    """PARAM_SET each, read every one back: (outcome, link-lost message, sent, readback, not_taken)."""
    names = [n for n, _ in wanted]
    sent: list[str] = []
    results = {}
    try:
        for n, v in wanted:
            sent.append(n)
            results[n] = link.set_param(n, v)
        readback = {n: link.read_param(n) for n in names}
    except DeviceError as e:
        return "link_lost", e.message, sent, {n: r.got for n, r in results.items()}, []
    # pymavlink's dialect (~1 s to import) with the vehicle's link, not at a server's start
    from ...devices.mavproto import same_value

    want = dict(wanted)
    not_taken = [{"name": n, "wanted": want[n], "got": readback[n]} for n in names
                 if not same_value(want[n], readback[n], link.param_type(n))]
    return ("not_taken" if not_taken else "verified"), None, sent, readback, not_taken


def write(session, link, vdev, target: Target, wanted, previous: dict, principal):
    """Send ``wanted`` (present values ``previous`` read already), store the row and its audit entry, answer."""
    names = [n for n, _ in wanted]
    outcome, lost, sent, readback, not_taken = _send(link, wanted)
    rolled_back = None
    if outcome == "not_taken":
        rolled_back = _rollback(link, [n for n in names if n not in {x["name"] for x in not_taken}], previous)
    cal = target.cal
    row = VehicleWrite(calibration_id=cal.id, device=vdev["id"], imu_device=target.imu_id,
                       vehicle_uid=vdev.get("uid"), autopilot=link.autopilot, firmware=link.firmware,
                       outcome=outcome, written=sent, wanted=dict(wanted), previous=previous, readback=readback,
                       not_taken=not_taken, undoes_id=target.undoes, actor=principal.name, at=utcnow())
    session.add(row)
    session.flush()
    audit(session, principal, "calibration.undo" if target.undoes else "calibration.apply", "calibration", cal.id,
          unit_serial=target.unit.serial, inputs_sha256=cal.inputs_sha256,
          detail={"vehicle": vdev["id"], "vehicle_uid": vdev.get("uid"), "autopilot": link.autopilot,
                  "firmware": link.firmware, "imu": target.imu_id, "instance": target.instance, "outcome": outcome,
                  "write_id": row.id, "undoes": target.undoes, "written": sent, "values": dict(wanted),
                  "previous": previous, "not_taken": [x["name"] for x in not_taken], "rolled_back": rolled_back})
    session.commit()
    what = f"undoing write {target.undoes}" if target.undoes else f"writing calibration {cal.id}"
    if outcome == "link_lost":
        log.warning("vehicle %s: link lost while %s: %s", vdev["id"], what, lost)
        return refuse(f"the link to vehicle {vdev['id']} was lost while {what} ({lost}). The vehicle may hold "
                       f"some of the new values: when it answers again, write them again, or undo this write",
                       outcome=outcome, sent=sent, not_confirmed=names, previous=previous, write_id=row.id)
    if outcome == "not_taken":
        listed = ", ".join(f"{x['name']} (sent {x['wanted']:.9g}, holds {x['got']})" for x in not_taken)
        return refuse(f"vehicle {vdev['id']} did not take {listed}. "
                       + ("The other parameters were written back to their previous values, so the vehicle is as "
                          "before." if rolled_back else "Writing the others back failed: the vehicle holds a mix; "
                          "'previous' lists the values to restore."),
                       outcome=outcome, not_taken=not_taken, rolled_back=rolled_back, previous=previous,
                       write_id=row.id)
    return {"written": sent, "verified": True, "previous": previous, "values": readback, "device": vdev["id"],
            "imu": target.imu_id, "autopilot": link.autopilot, "calibration_id": cal.id, "write_id": row.id,
            "undoes": target.undoes}


def _rollback(link, names: list[str], previous: dict) -> bool:
    """Write ``previous`` back to ``names``; True when every one took."""
    ok = True
    for n in names:
        try:
            ok = link.set_param(n, previous[n]).ok and ok
        except DeviceError:
            return False
    return ok

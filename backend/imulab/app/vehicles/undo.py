"""Undo a write into a vehicle: its ``previous`` written back with the machinery of the write itself.

:func:`undo`, in order (docs/vehicles.md §3.2):

1. refuse before touching the vehicle: an unknown write (404), a write that did not take (rolled back
   then: nothing to undo), one undone already, a vehicle not connected or not the one written (409);
2. read the present values; when they are no longer what the write left (someone changed them since),
   409 naming each, nothing written, unless ``force`` (after a lost link what the write left is not
   known: its ``previous`` is written back as is);
3. write ``previous`` as a calibration is written (:func:`.service.write`: read back, roll back on a
   refusal, a link loss never a success), stored as a new write that ``undoes`` the first (with its own
   ``previous``, so an undo can be undone) and an audit entry ``calibration.undo``.

:func:`writes` lists a vehicle's writes, newest first, each with the write that undid it.
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from ..calibrations import service as calibrations
from ..calibrations.models import Calibration
from ..errors import Conflict, NotFound
from . import service
from .models import VehicleWrite


def get(session: Session, write_id: int) -> VehicleWrite:
    row = session.get(VehicleWrite, write_id)
    if row is None:
        raise NotFound(f"vehicle write {write_id}")
    return row


def _undone_by(session: Session, ids: list[int]) -> dict[int, int]:
    """``{write id: id of the verified write that undid it}`` among ``ids``."""
    if not ids:
        return {}
    q = sa.select(VehicleWrite.undoes_id, VehicleWrite.id).where(VehicleWrite.undoes_id.in_(ids),
                                                                 VehicleWrite.outcome == "verified")
    return {a: b for a, b in session.execute(q)}


def _refuse_early(session: Session, row: VehicleWrite) -> None:
    if row.outcome == "not_taken":
        raise Conflict(f"write {row.id} cannot be undone: the vehicle did not take it and the other parameters "
                       "were written back then, so there is nothing to undo. Read the vehicle's parameters and "
                       "write the calibration you want instead")
    by = _undone_by(session, [row.id]).get(row.id)
    if by is not None:
        raise Conflict(f"write {row.id} was undone already (by write {by}); undo write {by} to put its values back")


def _connected(devices, row: VehicleWrite):
    try:
        link, vdev = service.vehicle(devices, row.device)
    except NotFound:
        raise Conflict(f"vehicle {row.device} of write {row.id} is not connected; connect it and try again; "
                       "nothing was written") from None
    if row.vehicle_uid and vdev.get("uid") and vdev["uid"] != row.vehicle_uid:
        raise Conflict(f"the vehicle connected as {row.device} is another flight controller (id {vdev['uid']}) than "
                       f"the one write {row.id} went to ({row.vehicle_uid}); nothing was written")
    service.require_streaming(link, vdev)
    return link, vdev


def changed_since(link, row: VehicleWrite, present: dict) -> list[dict]:
    """The parameters whose present value is not what ``row`` left (to their type's precision).

    None after a lost link: what that write left is not known, so its undo writes ``previous`` back as is.
    """
    if row.outcome == "link_lost":
        return []
    # pymavlink's dialect (~1 s to import) with the vehicle's link, not at a server's start
    from ...devices.mavproto import same_value

    return [{"name": n, "left": row.readback.get(n), "now": present[n]} for n in row.written
            if not same_value(row.readback.get(n), present[n], link.param_type(n))]


def undo(session: Session, devices, write_id: int, principal, force: bool = False):
    """Write back the values write ``write_id`` replaced (see the module docstring)."""
    row = get(session, write_id)
    _refuse_early(session, row)
    link, vdev = _connected(devices, row)
    wanted = [(n, row.previous[n]) for n in row.written]
    cal, unit = calibrations.get(session, row.calibration_id)
    instance = next((i.index for i in link.imus if i.link_id == row.imu_device), None)
    service.require_parameters(link, vdev, row.written,
                               f"Is it still the {row.autopilot} firmware write {row.id} went to?")
    with service.held(link, vdev):
        _refuse_early(session, row)  # again under the vehicle's lock: an undo that finished while we waited
        present = service.read_present(link, vdev, row.written)
        changed = changed_since(link, row, present)
        if changed and not force:
            listed = ", ".join(f"{x['name']} (the write left {x['left']:.9g}, it holds {x['now']:.9g})"
                               for x in changed)
            return service.refuse(f"vehicle {vdev['id']} changed since write {row.id}: {listed}. Nothing was written. "
                                   "Undo anyway to put back the values from before that write",
                                   outcome="changed_since", changed=changed, write_id=row.id)
        target = service.Target(cal, unit, row.imu_device, instance, undoes=row.id)
        return service.write(session, link, vdev, target, wanted, present, principal)


def writes(session: Session, device_id: str, limit: int = 200) -> list[dict]:
    """A vehicle's writes (by its id or one of its IMUs'), newest first, with who/when/what and who undid them."""
    q = (sa.select(VehicleWrite).where(sa.or_(VehicleWrite.device == device_id, VehicleWrite.imu_device == device_id))
         .order_by(VehicleWrite.id.desc()).limit(limit))
    rows = list(session.scalars(q))
    by = _undone_by(session, [r.id for r in rows])
    ids = {r.calibration_id for r in rows}
    cals = {c.id: c for c in session.scalars(sa.select(Calibration).where(Calibration.id.in_(ids)))} if ids else {}
    return [_listed(r, cals.get(r.calibration_id), by.get(r.id)) for r in rows]


def _listed(r: VehicleWrite, cal, undone_by: int | None) -> dict:
    return {"id": r.id, "at": r.at.isoformat(), "actor": r.actor, "device": r.device, "imu": r.imu_device,
            "vehicle_uid": r.vehicle_uid, "autopilot": r.autopilot, "firmware": r.firmware,
            "calibration_id": r.calibration_id, "calibration_kind": getattr(cal, "kind", None),
            "calibration_revision": getattr(cal, "revision", None), "outcome": r.outcome, "undoes": r.undoes_id,
            "undone_by": undone_by, "written": r.written, "values": r.readback, "previous": r.previous,
            "not_taken": [x["name"] for x in r.not_taken]}

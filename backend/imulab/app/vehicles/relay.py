"""Vehicles when a station owns the flight controller (relay mode, docs/multiprocess.md).

In relay mode an API process has no MAVLink link: the vehicle belongs to the
``imulab station`` its cable (or radio) goes to. Reading its parameters and
writing a calibration into it therefore run *on the station*, with the same
use cases (:mod:`.service`) against the station's device manager and its own
database session; the API process only forwards the request and returns the
answer:

* :func:`forwarded` (API process): is this device a vehicle (or a vehicle's
  IMU) listed by a station? Then the request goes there;
* :func:`call` (API process): one request over
  :class:`~imulab.app.devices.relay.StationClient`, the station's answer
  turned back into what the one-process route answers (the result, a 409
  body, or the same NotFound / Conflict / InputError);
* :func:`answer` (station): run the use case and marshal its outcome into the
  reply (the station's ``_reply``, :mod:`imulab.app.station`).

The write's per-vehicle lock and its audit entry are the station's, so two
API processes writing the same vehicle are serialised where the link is.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

from fastapi.responses import JSONResponse

from ...core.errors import InputError
from ...devices.errors import DeviceError
from ..devices.relay import RemoteDevices
from ..errors import Conflict, NotFound
from . import service, undo

#: Seconds an API process waits for the station to read the parameters (a full list read is ~10 s at most).
PARAMETERS_TIMEOUT_S = 30.0
#: Seconds it waits for a write: read previous, write, read back, maybe roll back (each retried).
APPLY_TIMEOUT_S = 90.0


def forwarded(devices, device_id: str) -> bool:
    """True when ``devices`` are a station's (relay mode) and ``device_id`` is a vehicle or one of its IMUs.

    Anything else (unknown id, another kind) stays local, where the one-process
    checks answer it (404, 422) without asking a station.
    """
    if not isinstance(devices, RemoteDevices):
        return False
    try:
        d = devices.get(device_id)
    except KeyError:
        return False
    return d["kind"] == "vehicle" or (d["kind"] == "imu" and bool(d.get("vehicle")))


def call(devices: RemoteDevices, op: str, device_id: str, timeout: float, **args):
    """Ask the owning station to run ``op``; what the one-process route would answer."""
    try:
        out = devices.client.call(op, device_id, timeout=timeout, **args)
    except DeviceError as e:
        raise Conflict(f"the station that owns {device_id} could not do this: {e.message}") from None
    kind = out.get("kind")
    if kind == "value":
        return out["value"]
    if kind == "response":
        return JSONResponse(status_code=int(out["status"]), content=out["content"])
    if kind == "not_found":
        raise NotFound(out["what"])
    if kind == "conflict":
        raise Conflict(out["message"])
    if kind == "input":
        raise InputError(out["field"], out["message"])
    raise Conflict(f"the station that owns {device_id} answered something this server does not know ({kind!r})")


def principal_args(principal) -> dict:
    """What the station needs of the caller for the audit entry (audit.repository.record)."""
    return {"token_id": principal.token_id, "name": principal.name, "role": principal.role,
            "user_id": getattr(principal, "user_id", None)}


def answer(factory, devices, name: str, device_id: str, args: dict) -> dict:
    """Station side: run ``vehicle.parameters`` / ``.apply`` / ``.undo``; marshal the outcome (see :func:`call`)."""
    try:
        if name == "vehicle.parameters":
            return {"kind": "value", "value": service.parameters(devices, device_id, bool(args.get("refresh")))}
        if name == "vehicle.apply":
            with factory() as session:
                out = service.apply(session, devices, int(args["calibration"]), device_id,
                                    SimpleNamespace(**args["principal"]))
            return _marshal(out)
        if name == "vehicle.undo":
            with factory() as session:
                return _marshal(undo.undo(session, devices, int(args["write"]), SimpleNamespace(**args["principal"]),
                                          bool(args.get("force"))))
        raise ValueError(f"the station does not know the request {name!r}")
    except NotFound as e:
        return {"kind": "not_found", "what": e.what}
    except Conflict as e:
        return {"kind": "conflict", "message": e.message}
    except InputError as e:
        return {"kind": "input", "field": e.field, "message": e.message}


def _marshal(out) -> dict:
    if isinstance(out, JSONResponse):
        return {"kind": "response", "status": out.status_code, "content": json.loads(out.body)}
    return {"kind": "value", "value": out}

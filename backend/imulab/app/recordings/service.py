"""Recordings: start (a row, then a worker), progress, stop, data, and a capture for analyses."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from ...core.errors import InputError
from ..audit.repository import record
from ..captures import repository as captures
from ..errors import Conflict, NotFound
from ..units import repository as units_repo
from ..units.models import Unit
from . import repository
from .models import Recording
from .recorder import Recorder
from .schemas import RecordingCapture, RecordingCreate, RecordingPublic

#: Units string of the captures made from recordings (what the noise analysis splits on "|").
CAPTURE_UNITS = "m/s^2|rad/s"


def _unit(session: Session, serial: str) -> Unit:
    unit = units_repo.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    return unit


def _device(devices, device_id: str) -> dict:
    try:
        dev = devices.get(device_id)
    except KeyError:
        ids = [d["id"] for d in devices.devices() if d["kind"] == "imu"]
        raise InputError("device", f"no device {device_id!r} is connected; connected IMUs: "
                                   f"{', '.join(ids) or 'none'} (GET /api/devices)") from None
    if dev["kind"] != "imu":
        raise InputError("device", f"{device_id!r} is a {dev['kind']}; record from an IMU")
    return dev


def start(session: Session, serial: str, body: RecordingCreate, principal, devices, recorder: Recorder) -> RecordingPublic:
    unit = _unit(session, serial)
    dev = _device(devices, body.device)
    if dev["status"] != "streaming":
        raise Conflict(f"device {body.device} is {dev['status']} ({dev.get('message') or 'no data'}); "
                       "check its cable and wait until its status is 'streaming', then start again")
    rate = float(dev["rate_hz"])
    target = max(1, int(round(body.seconds * rate)))
    info = {k: dev.get(k) for k in ("port", "serial", "firmware", "settings", "baud", "truth") if dev.get(k) is not None}
    rec = repository.add(session, unit_id=unit.id, device_id=dev["id"], device_serial=dev.get("serial"),
                         device_model=dev["model"], simulated=bool(dev["simulated"]), device_info=info,
                         label=body.label, rate_hz=rate, seconds=body.seconds, target_samples=target,
                         status="recording", n_samples=0, n_chunks=0, gaps=0, missing=0, discarded_bytes=0,
                         created_by=principal.name)
    record(session, principal, "recording.start", "recording", rec.id, unit_serial=unit.serial,
           detail={"device": dev["id"], "device_serial": dev.get("serial"), "seconds": body.seconds,
                   "rate_hz": rate, "label": body.label})
    session.commit()
    try:
        recorder.start(rec.id, dev["id"], target)
    except KeyError as e:  # the device went away between the check and the start
        rec.status, rec.end_reason = "interrupted", f"the device could not be subscribed: {e}"
        session.commit()
    return to_public(rec, unit.serial, recorder)


def get(session: Session, recording_id: int, recorder: Recorder) -> RecordingPublic:
    rec = repository.get(session, recording_id)
    if rec is None:
        raise NotFound(f"recording {recording_id}")
    return to_public(rec, session.get(Unit, rec.unit_id).serial, recorder)


def for_unit(session: Session, serial: str, recorder: Recorder) -> list[RecordingPublic]:
    unit = _unit(session, serial)
    return [to_public(r, unit.serial, recorder) for r in repository.for_unit(session, unit.id)]


def stop(session: Session, recording_id: int, principal, recorder: Recorder) -> RecordingPublic:
    rec = repository.get(session, recording_id)
    if rec is None:
        raise NotFound(f"recording {recording_id}")
    if rec.status != "recording":
        raise Conflict(f"recording {recording_id} is {rec.status} already ({rec.end_reason})")
    serial = session.get(Unit, rec.unit_id).serial
    session.rollback()  # end the read (SQLite): the worker commits the last chunk meanwhile
    if recorder.worker(recording_id) is None:  # no thread behind it (cannot happen after recover())
        repository.finish(session, recording_id, "interrupted", f"stopped by {principal.name}; no recorder was running")
    else:
        recorder.stop(recording_id, f"stopped by {principal.name}")
    record(session, principal, "recording.stop", "recording", recording_id, unit_serial=serial)
    session.commit()
    session.expire_all()
    return get(session, recording_id, recorder)


def data(session: Session, recording_id: int) -> Recording:
    rec = repository.get(session, recording_id)
    if rec is None:
        raise NotFound(f"recording {recording_id}")
    return rec


def make_capture(session: Session, recording_id: int, principal, recorder: Recorder) -> tuple[RecordingCapture, bool]:
    """The recording's accel and gyro as one capture (idempotent: the same capture on a second call).

    Reads the chunks first and ends that read before writing, so the write
    transaction is short (SQLite refuses a write after a stale read).
    """
    rec = repository.get(session, recording_id)
    if rec is None:
        raise NotFound(f"recording {recording_id}")
    if rec.status == "recording":
        raise Conflict(f"recording {recording_id} is still recording ({rec.n_samples} of {rec.target_samples} "
                       "samples); wait until it is complete, or stop it first")
    samples = None
    if rec.capture_id is None:
        samples = repository.samples(session, recording_id)
        if len(samples) == 0:
            raise InputError("recording", f"recording {recording_id} holds no samples ({rec.end_reason}); "
                                          "record again")
        session.rollback()
    rec = repository.get(session, recording_id, for_update=True)
    unit = session.get(Unit, rec.unit_id)
    created = rec.capture_id is None
    if not created:
        cap = captures.get(session, rec.capture_id)
    else:
        cap = captures.add(session, unit_id=rec.unit_id, label=rec.label, rate_hz=rec.rate_hz, units=CAPTURE_UNITS,
                           samples=np.ascontiguousarray(samples[:, 1:7]), status=rec.status)
        session.flush()
        rec.capture_id = cap.id
        record(session, principal, "recording.capture", "capture", cap.id, unit_serial=unit.serial,
               inputs_sha256=cap.sha256, detail={"recording": rec.id, "n_samples": cap.n_samples})
        session.commit()
    return RecordingCapture(recording_id=rec.id, capture_id=cap.id, unit=unit.serial, label=cap.label,
                            rate_hz=cap.rate_hz, units=cap.units, n_samples=cap.n_samples,
                            n_channels=cap.n_channels, sha256=cap.sha256, missing=rec.missing,
                            status=rec.status), created


def to_public(rec: Recording, serial: str, recorder: Recorder | None = None) -> RecordingPublic:
    w = recorder.worker(rec.id) if recorder is not None and rec.status == "recording" else None
    return RecordingPublic(
        id=rec.id, unit=serial, device=rec.device_id, device_serial=rec.device_serial, device_model=rec.device_model,
        simulated=rec.simulated, label=rec.label, rate_hz=rec.rate_hz, seconds=rec.seconds,
        target_samples=rec.target_samples, status=rec.status, end_reason=rec.end_reason, samples=rec.n_samples,
        buffered=w.buffered if w is not None else 0, chunks=rec.n_chunks, gaps=rec.gaps, missing=rec.missing,
        discarded_bytes=rec.discarded_bytes, duration_s=rec.n_samples / rec.rate_hz if rec.rate_hz else 0.0,
        progress=min(1.0, rec.n_samples / rec.target_samples) if rec.target_samples else 0.0,
        capture_id=rec.capture_id, columns=list(repository.COLUMNS), device_info=rec.device_info or {},
        created_by=rec.created_by, started_at=rec.started_at, updated_at=rec.updated_at, finished_at=rec.finished_at)

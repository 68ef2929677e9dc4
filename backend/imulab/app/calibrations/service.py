"""Calibration use cases: validate, call the core, store result + raw captures.

A request validates and computes outside any transaction (:func:`prepare_accel`,
:func:`prepare_gyro`: the solve, the captures' compression and digest), then
writes in one short transaction (:func:`write`): the result, every raw capture
it was computed from and the audit entry together, so a stored number always
has its inputs beside it. The answer is rendered before that commit, so nothing
can fail after it (a client never misses a calibration that was stored).

The answer (verdict, approval: records) is rendered by the ``render`` the caller
hands in (the router passes :func:`imulab.app.records.readmodel.to_public`):
records build on calibrations, never the other way round.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy.orm import Session

from ...core import calibration as core_cal
from ...core import ratetable
from ...core import thermal as core_thermal
from ...core import earth, units as core_units
from ...core.errors import InputError
from ..audit.repository import record
from ..captures import repository as captures
from ..captures.blob import pack_all
from ..idempotency import Idempotency
from ..jsonarrays import rows_to_array
from ..strict_json import computed
from ..errors import NotFound
from ..units import repository as units_repo
from ..units.models import Unit
from . import repository
from .models import PARAMETER_KEYS, THERMAL_KEYS, Calibration
from .schemas import AccelCalibrationCreate, CalibrationPublic, GyroCalibrationCreate, ThermalCalibrationCreate

#: ``render(session, calibration, unit)``: the 201 answer of a stored calibration.
Render = Callable[[Session, Calibration, Unit], CalibrationPublic]


@dataclass(frozen=True)
class RawCapture:
    """One capture as received, before unit conversion."""

    label: str
    samples: np.ndarray
    units: str
    rate_hz: float


def inputs_digest(raw: list[RawCapture]) -> str:
    """SHA-256 over (label, units, rate, samples) of every capture, in order."""
    h = hashlib.sha256()
    for c in raw:
        h.update(f"{c.label}|{c.units}|{c.rate_hz!r}|".encode())
        h.update(np.ascontiguousarray(c.samples, dtype="<f8").data)  # the array's own bytes, no copy
    return h.hexdigest()


def as_samples(rows, field: str, width: int = 3) -> np.ndarray:
    """A JSON list of rows, or an array the body parser read (:mod:`imulab.app.jsonarrays`), -> an (n, width)
    float array, or an InputError naming ``field``."""
    try:
        a = rows_to_array(rows, width)
    except ValueError as exc:
        raise InputError(field, str(exc)) from None
    if not len(a):
        raise InputError(field, f"no samples: send rows of {width} numbers ([[x, y, z], ...])")
    return a


@dataclass
class Prepared:
    """A computed calibration, ready to store: everything but the database work."""

    kind: str
    result: dict
    conditions: dict
    raw: list[RawCapture]
    packed: list = field(default_factory=list)  # blob.pack_all(...) of the raw captures, in order
    digest: str = ""

    def __post_init__(self):
        if not self.packed:
            self.packed = pack_all([c.samples for c in self.raw])
        if not self.digest:
            self.digest = inputs_digest(self.raw)


def store(session: Session, unit: Unit, *, kind: str, result: dict, conditions: dict, raw: list[RawCapture],
          principal, packed: list | None = None, digest: str | None = None) -> Calibration:
    """Write the calibration, its raw captures and the audit entry (not committed).

    ``packed``/``digest``: the captures' blobs and the inputs digest computed
    beforehand (outside the transaction); computed here when not given.
    """
    digest = digest or inputs_digest(raw)
    keys = THERMAL_KEYS if kind == "thermal" else PARAMETER_KEYS
    params = {k: result[k] for k in keys}
    if result.get("g_sensitivity") is not None:
        params["g_sensitivity"] = result["g_sensitivity"]
    details = {k: v for k, v in result.items() if k not in (*keys, "uncertainty", "checks", "method", "g_sensitivity")}
    cal = repository.add(session, unit_id=unit.id, kind=kind, revision=repository.next_revision(session, unit.id, kind),
                         status="draft", method=result.get("method", "rate-table" if kind == "gyro" else "six-face"), parameters=params, uncertainty=result["uncertainty"],
                         checks=result["checks"], details=details, conditions=conditions, inputs_sha256=digest,
                         created_by=principal.name)
    captures.add_all(session, [{"unit_id": unit.id, "calibration_id": cal.id, "seq": seq, "label": c.label,
                                "rate_hz": c.rate_hz, "units": c.units, "samples": c.samples,
                                "packed": packed[seq] if packed else None} for seq, c in enumerate(raw)])
    record(session, principal, f"calibration.create.{kind}", "calibration", cal.id, unit_serial=unit.serial,
           inputs_sha256=digest, detail={"revision": cal.revision, "method": cal.method})
    return cal




def prepare_accel(body: AccelCalibrationCreate) -> Prepared:
    """Validate and solve a six-face body (no database)."""
    labels = set(body.faces)
    missing = [f for f in earth.FACES if f not in labels]
    unknown = sorted(labels - set(earth.FACES))
    if unknown:
        raise InputError("faces", f"unknown face label(s) {', '.join(unknown)}; use +x -x +y -y +z -z "
                                  "(the axis that points up)")
    if missing:
        raise InputError("faces", f"missing face(s) {', '.join(missing)}; all six (+x -x +y -y +z -z) are needed")
    raw_faces = {f: as_samples(body.faces[f], f"faces.{f}") for f in earth.FACES}
    raw = [RawCapture(f, raw_faces[f], body.units, body.rate_hz) for f in earth.FACES]
    extra = None
    if body.extra:
        extra = [as_samples(p, f"extra[{i}]") for i, p in enumerate(body.extra)]
        raw += [RawCapture(f"extra{i}", a, body.units, body.rate_hz) for i, a in enumerate(extra)]
    gravity, gsource = earth.resolve_gravity(body.gravity, body.latitude_deg, body.altitude_m)
    # The core checks the declared units against the data, then converts once.
    result = core_cal.six_face(raw_faces, body.rate_hz, gravity=gravity, gravity_source=gsource, extra=extra,
                               units=body.units).to_dict()
    conditions = {"rate_hz": body.rate_hz, "units": body.units, "gravity": gravity, "gravity_source": gsource,
                  "latitude_deg": body.latitude_deg, "altitude_m": body.altitude_m,
                  "result_units": "counts per m/s^2" if body.units == "counts" else "SI"}
    _with_temperature(conditions, body.temperature_c)
    return Prepared("accel", result, conditions, raw)


def _with_temperature(conditions: dict, temperature_c: float | None) -> None:
    """Record the die temperature of the captures (when known): the offsets' reference on a vehicle
    that also holds a thermal calibration (docs/vehicles.md §3.1)."""
    if temperature_c is not None:
        conditions["temperature_c"] = float(temperature_c)


def prepare_gyro(body: GyroCalibrationCreate) -> Prepared:
    """Validate and solve a rate-table body (no database)."""
    raw, cases = [], []
    for i, c in enumerate(body.cases):
        a = as_samples(c.samples, f"cases[{i}].samples")
        raw.append(RawCapture(f"{c.direction}-{c.rpm:g}rpm-r{c.roll_deg:g}-p{c.pitch_deg:g}", a, body.units, body.rate_hz))
        si = core_units.gyro_to_si(a, body.units)
        cases.append(ratetable.Case(roll_deg=c.roll_deg, pitch_deg=c.pitch_deg, rpm=c.rpm, direction=c.direction,
                                    samples=si))
    gravity, gsource = earth.resolve_gravity(body.gravity, body.latitude_deg, None)
    result = ratetable.rate_table(cases, body.rate_hz, latitude_deg=body.latitude_deg, gravity=gravity,
                                  units=body.units, require_pairs=body.require_pairs).to_dict()
    conditions = {"rate_hz": body.rate_hz, "units": body.units, "latitude_deg": body.latitude_deg,
                  "gravity": gravity, "gravity_source": gsource, "result_units": "SI"}
    _with_temperature(conditions, body.temperature_c)
    return Prepared("gyro", result, conditions, raw)


def write(session: Session, serial: str, prep: Prepared, principal, idem: Idempotency | None = None, *,
          render: Render):
    """Store a prepared calibration in one short write transaction; the rendered 201 answer."""
    idem = idem or Idempotency()
    idem.claim(session)
    unit = units_repo.get_by_serial(session, serial, for_update=True)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    cal = store(session, unit, kind=prep.kind, result=prep.result, conditions=prep.conditions, raw=prep.raw,
                principal=principal, packed=prep.packed, digest=prep.digest)
    session.flush()
    return idem.commit(session, render(session, cal, unit), 201)


def prepare_thermal(body: ThermalCalibrationCreate) -> Prepared:
    """Fit bias(T) per axis from segments at rest (:func:`imulab.core.thermal.fit_thermal`; no database)."""
    raw, segs = [], []
    for i, seg in enumerate(body.segments):
        x = as_samples(seg.samples, f"segments[{i}].samples", width=6)
        t = np.asarray(seg.temperature_c, dtype=float)
        if t.shape[0] != x.shape[0]:
            raise InputError(f"segments[{i}].temperature_c", f"{t.shape[0]} temperatures for {x.shape[0]} samples; "
                                                             "give one temperature per sample")
        if not np.all(np.isfinite(t)):
            raise InputError(f"segments[{i}].temperature_c", "contains NaN or infinite values")
        si = np.hstack([core_units.accel_to_si(x[:, :3], body.accel_units),
                        core_units.gyro_to_si(x[:, 3:], body.gyro_units)])
        segs.append(core_thermal.ThermalSegment(si, t, seg.face))
        raw.append(RawCapture(f"thermal{i}{seg.face}", np.column_stack([t, x]),
                              f"C,{body.accel_units},{body.gyro_units}", body.rate_hz))
    gravity, gsource = earth.resolve_gravity(body.gravity, body.latitude_deg, body.altitude_m)
    fit = core_thermal.fit_thermal(segs, body.rate_hz, reference_c=body.reference_c, block_s=body.block_s,
                                   chunk_s=body.chunk_s, max_order=body.max_order, order=body.order, gravity=gravity)
    result = fit.to_dict()
    result["method"] = "thermal-polynomial"
    conditions = {"rate_hz": body.rate_hz, "accel_units": body.accel_units, "gyro_units": body.gyro_units,
                  "gravity": gravity, "gravity_source": gsource, "latitude_deg": body.latitude_deg,
                  "altitude_m": body.altitude_m, "faces": [s.face for s in body.segments],
                  "reference_c": body.reference_c, "block_s": body.block_s, "chunk_s": body.chunk_s,
                  "max_order": body.max_order, "order": body.order, "result_units": "SI"}
    return Prepared("thermal", result, conditions, raw)


def create(session: Session, serial: str, prepare, body, principal, idem: Idempotency | None = None, *,
           render: Render):
    """POST .../{accel,gyro,thermal}-calibrations: ``prepare(body)`` outside any transaction,
    then one short write; the 201 answer ``render`` gives (a Response)."""
    idem = idem or Idempotency()
    # 404 for an unknown unit before any work, read with the key's lookup (the write checks again)
    if not idem.lookup(session, also=lambda s: units_repo.get_by_serial(s, serial) is not None):
        raise NotFound(f"unit {serial!r}")
    prep = prepare(body)
    computed()  # the next large body may compute while this one waits for its write
    return write(session, serial, prep, principal, idem, render=render)


def create_accel(session: Session, serial: str, body: AccelCalibrationCreate, principal, idem=None, *,
                 render: Render):
    return create(session, serial, prepare_accel, body, principal, idem, render=render)


def create_gyro(session: Session, serial: str, body: GyroCalibrationCreate, principal, idem=None, *,
                render: Render):
    return create(session, serial, prepare_gyro, body, principal, idem, render=render)


def create_thermal(session: Session, serial: str, body: ThermalCalibrationCreate, principal, idem=None, *,
                   render: Render):
    return create(session, serial, prepare_thermal, body, principal, idem, render=render)


def get(session: Session, calibration_id: int) -> tuple[Calibration, Unit]:
    cal = repository.get(session, calibration_id)
    if cal is None:
        raise NotFound(f"calibration {calibration_id}")
    return cal, session.get(Unit, cal.unit_id)

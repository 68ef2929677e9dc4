"""Noise analyses: Allan deviation, noise terms, grade and predicted drift of a static record.

Short records (up to INLINE_MAX_SAMPLES) are analysed in the request (201);
longer ones are stored first and analysed by a background job (202, then
poll GET /api/noise-analyses/{id}). Either way the raw record is stored as a
capture, so the analysis can be recomputed.
"""

from __future__ import annotations

import re

import numpy as np
from sqlalchemy.orm import Session

from ...core import capture_csv, noise, units as core_units
from ...core.errors import InputError
from ..audit.repository import record
from ..calibrations.service import as_samples
from ..captures import repository as captures
from ..captures.blob import pack
from ..db import utcnow
from ..errors import NotFound
from ..idempotency import Idempotency
from ..jobs import handler, submit_after_commit
from ..recordings.service import make_capture
from ..text import escape_line
from ..units import repository as units_repo
from ..units.models import Unit
from . import repository
from .models import NoiseAnalysis
from .schemas import NoiseAnalysisCreate, NoiseAnalysisPublic

#: 10 minutes at 200 Hz: analysed within the request (well under a second).
INLINE_MAX_SAMPLES = 120_000
#: Fewer samples than this support no cluster time with a usable EDF.
MIN_SAMPLES = 100


def _split_units(units: str) -> tuple[str, str]:
    a, _, g = units.partition("|")
    return a, g


def _to_si(raw: np.ndarray, accel_units: str, gyro_units: str) -> np.ndarray:
    return np.hstack([core_units.accel_to_si(raw[:, :3], accel_units), core_units.gyro_to_si(raw[:, 3:], gyro_units)])


def analyse(raw: np.ndarray, fs: float, accel_units: str, gyro_units: str, per_decade: int, progress=None) -> dict:
    si = _to_si(raw, accel_units, gyro_units)
    if progress:
        progress(0.1)
    result = noise.analyze(si, fs, per_decade=per_decade)
    if progress:
        progress(0.9)
    out = result.to_dict()
    out["kalibr"] = result.kalibr()
    return out


@handler("noise-analysis", NoiseAnalysis)
def _work(session: Session, row: NoiseAnalysis, progress) -> dict:
    cap = captures.get(session, row.capture_id)
    a_units, g_units = _split_units(cap.units)
    raw, fs, per_decade = captures.samples(cap), row.rate_hz, row.params.get("per_decade", 10)
    session.rollback()  # end the read: on SQLite a transaction holds the write lock (BEGIN IMMEDIATE)
    return analyse(raw, fs, a_units, g_units, per_decade, progress)


def parse_csv(data: bytes, rate_hz: float | None) -> tuple[np.ndarray, float]:
    """A static record from CSV (:mod:`imulab.core.capture_csv`): ``t,ax,ay,az,gx,gy,gz`` or ``ax,ay,az,gx,gy,gz``."""
    table = capture_csv.read(data, field="file", allow_no_t=True)
    if table.t is not None:
        if len(table.t) < 2:
            raise InputError("file", "column t must increase strictly (duplicated or out-of-order rows)")
        if not rate_hz:
            rate_hz = table.rate_hz
            if not 0 < rate_hz <= 100_000:
                raise InputError("file", f"column t gives a sample rate of {rate_hz:.6g} Hz, outside 0-100000 Hz; "
                                         "check that t is in seconds, or give rate_hz")
    if not rate_hz:
        raise InputError("rate_hz", "give rate_hz (Hz) for a file without a t column")
    return table.samples, rate_hz


def create(session: Session, serial: str, body: NoiseAnalysisCreate, principal, runner,
           recorder=None, samples: np.ndarray | None = None, idem: Idempotency | None = None):
    """Validate, analyse (or queue), store: the rendered 201 (done) or 202 (queued) answer, a Response."""
    idem = idem or Idempotency()
    idem.lookup(session)
    unit = units_repo.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    if samples is not None:  # an uploaded file, already parsed
        body = body.model_copy(update={"samples": samples})
    sources = [k for k in ("samples", "capture_id", "recording_id") if getattr(body, k) is not None]
    if len(sources) != 1:
        raise InputError("samples", "send exactly one of samples ([[ax, ay, az, gx, gy, gz], ...]), capture_id or "
                                    f"recording_id (got {', '.join(sources) or 'none'})")
    if body.recording_id is not None:
        made, _ = make_capture(session, body.recording_id, principal, recorder)
        if made.unit != unit.serial:
            raise InputError("recording_id", f"recording {body.recording_id} belongs to unit {made.unit!r}, "
                                             f"not {serial!r}")
        body = body.model_copy(update={"capture_id": made.capture_id, "recording_id": None})
    if body.capture_id is not None:
        cap = captures.get(session, body.capture_id)
        if cap is None or cap.unit_id != unit.id:
            raise InputError("capture_id", f"capture {body.capture_id} does not exist for unit {serial!r}")
        if cap.n_channels != 6 or "|" not in cap.units:
            raise InputError("capture_id", f"capture {cap.id} ({cap.label!r}) has {cap.n_channels} channels; a noise "
                                           "analysis needs a 6-channel static record (accel and gyro)")
        a_units, g_units = _split_units(cap.units)
        raw = captures.samples(cap)
        fs = body.rate_hz or cap.rate_hz
    else:
        if body.rate_hz is None:
            raise InputError("rate_hz", "rate_hz is required with samples (Hz)")
        raw = as_samples(body.samples, "samples", width=6)
        a_units, g_units, fs = body.accel_units, body.gyro_units, body.rate_hz
        cap = None
    if len(raw) < MIN_SAMPLES:
        raise InputError("samples", f"{len(raw)} samples are too few for any cluster time; record at least "
                                    f"{MIN_SAMPLES} (minutes to hours give bias instability and random walk)")
    inline = len(raw) <= INLINE_MAX_SAMPLES
    cap_id = cap.id if cap is not None else None
    session.rollback()  # end the read (SQLite: the write lock) before the computation
    result = analyse(raw, fs, a_units, g_units, body.per_decade) if inline else None  # may raise InputError
    packed = pack(raw) if cap_id is None else None
    # One short write: the capture (if posted), the analysis, the audit entry, the key.
    idem.claim(session)
    unit = units_repo.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    if cap_id is None:
        cap = captures.add(session, unit_id=unit.id, label="noise", rate_hz=fs, units=f"{a_units}|{g_units}",
                           samples=raw, packed=packed)
        session.flush()
    else:
        cap = captures.get(session, cap_id)
    row = repository.add(session, unit_id=unit.id, capture_id=cap.id, status="done" if inline else "queued",
                         progress=1.0 if inline else 0.0, rate_hz=fs, n_samples=len(raw),
                         params={"per_decade": body.per_decade, "accel_units": a_units, "gyro_units": g_units},
                         result=result, created_by=principal.name, created_at=(t := utcnow()),
                         finished_at=t if inline else None)  # one time: finished never before created
    record(session, principal, "noise-analysis.create", "noise_analysis", row.id, unit_serial=unit.serial,
           inputs_sha256=cap.sha256, detail={"n_samples": len(raw), "rate_hz": fs, "inline": inline})
    session.flush()
    response = idem.commit(session, to_public(row, unit), 201 if inline else 202)
    if not inline:
        submit_after_commit(runner, "noise-analysis", row.id)
    return response


def for_unit(session: Session, serial: str) -> list[dict]:
    unit = units_repo.get_by_serial(session, serial)
    if unit is None:
        raise NotFound(f"unit {serial!r}")
    out = []
    for row in repository.for_unit(session, unit.id):
        res = row.result or {}
        out.append({"id": row.id, "unit": unit.serial, "status": row.status, "progress": row.progress,
                    "rate_hz": row.rate_hz, "n_samples": row.n_samples, "duration_s": row.n_samples / row.rate_hz,
                    "grade": res.get("grade"), "created_by": row.created_by, "created_at": row.created_at.isoformat(),
                    "finished_at": row.finished_at.isoformat() if row.finished_at else None})
    return out


def get(session: Session, analysis_id: int) -> NoiseAnalysisPublic:
    row = repository.get(session, analysis_id)
    if row is None:
        raise NotFound(f"noise analysis {analysis_id}")
    return to_public(row, session.get(Unit, row.unit_id))


def to_public(row: NoiseAnalysis, unit: Unit) -> NoiseAnalysisPublic:
    fields = dict(row.result or {})
    fields.update(id=row.id, unit=unit.serial, status=row.status, progress=row.progress, rate_hz=row.rate_hz,
                  n_samples=row.n_samples, capture_id=row.capture_id, error=row.error, created_by=row.created_by,
                  created_at=row.created_at, finished_at=row.finished_at)
    fields.pop("fs", None)  # the same as rate_hz
    return NoiseAnalysisPublic(**fields)


#: A ROS graph resource name (ROS wiki "Names"): optional ``/`` or ``~``, then parts of letters, digits and ``_``.
ROS_NAME = re.compile(r"[~/]?[A-Za-z][A-Za-z0-9_]*(?:/[A-Za-z][A-Za-z0-9_]*)*")


def kalibr_yaml(session: Session, analysis_id: int, *, format: str = "kalibr", rostopic: str = "/imu0") -> tuple[str, str]:
    """Kalibr ``imu.yaml``: continuous-time noise densities from the worst axis.

    Kalibr wants white-noise densities (units/sqrt(Hz)) and bias random-walk
    densities (units/s/sqrt(Hz)); its discrete sigmas are density/sqrt(dt)
    and density*sqrt(dt). The Allan reading gives exactly these: N at
    tau = 1 s and K at tau = 3 s (docs/formats.md §3).
    """
    if format != "kalibr":
        raise InputError("format", f"unknown format {format!r}; a noise analysis exports as \"kalibr\"")
    if not ROS_NAME.fullmatch(rostopic):
        # Written as a YAML value: free text here could add keys to the file.
        raise InputError("rostopic", f"{rostopic[:80]!r} is not a ROS topic name; use e.g. /imu0 (letters, digits, "
                                     "_ and /, each part starting with a letter)")
    row = repository.get(session, analysis_id)
    if row is None:
        raise NotFound(f"noise analysis {analysis_id}")
    if row.status != "done":
        raise InputError("status", f"the analysis is {row.status}; export it when it is done")
    unit = session.get(Unit, row.unit_id)
    k = row.result["kalibr"]

    def num(v):
        return "null" if v is None else f"{v:.6e}"

    lines = [
        f"# Kalibr IMU noise model for unit {unit.serial} (imulab noise analysis {row.id},"
        f" {row.n_samples} samples at {row.rate_hz:g} Hz, {row.n_samples / row.rate_hz:.0f} s).",
        "# CONTINUOUS-TIME densities, as Kalibr expects (not discrete per-sample sigmas):",
        "#   *_noise_density: white noise N, read at tau = 1 s of the Allan deviation",
        "#     (m/s^2/sqrt(Hz) and rad/s/sqrt(Hz)); discrete sigma = density / sqrt(dt).",
        "#   *_random_walk: bias random walk K, read at tau = 3 s (m/s^3/sqrt(Hz), rad/s^2/sqrt(Hz));",
        "#     discrete bias step sigma = density * sqrt(dt).",
        "# Worst axis of each triad. Kalibr users often inflate these (x2..x10) for unmodelled effects.",
    ]
    lines += [f"# note: {n}" for n in k.get("notes", [])]
    # Comments through the exports' escaping rule (one printable ASCII line each, as Kalibr's YAML needs).
    lines = [f"# {escape_line(line[2:])}" if line.startswith("# ") else line for line in lines]
    lines += [
        f"accelerometer_noise_density: {num(k['accelerometer_noise_density'])}",
        f"accelerometer_random_walk: {num(k['accelerometer_random_walk'])}",
        f"gyroscope_noise_density: {num(k['gyroscope_noise_density'])}",
        f"gyroscope_random_walk: {num(k['gyroscope_random_walk'])}",
        f"rostopic: {rostopic}",
        f"update_rate: {k['update_rate']:g}",
        "",
    ]
    return "\n".join(lines), f"{unit.serial}-imu.yaml"

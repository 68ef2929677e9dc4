"""Navigation replays: a recorded drive through the INS and the INS/GPS filter.

The IMU record is stored as a 7-channel capture (t, accel, gyro) and the NMEA
lines as posted, so a replay can be recomputed (and resumed after a restart:
long replays run as background jobs). Results are stored decimated to at most
``STORE_POINTS`` samples per trajectory; the shape of a drive at that density
is exact to well under the INS error.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from sqlalchemy.orm import Session

from ...core import fusion
from ...core.errors import InputError
from ...core import earth
from ..audit.repository import record
from ..captures import repository as captures
from ..db import utcnow
from ..errors import NotFound
from ..captures.blob import pack
from ..idempotency import Idempotency
from ..job_wait import until
from ..jobs import FINISHED, submit_after_commit
from ..units import repository as units_repo
from . import gps as gps_input
from . import packed, repository
from .calibration import apply as apply_calibration, stored_calibration
from .models import Replay
from .schemas import ReplayCreate, ReplaySummary

#: Up to ~8 minutes at 200 Hz is replayed within the request (about a second).
INLINE_MAX_SAMPLES = 100_000
#: Trajectory samples kept per solution in the stored result.
STORE_POINTS = 20_000
#: Longest wait of a long poll (GET ?wait_s), and the longest pause between two reads of the row's status, s.
MAX_WAIT_S = 5.0
WAIT_POLL_S = 0.1
OPTION_KEYS = ("denoise", "mounting", "lever_arm", "heading", "declination_deg", "speed_threshold")


def haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance on the WGS-84 mean sphere, m (for error figures of metres to kilometres)."""
    p1, p2 = np.deg2rad(lat1), np.deg2rad(lat2)
    dp, dl = p2 - p1, np.deg2rad(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * earth.A * np.arcsin(np.sqrt(np.minimum(a, 1.0)))


def _precheck(samples: np.ndarray, nmea: list, params: dict) -> None:
    """The cheap checks of a long replay before it is queued (the job repeats them all)."""
    t = samples[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        raise InputError("imu.samples", f"times must increase strictly; row {i} (t = {t[i]:.6f} s) does not "
                                        "(duplicated or out-of-order samples)")
    rate = params.get("rate_hz")
    if rate and abs(1.0 / np.median(dt) - rate) > 0.01 * rate:
        raise InputError("imu.rate_hz", f"declared {rate:g} Hz but the times step at {1.0 / np.median(dt):.4g} Hz")
    init = params["initial"]
    if not isinstance(init, dict) or not -90 <= float(init.get("lat_deg", 999)) <= 90 \
            or not -180 <= float(init.get("lon_deg", 999)) <= 360:
        raise InputError("initial.lat_deg", "the initial position is off the globe (lat -90..90, lon -180..180)")
    for i, (tn, _) in enumerate(nmea):
        if not t[0] <= float(tn) <= t[-1]:
            raise InputError(f"nmea[{i}]", f"receive time {float(tn):.3f} s is outside the IMU record "
                                           f"({t[0]:.3f} .. {t[-1]:.3f} s); NMEA times are on the IMU clock")
    if not 0 < float(params["static_s"]) < t[-1] - t[0]:
        raise InputError("static_s", "the rest period must be longer than 0 and shorter than the record")


def _step(n: int, points: int) -> int:
    return max(1, int(np.ceil(n / points)))


def _drift(sol: dict, truth: dict | None, gps: list) -> dict:
    """Horizontal error figures of one solution: against truth when known, else against the GPS fixes."""
    t = np.asarray(sol["t"])
    lat, lon = np.asarray(sol["lat_deg"]), np.asarray(sol["lon_deg"])
    out: dict = {}
    if truth is not None:
        tt = np.asarray(truth["t"])
        tl, tn = np.interp(t, tt, truth["lat_deg"]), np.interp(t, tt, truth["lon_deg"])
        err = haversine_m(lat, lon, tl, tn)
        out.update(horizontal_rms_m=float(np.sqrt(np.mean(err**2))), horizontal_final_m=float(err[-1]),
                   horizontal_max_m=float(err.max()))
        yaw = np.asarray(sol["rph_deg"])[:, 2]
        tyaw = np.interp(t, tt, np.unwrap(np.deg2rad(np.asarray(truth["rph_deg"])[:, 2])))
        dy = np.rad2deg(np.angle(np.exp(1j * (np.deg2rad(yaw) - tyaw))))
        out["heading_rms_deg"] = float(np.sqrt(np.mean(dy**2)))
    if gps:
        g = np.asarray([[f[0], f[1], f[2]] for f in gps], dtype=float)
        inside = (g[:, 0] >= t[0]) & (g[:, 0] <= t[-1])
        if inside.any():
            g = g[inside]
            d = haversine_m(np.interp(g[:, 0], t, lat), np.interp(g[:, 0], t, lon), g[:, 1], g[:, 2])
            out.update(vs_gps_rms_m=float(np.sqrt(np.mean(d**2))), vs_gps_max_m=float(d.max()))
    out["duration_s"] = float(t[-1] - t[0]) if len(t) else 0.0
    return out


def _study_plan(opts: dict) -> list[tuple[str, dict]]:
    """The study's sequence: raw INS, denoised (order-2 Butterworth at 10 Hz unless another filter is asked
    for), then with the mounting removed; as (name, replay options)."""
    study_filter = opts.get("denoise") or {"method": "butterworth", "order": 2, "cutoff_hz": 10.0,
                                           "zero_phase": False}
    plan = [("raw", {k: v for k, v in opts.items() if k not in ("denoise", "mounting")}),
            ("denoised", {**{k: v for k, v in opts.items() if k != "mounting"}, "denoise": study_filter})]
    if opts.get("mounting") is not None:
        plan.append(("denoised_mounting", {**opts, "denoise": study_filter}))
    return plan


def _free_ins(samples, fixes, params, o):
    """The free INS of one variant of the study (no filter)."""
    return fusion.replay(samples[:, 0], samples[:, 4:7], samples[:, 1:4], fixes, initial=params["initial"],
                         static_s=params["static_s"], rate_hz=params.get("rate_hz"), fuse=False, **o).ins


def run(samples: np.ndarray, nmea: list, params: dict, progress=None) -> dict:
    """The stored result of a replay: solutions, study variants, drift table.

    The study's variants (free INS runs, independent of the main run) are computed on a second
    thread while the main run (free INS and filter) runs on this one: their kernels release
    the GIL, so with a core free the study costs little wall time.
    """
    opts = {k: params[k] for k in OPTION_KEYS if params.get(k) is not None}

    samples = apply_calibration(samples, params.get("calibration"))  # raw as stored, corrected for the run
    gps = gps_input.from_nmea(nmea, samples[:, 0])  # the one NMEA parser (devices.nmea), once for all runs
    plan = _study_plan(opts) if params.get("compare") else []
    # "raw" with no filter or mounting asked has the main run's options: the free INS does not depend
    # on the filter, so it is the main run's, exactly (not computed again).
    others = [(name, o) for name, o in plan if o != opts]
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="replay-study") as pool:
        futures = {name: pool.submit(_free_ins, samples, gps.fixes, params, o) for name, o in others}
        main = fusion.replay(samples[:, 0], samples[:, 4:7], samples[:, 1:4], gps.fixes, initial=params["initial"],
                             static_s=params["static_s"], rate_hz=params.get("rate_hz"), **opts)
        if progress:
            progress(0.4)
        step = _step(len(samples), STORE_POINTS)
        result = main.to_dict(step=step, arrays=True)
        variants: dict = {}
        for i, (name, _) in enumerate(plan):
            ins = futures[name].result() if name in futures else main.ins
            variants[name] = packed.trajectory_dict(ins.take(slice(None, None, step)))
            if progress:
                progress(0.4 + 0.5 * (i + 1) / len(plan))
    result["step"] = step
    result["nmea_rejected"] = gps.rejected
    result["checks"] = [c.to_dict() for c in gps.checks] + result["checks"]
    truth = params.get("truth")
    result["variants"] = variants
    if truth is not None:
        result["truth"] = truth
    drift = {"ins": _drift(result["solutions"]["ins"], truth, result["gps"]),
             "ins_gps": _drift(result["solutions"]["ins_gps"], truth, result["gps"])}
    drift.update({name: _drift(v, truth, result["gps"]) for name, v in variants.items()})
    result["drift"] = drift
    # Stored compact: every trajectory as packed float64 columns (packed.py).
    result["solutions"] = {k: None if v is None else packed.pack(v) for k, v in result["solutions"].items()}
    result["variants"] = {k: packed.pack(v) for k, v in variants.items()}
    if truth is not None:
        result["truth"] = packed.pack(truth)
    return result


def _params(body: ReplayCreate) -> dict:
    """What is stored with the replay and given to :func:`run`: the start, the rest period and the options, as
    posted (unset options are None; nested objects hold only the keys that were sent)."""
    params = {k: None for k in (*OPTION_KEYS, "initial", "static_s", "compare", "truth")}
    params.update(body.model_dump(include={*OPTION_KEYS, "initial", "static_s", "compare", "truth"},
                                  exclude_unset=True))
    params["compare"] = body.compare
    params["rate_hz"] = body.imu.rate_hz
    return params


def create(session: Session, body: ReplayCreate, principal, runner, idem: Idempotency | None = None,
           samples: np.ndarray | None = None):
    """Validate, store the inputs, and replay now (201) or in the background (202): the rendered answer.

    ``samples`` (n, 7) replaces ``body.imu.samples`` (an uploaded capture, already parsed).
    """
    idem = idem or Idempotency()
    idem.lookup(session)
    if samples is None:
        samples = body.imu.samples  # (n, 7) float64, validated (jsonarrays.float_rows)
    nmea = [[float(t), s] for t, s in body.nmea]
    unit_id = None
    if body.unit:
        unit = units_repo.get_by_serial(session, body.unit)
        if unit is None:
            raise NotFound(f"unit {body.unit!r}")
        unit_id = unit.id
    params = _params(body)
    if body.apply_calibration:  # the unit's approved calibration, frozen into the replay
        params["calibration"] = stored_calibration(session, unit_id, body.unit)
    inline = len(samples) <= INLINE_MAX_SAMPLES
    session.rollback()  # end the read (SQLite: the write lock) before the long computation
    if inline:
        result = run(samples, nmea, params)  # raises InputError before anything is stored
    else:
        _precheck(samples, nmea, params)
        result = None
    packed = pack(samples)
    # One short write: the inputs, the replay, the audit entry, the key.
    idem.claim(session)
    cap = captures.add(session, unit_id=unit_id, label="replay-imu", rate_hz=float(body.imu.rate_hz or 0.0),
                       units="s|m/s^2|rad/s", samples=samples, packed=packed)
    session.flush()
    row = repository.add(session, name=body.name or f"replay of {len(samples)} samples", unit_id=unit_id,
                         imu_capture_id=cap.id, status="done" if inline else "queued", progress=1.0 if inline else 0.0,
                         params=params, nmea=nmea, result=result, created_by=principal.name,
                         created_at=(t := utcnow()),
                         finished_at=t if inline else None)  # one time: finished never before created
    record(session, principal, "replay.create", "replay", row.id, unit_serial=body.unit, inputs_sha256=cap.sha256,
           detail={"n_samples": len(samples), "n_nmea": len(nmea), "inline": inline})
    session.flush()
    response = idem.commit(session, to_public(row), 201 if inline else 202)
    if not inline:
        submit_after_commit(runner, "replay", row.id)
    return response


async def wait_finished(session: Session, replay_id: int, wait_s: float) -> None:
    """Return once the replay is finished, or after ``wait_s`` (at most MAX_WAIT_S): a long poll, so a page
    sees a job's end soon rather than at its next look. Awaited on the event loop: the status is read in
    short calls on a worker thread (:func:`imulab.app.job_wait.until`), no thread held in between."""
    if wait_s > 0:
        await until(lambda: repository.status(session, replay_id), lambda st: st is None or st in FINISHED,
                    min(float(wait_s), MAX_WAIT_S), first_s=WAIT_POLL_S / 2, max_s=WAIT_POLL_S)


def get(session: Session, replay_id: int, *, max_points: int | None = None) -> bytes:
    """The JSON of one replay (:func:`to_public`)."""
    row = repository.get(session, replay_id)
    if row is None:
        raise NotFound(f"replay {replay_id}")
    return to_public(row, max_points=max_points)


def list_replays(session: Session) -> list[ReplaySummary]:
    return [summary(r, r.drift) for r in repository.summaries(session)]


def summary(row, drift=None) -> ReplaySummary:
    if drift is None and isinstance(getattr(row, "result", None), dict):
        drift = row.result.get("drift")
    return ReplaySummary(id=row.id, name=row.name, status=row.status, progress=row.progress,
                         created_by=row.created_by, created_at=row.created_at, finished_at=row.finished_at,
                         drift=drift, error=row.error)


def to_public(row: Replay, *, max_points: int | None = None) -> bytes:
    """The JSON of a replay (:class:`ReplayPublic`'s shape) as bytes: the stored trajectories unpacked to arrays,
    decimated to ``max_points`` when given, and encoded in one pass (packed.dumps)."""
    out = summary(row).model_dump(mode="json")
    out["params"] = {k: v for k, v in row.params.items() if k != "truth"}
    if row.result:
        res = dict(row.result)

        def view(stored):
            return None if stored is None else packed.decimate(packed.unpack(stored), max_points)

        res["solutions"] = {k: view(v) for k, v in res["solutions"].items()}
        res["variants"] = {k: view(v) for k, v in res.get("variants", {}).items()}
        if "truth" in res:
            res["truth"] = view(res["truth"])
        out.update(res)
    return packed.dumps(out)

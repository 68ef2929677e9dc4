from __future__ import annotations

import time

from fastapi import APIRouter, File, Form, Query, Request, Response, UploadFile
from starlette.concurrency import run_in_threadpool

from ..params import IdPath
from ..timing import server_timing
from ..auth.deps import AnyRole, Idem, SessionDep, Writer
from ..strict_json import StrictJSONRoute
from . import demo, job, service, uploads  # noqa: F401  (job registers the replay job)
from .schemas import ReplayCreate, ReplayPublic, ReplaySummary

router = APIRouter(tags=["replays"], route_class=StrictJSONRoute)

@router.post("/api/replays", status_code=201,
             responses={202: {"description": "Queued: poll GET /api/replays/{id} until status is done"}},
             summary="Replay a recorded drive through the INS and the INS/GPS filter",
             description="Body (docs/contract.md §2.3): `imu` {rate_hz, samples [[t, ax, ay, az, gx, gy, gz], ...]} (SI, "
                         "calibrated, t on the IMU clock), `nmea` [[t, sentence], ...] (receive times on the IMU "
                         "clock; RMC feeds the filter, GGA altitude when present), `initial` {lat_deg, lon_deg, "
                         "alt_m, yaw_deg?}, `static_s` (rest period at the start, for the alignment). Optional: "
                         "`denoise` {method, order, cutoff_hz, zero_phase}, `mounting` {roll_deg, pitch_deg, "
                         "yaw_deg} or {run_start_s, run_end_s} to estimate it, `lever_arm` [x, y, z] m, `heading` "
                         "(auto | given | magnetometer | gyrocompass | gps_course), `compare` (true: also the "
                         "study's raw / denoised / denoised + mounting INS variants), `name`, `unit`, `apply_calibration` "
                         "(true: raw samples corrected by the unit's approved accel and gyro calibrations, frozen into "
                         "the replay), `truth` (a "
                         "trajectory, for error plots of simulated drives). Returns `solutions` {ins, ins_gps}, "
                         "each {t, lat_deg, lon_deg, alt_m, velocity_ned, rph_deg}.")
def create_replay(body: ReplayCreate, request: Request, session: SessionDep, principal: Writer, idem: Idem):
    return service.create(session, body, principal, request.app.state.jobs, idem)


@router.post("/api/replays/upload", status_code=201, summary="Replay from files: a capture CSV and an NMEA log",
             description="`imu`: CSV as `imulab capture` writes it (header t,ax,ay,az,gx,gy,gz; s, m/s^2, rad/s). "
                         "`nmea`: lines `t,sentence` (or `t sentence`) with t the receive time on the IMU clock. "
                         "Form fields: lat_deg, lon_deg, alt_m, yaw_deg (optional), static_s, compare, name, unit, "
                         "apply_calibration (true: correct the raw samples with the unit's approved calibrations).")
async def upload_replay(request: Request, session: SessionDep, principal: Writer,
                        imu: UploadFile = File(...), nmea: UploadFile | None = File(None),
                        lat_deg: float = Form(...), lon_deg: float = Form(...), alt_m: float = Form(0.0),
                        yaw_deg: float | None = Form(None), static_s: float = Form(...),
                        compare: bool = Form(False), name: str | None = Form(None),
                        unit: str | None = Form(None), apply_calibration: bool = Form(False)):
    marks = [getattr(request.state, "started", None), time.perf_counter()]  # the form received and parsed
    imu_bytes, nmea_bytes = await imu.read(), await nmea.read() if nmea is not None else b""
    marks.append(time.perf_counter())

    def parse_and_store():  # CPU and database work: on a worker thread, not the event loop
        body, samples = uploads.body_from_files(imu_bytes, nmea_bytes,
                                                lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m, yaw_deg=yaw_deg,
                                                static_s=static_s, compare=compare,
                                                name=name or (imu.filename or "")[:120] or None,
                                                unit=unit or None, apply_calibration=apply_calibration)
        marks.append(time.perf_counter())
        return service.create(session, body, principal, request.app.state.jobs, samples=samples)

    response = await run_in_threadpool(parse_and_store)
    marks.append(time.perf_counter())
    response.headers["Server-Timing"] = server_timing(marks, ("form", "read", "parse", "store"))
    return response


@router.get("/api/replays", summary="Replays, newest first (summaries)")
def list_replays(session: SessionDep, principal: AnyRole) -> list[ReplaySummary]:
    return service.list_replays(session)


@router.get("/api/replays/{replay_id:int}", summary="One replay (trajectories decimated to max_points for display)",
            response_model=ReplayPublic)
async def get_replay(replay_id: IdPath, session: SessionDep, principal: AnyRole,
                     max_points: int | None = Query(None, ge=100, le=200_000),
                     wait_s: float = Query(0.0, ge=0.0, le=service.MAX_WAIT_S,
                                           description="A long poll: answer when the replay is done or failed, "
                                                       "or after this many seconds (at most 5)")):
    # Rendered by the service from the stored arrays in one pass (replays/packed.py), not through the model.
    # async: the long poll holds no thread while the job runs; the render runs on a worker thread.
    marks = [time.perf_counter()]
    await service.wait_finished(session, replay_id, wait_s)
    marks.append(time.perf_counter())
    body = await run_in_threadpool(service.get, session, replay_id, max_points=max_points)
    marks.append(time.perf_counter())
    return Response(body, media_type="application/json",
                    headers={"Server-Timing": server_timing(marks, ("wait", "render"))})

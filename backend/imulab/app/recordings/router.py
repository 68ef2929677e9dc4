from __future__ import annotations

from typing import Literal

import orjson
from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, StreamingResponse

from ...core import capture_csv
from ..errors import error
from ..params import IdPath
from ..auth.deps import AnyRole, SessionDep, Writer
from ..strict_json import StrictJSONRoute
from . import repository, service
from .schemas import RecordingCapture, RecordingCreate, RecordingPublic

router = APIRouter(tags=["recordings"], route_class=StrictJSONRoute)

@router.post("/api/units/{serial}/recordings", status_code=201, response_model=RecordingPublic,
             responses={404: error("no such unit or device"), 409: error("the device is not streaming")},
             summary="Record a connected IMU into the database",
             description="Starts recording the IMU's samples (t, accel m/s^2, rate rad/s) for `seconds`. They are "
                         "committed in chunks about every second, so a crash keeps every committed chunk. "
                         "Poll GET /api/recordings/{id}; an unplugged device ends the recording as "
                         "\"interrupted\" (its committed chunks are kept). Roles: any (fixtures record too).")
def start_recording(serial: str, body: RecordingCreate, request: Request, session: SessionDep,
                    principal: Writer) -> RecordingPublic:
    st = request.app.state
    return service.start(session, serial, body, principal, st.devices, st.recorder)


@router.get("/api/units/{serial}/recordings", response_model=list[RecordingPublic],
            summary="A unit's recordings, newest first")
def unit_recordings(serial: str, request: Request, session: SessionDep, principal: AnyRole) -> list[RecordingPublic]:
    return service.for_unit(session, serial, request.app.state.recorder)


@router.get("/api/recordings/{recording_id}", response_model=RecordingPublic, summary="A recording and its progress")
def get_recording(recording_id: IdPath, request: Request, session: SessionDep, principal: AnyRole) -> RecordingPublic:
    return service.get(session, recording_id, request.app.state.recorder)


@router.post("/api/recordings/{recording_id}/stop", response_model=RecordingPublic,
             responses={409: error("the recording has ended already")},
             summary="Stop a recording (it becomes complete with what it holds)")
def stop_recording(recording_id: IdPath, request: Request, session: SessionDep, principal: Writer) -> RecordingPublic:
    return service.stop(session, recording_id, principal, request.app.state.recorder)


@router.post("/api/recordings/{recording_id}/capture", status_code=201, response_model=RecordingCapture,
             summary="Make a 6-channel capture of a finished recording (for noise analyses)",
             description="Accel and rate (units \"m/s^2|rad/s\") of a complete or interrupted recording as one "
                         "capture; pass its `capture_id` to POST /api/units/{serial}/noise-analyses. Calling it "
                         "again returns the same capture (200).",
             responses={200: {"model": RecordingCapture, "description": "The capture made before"},
                        409: error("the recording is still recording")})
def recording_capture(recording_id: IdPath, request: Request, session: SessionDep, principal: Writer):
    cap, created = service.make_capture(session, recording_id, principal, request.app.state.recorder)
    return JSONResponse(status_code=201 if created else 200, content=cap.model_dump(mode="json"))


@router.get("/api/recordings/{recording_id}/data", summary="The recorded samples (CSV or JSON)",
            description="Assembled from the committed chunks, in order. CSV: header `t,ax,ay,az,gx,gy,gz` "
                        "(t in s from the first sample, m/s^2, rad/s), like `imulab capture`. JSON: "
                        "`{\"id\", \"rate_hz\", \"columns\", \"samples\": [[t, ax, ay, az, gx, gy, gz], ...]}`.",
            responses={200: {"content": {"text/csv": {}, "application/json": {}}}})
def recording_data(recording_id: IdPath, request: Request, session: SessionDep, principal: AnyRole,
                   format: Literal["csv", "json"] = Query("csv", description="csv or json")):
    rec = service.data(session, recording_id)
    rid, rate, status, n = rec.id, rec.rate_hz, rec.status, rec.n_samples
    session.close()
    factory = request.app.state.sessionmaker
    headers = {"X-Recording-Status": status, "X-Recording-Samples": str(n),
               "Content-Disposition": f'attachment; filename="recording-{rid}.{format}"'}

    def chunks():
        # Its own session: the request's is closed by the time the body streams.
        with factory() as s:
            yield from repository.iter_chunks(s, rid)

    if format == "csv":
        def csv():
            yield (capture_csv.HEADER + "\n").encode()  # the capture CSV, as `imulab capture` writes it
            for part in chunks():
                yield capture_csv.format_rows(part).encode()

        return StreamingResponse(csv(), media_type="text/csv", headers=headers)

    def js():
        head = orjson.dumps({"id": rid, "rate_hz": rate, "status": status, "columns": list(repository.COLUMNS)})
        yield head[:-1] + b',"samples":['
        first = True
        for part in chunks():
            body = orjson.dumps(part, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]
            if body:
                yield (b"" if first else b",") + body
                first = False
        yield b"]}"

    return StreamingResponse(js(), media_type="application/json", headers=headers)

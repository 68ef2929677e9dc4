from __future__ import annotations

from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool

from ..errors import error
from ..params import IdPath
from ..auth.deps import AnyRole, Idem, SessionDep, Writer
from ..strict_json import StrictJSONRoute
from . import service
from .schemas import BatchCreate, EventPublic, ProcedureAction, ProcedureCreate, ProcedurePublic, ProcedureSummary

router = APIRouter(tags=["procedures"], route_class=StrictJSONRoute)


def _engine(request: Request):
    return request.app.state.procedures


@router.post("/api/units/{serial}/procedures", status_code=201, response_model=ProcedurePublic,
             responses={404: error("no such unit or device"), 409: error("a device is in use by another procedure")},
             summary="Start a guided calibration (six-face or rate table)",
             description="A state machine stored in the database: `awaiting_operator` -> (ready) `positioning` "
                         "(until the live data show the unit in place and still, or the table at the asked rate) "
                         "-> `capturing` (capture_s) -> `reviewing` (the step's checks; ready goes on, retake "
                         "captures again) -> ... -> `awaiting_acceptance` (the result, not yet stored) -> (accept "
                         "or ready) `done` with `calibration_id`; abort at any time. Survives a server restart. "
                         "With a simulated IMU, ready makes the simulated fixture (six-face) or the simulated "
                         "table (rate-table, `table` given) put the unit where the step asks.")
def create_procedure(serial: str, body: ProcedureCreate, request: Request, session: SessionDep,
                     principal: Writer, idem: Idem) -> ProcedurePublic:
    return service.create(session, _engine(request), serial, body, principal, idem)


@router.post("/api/procedures", status_code=201, response_model=ProcedurePublic,
             responses={404: error("a slot's unit is not registered"),
                        409: error("a device is in use by another procedure")},
             summary="Start a batch: several units on one fixture, table or chamber (docs/batches.md)",
             description="The same state machine as one unit's procedure, with `slots` [{serial, imu}]: one step "
                         "moves every unit at once; each slot has its own live data, checks, captures and result, "
                         "stored as that unit's calibration. `GET /api/procedures/{id}` adds `slots` (each with "
                         "`serial`, `state`, `calibration_id` when done); the action `drop` {slot} takes a unit "
                         "out, `retake` re-captures only the failed slots when the fixture allows it.")
def create_batch(body: BatchCreate, request: Request, session: SessionDep, principal: Writer,
                 idem: Idem) -> ProcedurePublic:
    return service.create_batch(session, _engine(request), body, principal, idem)


@router.get("/api/units/{serial}/procedures", response_model=list[ProcedureSummary],
            summary="A unit's procedures, newest first")
def unit_procedures(serial: str, session: SessionDep, principal: AnyRole) -> list[ProcedureSummary]:
    return service.for_unit(session, serial)


@router.get("/api/procedures", response_model=list[ProcedureSummary], summary="Procedures, newest first")
def list_procedures(session: SessionDep, principal: AnyRole,
                    active: bool | None = Query(None, description="true: only unfinished ones; false: finished")
                    ) -> list[ProcedureSummary]:
    return service.listing(session, active)


@router.get("/api/procedures/{procedure_id}", response_model=ProcedurePublic, summary="One procedure, live",
            description="With `known` (the `state:step.index:step.attempt` the caller has) and `wait_s`, the answer "
                        "comes as soon as that changes, or after `wait_s` (at most 5 s): a long poll.")
async def get_procedure(procedure_id: IdPath, request: Request, session: SessionDep, principal: AnyRole,
                        known: str | None = Query(None, max_length=64, description="state:step:attempt already seen"),
                        wait_s: float = Query(0.0, ge=0.0, le=5.0)) -> ProcedurePublic:
    # async: the long poll waits on the event loop (no thread held); the read runs on a worker thread, in a
    # fresh snapshot (the caller's lookup ended its transaction).
    if known and wait_s > 0:
        await service.await_change(_engine(request), procedure_id, known, wait_s)
    return await run_in_threadpool(service.get, session, _engine(request), procedure_id)


@router.post("/api/procedures/{procedure_id}/actions", response_model=ProcedurePublic,
             responses={409: error("the action is not possible in this state (the message says what is)")},
             summary="Operator action: ready | retake | abort | accept",
             description="`ready`: the unit is placed, go on (in `reviewing`: accept this step's capture and go to "
                         "the next step; in `awaiting_acceptance`: store the result). `retake`: capture the current "
                         "step again (in `awaiting_acceptance`, `step` names which). `abort`: stop for good. "
                         "`accept`: store the reviewed result. An action the state does not allow is a 409 that "
                         "says what is possible.")
def procedure_action(procedure_id: IdPath, body: ProcedureAction, request: Request, session: SessionDep,
                     principal: Writer) -> ProcedurePublic:
    return service.act(session, _engine(request), procedure_id, body, principal)


@router.get("/api/procedures/{procedure_id}/events", response_model=list[EventPublic],
            summary="Who did what, when (every transition)")
def procedure_events(procedure_id: IdPath, session: SessionDep, principal: AnyRole) -> list[EventPublic]:
    return [EventPublic(at=e.at, actor=e.actor, action=e.action, from_state=e.from_state, to_state=e.to_state,
                        step_index=e.step_index, attempt=e.attempt, detail=e.detail)
            for e in service.events(session, procedure_id)]

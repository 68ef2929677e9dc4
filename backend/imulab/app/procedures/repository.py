"""All queries of the procedures domain."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session, defer

from ..captures.blob import pack, unpack
from ..units.models import Unit
from .models import ACTIVE_STATES, Procedure, ProcedureCapture, ProcedureEvent, ProcedureSlot


def add(session: Session, **fields) -> Procedure:
    row = Procedure(**fields)
    session.add(row)
    session.flush()
    return row


def begin_write(session: Session) -> None:
    """Start a fresh transaction that holds the write lock from its first statement.

    SQLite (WAL) cannot turn a read transaction into a write one once another
    connection has committed after it began ("database is locked" at once,
    whatever the busy timeout), and the runner threads commit at any moment.
    Ending the request's read transaction and opening the next with a write
    (one that changes nothing) makes SQLite wait for the lock instead.
    PostgreSQL needs none of this (row locks via SELECT ... FOR UPDATE).
    """
    if session.get_bind().dialect.name != "sqlite":
        return
    if session.in_transaction():
        session.rollback()
    session.execute(sa.text("UPDATE procedures SET id = id WHERE 0 = 1"))


def get(session: Session, procedure_id: int, *, for_update: bool = False) -> Procedure | None:
    q = sa.select(Procedure).where(Procedure.id == procedure_id)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def unit_of(session: Session, proc: Procedure, *, for_update: bool = False) -> Unit:
    q = sa.select(Unit).where(Unit.id == proc.unit_id)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)


def serials(session: Session, unit_ids) -> dict[int, str]:
    ids = set(unit_ids)
    if not ids:
        return {}
    return dict(session.execute(sa.select(Unit.id, Unit.serial).where(Unit.id.in_(ids))).all())


def for_unit(session: Session, unit_id: int, *, limit: int = 200) -> list[Procedure]:
    """The procedures with the unit in one of their slots."""
    mine = sa.select(ProcedureSlot.procedure_id).where(ProcedureSlot.unit_id == unit_id)
    q = (sa.select(Procedure).where(sa.or_(Procedure.unit_id == unit_id, Procedure.id.in_(mine)))
         .order_by(Procedure.created_at.desc(), Procedure.id.desc()).limit(limit))
    return list(session.scalars(q))


def listing(session: Session, *, active: bool | None = None, limit: int = 200) -> list[Procedure]:
    q = sa.select(Procedure).order_by(Procedure.created_at.desc(), Procedure.id.desc()).limit(limit)
    if active is True:
        q = q.where(Procedure.state.in_(ACTIVE_STATES))
    elif active is False:
        q = q.where(Procedure.state.not_in(ACTIVE_STATES))
    return list(session.scalars(q))


def active_ids(session: Session) -> list[int]:
    return list(session.scalars(sa.select(Procedure.id).where(Procedure.state.in_(ACTIVE_STATES))
                                .order_by(Procedure.id)))


def active_on_device(session: Session, device_id: str, *, exclude: int | None = None) -> Procedure | None:
    """An active procedure using the device (an active slot's IMU, its table or its chamber)."""
    slot_of = sa.select(ProcedureSlot.procedure_id).where(ProcedureSlot.imu_device == device_id,
                                                          ProcedureSlot.status == "active")
    q = sa.select(Procedure).where(Procedure.state.in_(ACTIVE_STATES),
                                   sa.or_(Procedure.id.in_(slot_of), Procedure.table_device == device_id,
                                          Procedure.chamber_device == device_id))
    if exclude is not None:
        q = q.where(Procedure.id != exclude)
    return session.scalar(q.order_by(Procedure.id).limit(1))


def add_slot(session: Session, **fields) -> ProcedureSlot:
    row = ProcedureSlot(**fields)
    session.add(row)
    return row


def slots(session: Session, procedure_id: int) -> list[ProcedureSlot]:
    """The procedure's slots in order (slot 0 first)."""
    q = (sa.select(ProcedureSlot).where(ProcedureSlot.procedure_id == procedure_id)
         .order_by(ProcedureSlot.slot_index))
    return list(session.scalars(q))


def slot_serials(session: Session, procedure_ids) -> dict[int, list[str]]:
    """procedure id -> the serials of its slots in order."""
    ids = set(procedure_ids)
    if not ids:
        return {}
    q = (sa.select(ProcedureSlot.procedure_id, Unit.serial).join(Unit, Unit.id == ProcedureSlot.unit_id)
         .where(ProcedureSlot.procedure_id.in_(ids)).order_by(ProcedureSlot.procedure_id, ProcedureSlot.slot_index))
    out: dict[int, list[str]] = {}
    for pid, serial in session.execute(q):
        out.setdefault(pid, []).append(serial)
    return out


def add_capture(session: Session, *, procedure_id: int, step_index: int, attempt: int, label: str, rate_hz: float,
                samples, missing: int, summary: dict, checks: list, passed: bool, started_at,
                slot_index: int = 0) -> ProcedureCapture:
    data, sha, (n, k) = pack(samples)
    row = ProcedureCapture(procedure_id=procedure_id, slot_index=slot_index, step_index=step_index, attempt=attempt, label=label,
                           status="pending", passed=passed, rate_hz=rate_hz, n_samples=n, n_channels=k,
                           missing=missing, data=data, sha256=sha, summary=summary, checks=checks,
                           started_at=started_at)
    session.add(row)
    session.flush()
    return row


def captures(session: Session, procedure_id: int, slot_index: int | None = None) -> list[ProcedureCapture]:
    """With their data; ``slot_index``: that slot's only."""
    q = (sa.select(ProcedureCapture).where(ProcedureCapture.procedure_id == procedure_id)
         .order_by(ProcedureCapture.slot_index, ProcedureCapture.step_index, ProcedureCapture.attempt))
    if slot_index is not None:
        q = q.where(ProcedureCapture.slot_index == slot_index)
    return list(session.scalars(q))


def capture_summaries(session: Session, procedure_id: int) -> list[ProcedureCapture]:
    """The captures without loading their data blobs."""
    q = (sa.select(ProcedureCapture).where(ProcedureCapture.procedure_id == procedure_id)
         .options(defer(ProcedureCapture.data))
         .order_by(ProcedureCapture.slot_index, ProcedureCapture.step_index, ProcedureCapture.attempt))
    return list(session.scalars(q))


def latest_capture(session: Session, procedure_id: int, step_index: int,
                   slot_index: int | None = None) -> ProcedureCapture | None:
    """The step's latest attempt (of any slot, or of ``slot_index``)."""
    q = (sa.select(ProcedureCapture)
         .where(ProcedureCapture.procedure_id == procedure_id, ProcedureCapture.step_index == step_index)
         .order_by(ProcedureCapture.attempt.desc()).limit(1))
    if slot_index is not None:
        q = q.where(ProcedureCapture.slot_index == slot_index)
    return session.scalar(q)


def samples(cap: ProcedureCapture):
    return unpack(cap.data, cap.n_samples, cap.n_channels, cap.sha256)


def add_event(session: Session, **fields) -> ProcedureEvent:
    ev = ProcedureEvent(**fields)
    session.add(ev)
    return ev


def events(session: Session, procedure_id: int) -> list[ProcedureEvent]:
    q = sa.select(ProcedureEvent).where(ProcedureEvent.procedure_id == procedure_id).order_by(ProcedureEvent.id)
    return list(session.scalars(q))


def unit_serial(session: Session, unit_id: int) -> str:
    return session.scalar(sa.select(Unit.serial).where(Unit.id == unit_id)) or "?"


def unit_of_slot(session: Session, row, *, for_update: bool = False) -> Unit:
    q = sa.select(Unit).where(Unit.id == row.unit_id)
    if for_update:
        q = q.with_for_update()
    return session.scalar(q)

"""Background jobs for long analyses (noise analyses, replays).

Work functions must end their read transaction (``session.rollback()``)
before the long computation: on SQLite every transaction holds the write lock
(``BEGIN IMMEDIATE``, see db.py), and progress is written from another session.

A job is a row (status queued -> running -> done | failed, progress 0..1)
whose inputs are already stored, so the work can be redone from the database
alone: a server killed mid-job picks its queued and running jobs up again on
the next start (:meth:`JobRunner.resume`).

``mode="thread"`` runs jobs on a small thread pool (the service); ``"inline"``
runs them in the request's thread right after its commit (tests that share
one rolled-back connection, where a second thread must not use it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from ..core.errors import InputError
from .db import utcnow

log = logging.getLogger("imulab.jobs")

#: job kind -> (ORM model, work function(session, row, progress) -> result dict)
_HANDLERS: dict[str, tuple[type, Callable]] = {}


def handler(kind: str, model: type):
    """Register the work function of a job kind."""

    def deco(fn):
        _HANDLERS[kind] = (model, fn)
        return fn

    return deco


class Progress:
    """Throttled progress writes (at most every 0.25 s) in their own session."""

    def __init__(self, factory: sessionmaker[Session], model: type, row_id: int):
        self.factory, self.model, self.row_id = factory, model, row_id
        self._last = 0.0

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        if now - self._last < 0.25 and fraction < 1.0:
            return
        self._last = now
        with self.factory() as s:
            s.execute(sa.update(self.model).where(self.model.id == self.row_id)
                      .values(progress=float(min(max(fraction, 0.0), 1.0))))
            s.commit()


class JobRunner:
    def __init__(self, factory: sessionmaker[Session], *, mode: str = "thread", workers: int = 1):
        self.factory = factory
        self.mode = mode
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="imulab-job") if mode == "thread" else None
        self._lock = threading.Lock()

    def submit(self, kind: str, row_id: int) -> Future | None:
        if self.mode == "inline":
            self._run(kind, row_id)
            return None
        return self._pool.submit(self._run, kind, row_id)

    def _run(self, kind: str, row_id: int) -> None:
        model, work = _HANDLERS[kind]
        with self.factory() as s:
            row = s.get(model, row_id)
            if row is None or row.status in ("done", "failed"):
                return
            row.status, row.progress = "running", 0.0
            s.commit()
            try:
                result = work(s, row, Progress(self.factory, model, row_id))
            except InputError as exc:
                s.rollback()
                row = s.get(model, row_id)
                row.status, row.error, row.finished_at = "failed", exc.to_dict(), utcnow()
                s.commit()
                return
            except Exception as exc:  # a bug must not leave the job "running" forever
                log.exception("job %s %s failed", kind, row_id)
                s.rollback()
                row = s.get(model, row_id)
                row.status, row.finished_at = "failed", utcnow()
                row.error = {"field": None, "message": f"internal error: {type(exc).__name__}: {exc}"}
                s.commit()
                return
            # End the work's read transaction first: on SQLite (WAL) a transaction that
            # began before the progress writes committed may not become a writer.
            s.rollback()
            row = s.get(model, row_id)
            row.result, row.status, row.progress, row.finished_at = result, "done", 1.0, utcnow()
            s.commit()

    def resume(self) -> int:
        """Resubmit every queued or running job (after a restart). Returns how many."""
        n = 0
        for kind, (model, _) in _HANDLERS.items():
            with self.factory() as s:
                ids = list(s.scalars(sa.select(model.id).where(model.status.in_(("queued", "running")))))
                if ids:
                    s.execute(sa.update(model).where(model.id.in_(ids)).values(status="queued", progress=0.0))
                    s.commit()
            for row_id in ids:
                self.submit(kind, row_id)
                n += 1
        return n

    def shutdown(self, wait: bool = True) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=not wait)

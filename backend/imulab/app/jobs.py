"""Background jobs for long analyses (noise analyses, replays, the demo drives) and certificate PDFs.

Work functions must end their read transaction (``session.rollback()``)
before the long computation: on SQLite every transaction holds the write lock
(``BEGIN IMMEDIATE``, see db.py), and progress is written from another session.

A job is a row (status queued -> running -> done | failed, progress 0..1)
whose inputs are already stored, so the work can be redone from the database
alone. Who runs it depends on the database (:func:`make_runner`):

* SQLite: the server itself, on a small thread pool (``mode="thread"``); a
  server killed mid-job picks its queued and running jobs up again on the next
  start (:meth:`JobRunner.resume`).
* PostgreSQL: the job engine (procrastinate, :mod:`imulab.app.job_engine`);
  the server only defers, and ``imulab worker`` processes run the jobs
  (:mod:`imulab.app.worker`). Without a running worker the jobs wait, queued.

``mode="inline"`` runs jobs in the request's thread right after its commit
(tests that share one rolled-back connection, where a second thread must not
use it).

Exactly one result per job, however often it runs (a worker killed mid-job, a
job handed back at shutdown, a defer repeated by the sweep): every status
write is conditional on the row not being finished (``done``/``failed``), so
the first run that finishes stores the result and every later one finds the
row finished and stores nothing. The row's primary key is the job's key.
"""

from __future__ import annotations

import importlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import wait as wait_for

import sqlalchemy as sa
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from ..core.errors import InputError
from .busy import is_busy
from .db import read_only, utcnow
from .handback import HandBack

log = logging.getLogger("imulab.jobs")

#: How long a job's status write is retried while the database is busy, s.
STATUS_RETRY_S = 60.0
#: How long a stopping server waits for its running jobs to hand back (at their next progress report), s.
HANDBACK_WAIT_S = 20.0
#: The statuses after which a job's row never changes again.
FINISHED = ("done", "failed")
#: The modules whose import registers the job handlers (a worker imports them all).
HANDLER_MODULES = ("imulab.app.analyses.service", "imulab.app.replays.job", "imulab.app.records.certificate_pdf")

#: job kind -> (ORM model, work function(session, row, progress) -> result dict); one kind per model.
_HANDLERS: dict[str, tuple[type, Callable]] = {}


def handler(kind: str, model: type):
    """Register the work function of a job kind."""

    def deco(fn):
        _HANDLERS[kind] = (model, fn)
        return fn

    return deco


def load_handlers() -> dict[str, tuple[type, Callable]]:
    """Import every module that registers a handler; the registry (kind -> (model, work))."""
    for name in HANDLER_MODULES:
        importlib.import_module(name)
    return _HANDLERS


def _unfinished(model: type, row_id: int):
    return sa.and_(model.id == row_id, model.status.not_in(FINISHED))


class Progress:
    """Throttled progress writes (at most every 0.25 s) in their own session.

    ``should_stop`` (the worker's "stop requested") is asked at every call:
    a job is handed back (:class:`HandBack`) at its next progress report.
    """

    def __init__(self, factory: sessionmaker[Session], model: type, row_id: int,
                 should_stop: Callable[[], bool] | None = None):
        self.factory, self.model, self.row_id = factory, model, row_id
        self.should_stop = should_stop
        self._last = 0.0

    def __call__(self, fraction: float) -> None:
        if self.should_stop is not None and self.should_stop():
            raise HandBack(f"job {self.row_id} handed back at {fraction:.0%}")
        now = time.monotonic()
        if now - self._last < 0.25 and fraction < 1.0:
            return
        self._last = now
        try:
            with self.factory() as s:
                s.execute(sa.update(self.model).where(self.model.id == self.row_id, self.model.status == "running")
                          .values(progress=float(min(max(fraction, 0.0), 1.0))))
                s.commit()
        except Exception as exc:  # progress is a hint: a busy database skips one update, not the job
            if not is_busy(exc):
                raise
            log.info("job %s: progress update skipped (database busy)", self.row_id)


def submit_after_commit(runner, kind: str, row_id: int) -> None:
    """Queue a stored job; after the commit nothing may fail the request (a lost submit is found again:
    at the next start on SQLite, by a worker's sweep on PostgreSQL)."""
    try:
        runner.submit(kind, row_id)
    except Exception:
        log.exception("job %s %s: could not be queued now; it is queued again later", kind, row_id)


def uses_engine(database_url: str, jobs_mode: str = "auto") -> bool:
    """Whether jobs go to the job engine (PostgreSQL, ``auto``/``engine``) or run in the server."""
    if jobs_mode in ("thread", "inline"):
        return False
    postgres = make_url(database_url).get_backend_name() == "postgresql"
    if jobs_mode == "engine" and not postgres:
        raise ValueError("the job engine needs PostgreSQL; on SQLite the server runs the jobs itself")
    return postgres


def make_runner(factory: sessionmaker[Session], database_url: str, jobs_mode: str = "auto"):
    """The server's runner: the job engine on PostgreSQL, the server's own thread pool on SQLite."""
    if uses_engine(database_url, jobs_mode):
        # Only on PostgreSQL: procrastinate (and its pool) stays unloaded on SQLite.
        from .job_engine import EngineRunner

        return EngineRunner(database_url)
    return JobRunner(factory, mode="inline" if jobs_mode == "inline" else "thread")


class JobRunner:
    """Runs jobs in this process (daemon threads, or inline); :meth:`run` is also what a worker calls.

    The threads are daemon threads fed from a queue, not a ``ThreadPoolExecutor``: a stopping server
    waits a bounded time for its running job to hand back (:meth:`shutdown`), and then must be able to
    exit even if the job computes on without a progress report, which an executor's threads (joined
    at exit) do not allow. The job's row is queued again then; the next start runs it.
    """

    def __init__(self, factory: sessionmaker[Session], *, mode: str = "thread", workers: int = 1):
        self.factory = factory
        self.mode = mode
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._todo: queue.Queue = queue.Queue()
        self._running: dict[Future, tuple[str, int]] = {}
        self._threads = [threading.Thread(target=self._serve, name=f"imulab-job-{i}", daemon=True)
                         for i in range(workers)] if mode == "thread" else []
        for t in self._threads:
            t.start()

    def submit(self, kind: str, row_id: int) -> Future | None:
        if self.mode == "inline":
            self.run(kind, row_id)
            return None
        future: Future = Future()
        self._todo.put((future, kind, row_id))
        return future

    def _serve(self) -> None:
        """A job thread: run queued jobs until the runner stops."""
        while not self._stopping.is_set():
            try:
                future, kind, row_id = self._todo.get(timeout=0.5)
            except queue.Empty:
                continue
            if not future.set_running_or_notify_cancel():
                continue
            with self._lock:
                self._running[future] = (kind, row_id)
            try:
                future.set_result(self._run_until_stopped(kind, row_id))
            except BaseException as exc:  # the future carries it (run() has already written the row)
                future.set_exception(exc)
            finally:
                with self._lock:
                    self._running.pop(future, None)

    def _run_until_stopped(self, kind: str, row_id: int) -> str:
        """:meth:`run` on a job thread: a stopping server hands the job back (queued again) at its next
        progress report; :meth:`resume` at the next start runs it again."""
        try:
            return self.run(kind, row_id, should_stop=self._stopping.is_set)
        except HandBack:
            return "handed back"

    def _set(self, model: type, row_id: int, **values) -> bool:
        """Write a job's status in its own short transaction, retried while the database is busy.

        The write applies only while the row is unfinished; returns whether it
        applied (False: another run finished the job first). A failure must
        never leave a job "running": the write is retried with backoff for up
        to ~:data:`STATUS_RETRY_S`; if the database stays busy past that, the
        job is found again (resume at the next start; a worker's sweep).
        """
        delay, deadline = 0.05, time.monotonic() + STATUS_RETRY_S
        while True:
            try:
                with self.factory() as s:
                    done = s.execute(sa.update(model).where(_unfinished(model, row_id)).values(**values)).rowcount
                    s.commit()
                return bool(done)
            except Exception as exc:
                if not is_busy(exc) or time.monotonic() + delay > deadline:
                    log.exception("job %s: could not write %s", row_id, sorted(values))
                    raise
                time.sleep(delay)
                delay = min(delay * 2, 2.0)

    def run(self, kind: str, row_id: int, should_stop: Callable[[], bool] | None = None) -> str:
        """Run one job to its end; returns the row's outcome: ``done``, ``failed`` or ``skipped``.

        ``skipped``: the row is gone or already finished (by another run).
        Raises :class:`HandBack` (the row is queued again) when ``should_stop``
        turns true at a progress report.
        """
        model, work = _HANDLERS[kind]
        with read_only(), self.factory() as s:  # a read: no write lock while checking
            row = s.get(model, row_id)
            if row is None or row.status in FINISHED:
                return "skipped"
            s.rollback()
        if not self._set(model, row_id, status="running", progress=0.0):
            return "skipped"
        with self.factory() as s:
            try:
                with read_only():  # load the row, then hold nothing: the work may compute for minutes
                    row = s.get(model, row_id)
                    s.commit()
                result = work(s, row, Progress(self.factory, model, row_id, should_stop))
            except HandBack:
                s.rollback()
                self._set(model, row_id, status="queued", progress=0.0)
                log.info("job %s %s handed back to the queue", kind, row_id)
                raise
            except InputError as exc:
                s.rollback()
                self._set(model, row_id, status="failed", error=exc.to_dict(), finished_at=utcnow())
                return "failed"
            except Exception as exc:  # a bug (or a busy database) must not leave the job "running" forever
                if should_stop is not None and should_stop():  # the stop's doing (its connections closing)
                    s.rollback()
                    self._set(model, row_id, status="queued", progress=0.0)
                    log.info("job %s %s stopped with the runner (%s); handed back to the queue", kind, row_id,
                             type(exc).__name__)
                    raise HandBack(f"job {row_id} stopped with the runner") from exc
                log.exception("job %s %s failed", kind, row_id)
                s.rollback()
                self._set(model, row_id, status="failed", finished_at=utcnow(),
                          error={"field": None, "message": f"internal error: {type(exc).__name__}: {exc}"})
                return "failed"
            # End the work's read transaction first: on SQLite (WAL) a transaction that
            # began before the progress writes committed may not become a writer.
            s.rollback()
        if not self._set(model, row_id, result=result, status="done", progress=1.0, finished_at=utcnow()):
            log.warning("job %s %s: finished by another run first; this run's result is not stored", kind, row_id)
            return "skipped"
        return "done"

    def resume(self) -> int:
        """Resubmit every queued or running job (after a restart). Returns how many."""
        n = 0
        for kind, (model, _) in load_handlers().items():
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
        """Stop: jobs not started stay queued (the next start resumes them); a running job is handed back
        at its next progress report. ``wait``: wait for that, at most :data:`HANDBACK_WAIT_S`; a job still
        running then is queued again in the database (its thread dies with the process; should it still
        finish first, its conditional write stores the one result)."""
        self._stopping.set()
        while True:
            try:
                self._todo.get_nowait()[0].cancel()
            except queue.Empty:
                break
        with self._lock:
            running = dict(self._running)
        if not wait or not running:
            return
        _, late = wait_for(list(running), timeout=HANDBACK_WAIT_S)
        for future in late:
            kind, row_id = running[future]
            model = _HANDLERS[kind][0]
            with self.factory() as s:
                s.execute(sa.update(model).where(model.id == row_id, model.status == "running")
                          .values(status="queued", progress=0.0))
                s.commit()
            log.warning("job %s %s still running at shutdown (no progress report within %.0f s): queued again, "
                        "the next start runs it", kind, row_id, HANDBACK_WAIT_S)

"""The job engine on PostgreSQL: procrastinate, in the same database as the results.

Why procrastinate (and not Celery or Dramatiq on the Redis or RabbitMQ the
machine also runs): a lab that runs imulab on PostgreSQL already has
everything it needs, with no new server to install, secure and back up. Jobs
live in the same database as the rows they compute, so a job is deferred,
found again and finished against one source of truth: the job's inputs are
stored rows, its result is a column of its own row, and a lost defer or a
killed worker is repaired by looking at both in one database
(:func:`sweep`). Its workers use LISTEN/NOTIFY (a deferred job starts at once,
no polling delay), heartbeats (a worker killed with SIGKILL is noticed), and
locks (two runs of one job never overlap). It is a maintained library made for
exactly this.

Layout: procrastinate's tables live in the PostgreSQL schema
:data:`SCHEMA` (migration ``0010_jobs``); its connections set ``search_path``
to it. One task, :data:`TASK` ``(kind, row_id)``, runs every job kind through
:meth:`imulab.app.jobs.JobRunner.run`, whose writes are conditional on the row
being unfinished: whatever runs twice, one result is stored.

* The server defers (:class:`EngineRunner`); it never runs a job.
* ``imulab worker`` runs them (:mod:`imulab.app.worker`) and repairs: jobs of
  workers whose heartbeat stopped go back to the queue, rows that lost their
  job are deferred again, and a row whose job failed :data:`MAX_RUNS` times is
  marked failed.
"""

from __future__ import annotations

import logging
import threading

import procrastinate
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import make_url

from .db import utcnow
from .handback import HandBack

log = logging.getLogger("imulab.jobs")

#: The PostgreSQL schema of procrastinate's tables (migration 0010_jobs).
SCHEMA = "procrastinate"
#: The one procrastinate task: ``imulab.job(kind=..., row_id=...)``.
TASK = "imulab.job"
#: Runs of one row's job (failed for a reason other than the handler's own) before the row is marked failed.
MAX_RUNS = 5


def conninfo(database_url: str) -> str:
    """The libpq connection string of a SQLAlchemy PostgreSQL URL (``postgresql+psycopg://...``)."""
    u = make_url(database_url)
    if u.get_backend_name() != "postgresql":
        raise ValueError(f"the job engine needs PostgreSQL, not {u.get_backend_name()}")
    return u.set(drivername="postgresql").render_as_string(hide_password=False)


def _pool_args(database_url: str, min_size: int, max_size: int) -> dict:
    return {"conninfo": conninfo(database_url), "min_size": min_size, "max_size": max_size,
            "kwargs": {"options": f"-c search_path={SCHEMA}"}}


def job_lock(kind: str, row_id: int) -> str:
    """procrastinate's lock of a job: two runs of one row's job never overlap."""
    return f"imulab:{kind}:{row_id}"


class JobFailed(Exception):
    """The handler failed; its row already says ``failed`` with the error (reported to procrastinate too)."""


class RetryStrategy(procrastinate.BaseRetryStrategy):
    """procrastinate's retry strategy for :data:`TASK`.

    A job handed back at a worker's shutdown runs again at once; a job that
    failed because its status could not be written (the database was
    unreachable) runs again after a backoff (1, 2, 4 ... s), :data:`MAX_RUNS`
    runs in all; a handler's own failure is never retried (its row says
    ``failed`` with the error).
    """

    def get_retry_decision(self, *, exception, job):
        if isinstance(exception, HandBack):
            return procrastinate.RetryDecision(retry_in={"seconds": 0})
        if isinstance(exception, JobFailed) or job.attempts + 1 >= MAX_RUNS:
            return None
        return procrastinate.RetryDecision(retry_in={"seconds": min(2 ** job.attempts, 60)})


def make_app(database_url: str, *, sync: bool, min_size: int = 1, max_size: int = 4):
    """A procrastinate App on the database (``sync``: for deferring from the server's threads)."""
    args = _pool_args(database_url, min_size, max_size)
    connector = procrastinate.SyncPsycopgConnector(**args) if sync else procrastinate.PsycopgConnector(**args)
    return procrastinate.App(connector=connector)


class EngineRunner:
    """The server's side on PostgreSQL: :meth:`submit` defers a job; ``imulab worker`` runs it."""

    mode = "engine"

    def __init__(self, database_url: str):
        self.database_url = database_url
        self._app = None
        self._lock = threading.Lock()

    def _opened(self):
        with self._lock:  # opened at the first defer: a server starts without waiting for the pool
            if self._app is None:
                app = make_app(self.database_url, sync=True)
                app.open()
                self._app = app
            return self._app

    def submit(self, kind: str, row_id: int) -> int:
        """Defer ``kind`` of row ``row_id``; the procrastinate job id."""
        job_id = self._opened().configure_task(TASK, lock=job_lock(kind, row_id)).defer(kind=kind, row_id=row_id)
        log.info("job %s %s deferred to the job engine (procrastinate job %s)", kind, row_id, job_id)
        return job_id

    def resume(self) -> int:
        """Nothing to do at a server's start: the workers find jobs that lost their defer (:func:`sweep`)."""
        return 0

    def shutdown(self, wait: bool = True) -> None:
        with self._lock:
            if self._app is not None:
                self._app.close()
                self._app = None


def sweep(factory, handlers: dict, *, older_than_s: float) -> tuple[list[tuple[str, int]], int]:
    """Rows that need their job again, and how many rows were given up as failed.

    A row queued or running, older than ``older_than_s``, with no job to do or
    doing, lost its defer (the server could not reach the engine after its
    commit): it is returned, to be deferred again. A row whose job ended
    failed while the row is unfinished (its :data:`MAX_RUNS` runs could not
    write the row) is marked failed instead, with a message saying so.
    """
    again: list[tuple[str, int]] = []
    gave_up = 0
    jobs = sa.table("procrastinate_jobs", sa.column("task_name"), sa.column("status"), sa.column("args", JSONB),
                    schema=SCHEMA)
    for kind, (model, _) in handlers.items():
        row_id = sa.cast(jobs.c.args["row_id"].astext, sa.Integer)
        status = sa.cast(jobs.c.status, sa.Text)  # an enum of procrastinate's schema
        mine = sa.and_(jobs.c.task_name == TASK, jobs.c.args["kind"].astext == kind, row_id == model.id)
        live = sa.exists().where(mine, status.in_(("todo", "doing")))
        failed = sa.select(sa.func.count()).where(mine, status == "failed").scalar_subquery()
        cutoff = sa.func.now() - sa.func.make_interval(0, 0, 0, 0, 0, 0, older_than_s)
        with factory() as s:
            rows = s.execute(sa.select(model.id, failed.label("failed")).where(
                model.status.in_(("queued", "running")), model.created_at < cutoff, ~live)).all()
            for rid, n_failed in rows:
                if n_failed:
                    s.execute(sa.update(model).where(model.id == rid, model.status.not_in(("done", "failed"))).values(
                        status="failed", finished_at=utcnow(),
                        error={"field": None, "message": f"the job ran {MAX_RUNS} times without storing a result "
                                                         "(see the worker's log); submit it again"}))
                    gave_up += 1
                else:
                    again.append((kind, rid))
            s.commit()
    return again, gave_up

"""``imulab worker``: a process that runs background jobs from the job engine (PostgreSQL).

Any number of workers may run, on any host that reaches the database; each
runs one job at a time by default (``--concurrency``), the analyses being
CPU-bound. Next to procrastinate's own loop (fetch, run, heartbeat), every
worker repairs, every ``recover_s``:

* jobs of a worker whose heartbeat is older than ``stalled_s`` (killed, or its
  host lost) go back to the queue, and another worker runs them from the
  stored inputs; the row's conditional writes store one result whatever ran;
* rows that lost their defer are deferred again (:func:`job_engine.sweep`).

SIGTERM or SIGINT stops a worker gracefully: it takes no new job, lets the
current one finish for up to ``shutdown_timeout_s``, then hands it back to the
queue (at the job's next progress report) and exits 0. A second signal ends it
at once; its job is then recovered like a killed worker's.

On SQLite there is no job engine: ``imulab serve`` runs the jobs itself, and
``imulab worker`` says so and exits with status 2.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import sys
import time
from dataclasses import dataclass

from sqlalchemy.engine import make_url

from ..core import allan, fusion, lazy, nav
from . import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from .db import current_revision, head_revision, make_engine, make_sessionmaker
from .job_engine import MAX_RUNS, TASK, JobFailed, RetryStrategy, job_lock, make_app, sweep
from .jobs import JobRunner, load_handlers

log = logging.getLogger("imulab.worker")

#: Exit status when there is nothing for a worker to do (SQLite) or no usable database.
EXIT_UNUSABLE = 2


@dataclass(frozen=True)
class WorkerOptions:
    database_url: str
    concurrency: int = 1
    name: str | None = None
    #: Seconds between the worker's heartbeats.
    heartbeat_s: float = 10.0
    #: A worker silent for this long is taken for dead and its jobs run again elsewhere.
    stalled_s: float = 30.0
    #: Seconds between two repair rounds (stalled jobs, lost defers).
    recover_s: float = 10.0
    #: How long a stopping worker lets its current job run before handing it back.
    shutdown_timeout_s: float = 60.0
    #: How long to wait for the database's schema (``imulab db upgrade``) at start.
    wait_schema_s: float = 60.0


def _schema_ready(engine) -> bool:
    try:
        return current_revision(engine) == head_revision()
    except Exception:  # unreachable, or no alembic_version yet
        return False


def _wait_for_schema(engine, opts: WorkerOptions, shown: str) -> bool:
    deadline = time.monotonic() + opts.wait_schema_s
    said = False
    while not _schema_ready(engine):
        if time.monotonic() > deadline:
            return False
        if not said:
            log.warning("waiting for the database %s to be upgraded (imulab db upgrade, or imulab serve)", shown)
            said = True
        time.sleep(1.0)
    return True


def _warm_kernels() -> None:
    """Load the numba kernels from their cache before the first job (it would otherwise pay ~1 s or more)."""
    try:
        allan.warm_up()
        nav.warm_up()
        fusion.warm_up()  # the replays' filter
        lazy.load_all()  # scipy and pywt, which the core loads at first use: before the first job, not in it
    except Exception:
        log.warning("numba kernels not warmed", exc_info=True)


def _register_task(papp, runner):
    """The one task: run ``kind`` of ``row_id`` through the runner, asking procrastinate whether to stop.

    Any abort (the worker stopping, an operator's request) hands the job back at its next progress report.
    """
    @papp.task(name=TASK, pass_context=True, retry=RetryStrategy())
    def run_job(context, kind: str, row_id: int) -> str:
        outcome = runner.run(kind, row_id, should_stop=lambda: context.abort_reason() is not None)
        if outcome == "failed":
            raise JobFailed(f"{kind} {row_id} failed (the error is stored with it)")
        return outcome

    return run_job


async def _repair(papp, factory, handlers, opts: WorkerOptions) -> None:
    """One repair round: stalled jobs back to the queue, lost defers deferred again."""
    for job in await papp.job_manager.get_stalled_jobs(task_name=TASK, seconds_since_heartbeat=opts.stalled_s):
        try:
            await papp.job_manager.retry_job(job)
            log.warning("job %s %s: its worker stopped answering; back in the queue (procrastinate job %s)",
                        job.task_kwargs.get("kind"), job.task_kwargs.get("row_id"), job.id)
        except Exception as exc:  # another worker took it back first
            log.info("stalled job %s not retried here: %s", job.id, exc)
    again, gave_up = await asyncio.to_thread(sweep, factory, handlers, older_than_s=opts.stalled_s)
    for kind, row_id in again:
        job_id = await papp.configure_task(TASK, lock=job_lock(kind, row_id)).defer_async(kind=kind, row_id=row_id)
        log.warning("job %s %s had no job in the engine; deferred again (procrastinate job %s)", kind, row_id, job_id)
    if gave_up:
        log.error("%d job(s) marked failed after %d runs that stored no result", gave_up, MAX_RUNS)


async def _repair_loop(papp, factory, handlers, opts: WorkerOptions) -> None:
    while True:
        try:
            await _repair(papp, factory, handlers, opts)
        except asyncio.CancelledError:
            raise
        except Exception:  # a database hiccup: the next round tries again
            log.exception("repair round failed")
        await asyncio.sleep(opts.recover_s)


async def _main(opts: WorkerOptions, factory) -> None:
    handlers = load_handlers()
    await asyncio.to_thread(_warm_kernels)
    runner = JobRunner(factory, mode="inline")
    papp = make_app(opts.database_url, sync=False, min_size=2, max_size=4 + opts.concurrency)
    _register_task(papp, runner)
    async with papp.open_async():
        repair = asyncio.create_task(_repair_loop(papp, factory, handlers, opts), name="imulab-repair")
        log.info("worker %s ready: kinds %s, concurrency %d", opts.name, ", ".join(sorted(handlers)), opts.concurrency)
        try:
            await papp.run_worker_async(
                name=opts.name, concurrency=opts.concurrency, wait=True, listen_notify=True,
                fetch_job_polling_interval=min(5.0, opts.recover_s),
                update_heartbeat_interval=opts.heartbeat_s, stalled_worker_timeout=opts.stalled_s,
                shutdown_graceful_timeout=opts.shutdown_timeout_s, install_signal_handlers=True)
        finally:
            repair.cancel()
            try:
                await repair
            except (asyncio.CancelledError, Exception):
                pass
    log.info("worker %s stopped", opts.name)


def run_worker(opts: WorkerOptions) -> int:
    """The ``imulab worker`` command; its exit status."""
    u = make_url(opts.database_url)
    shown = u.render_as_string(hide_password=True)
    if u.get_backend_name() != "postgresql":
        print(f"imulab worker: not needed with {u.get_backend_name()} ({shown}): on the embedded SQLite database "
              "`imulab serve` runs the background jobs itself (one process holds SQLite's write lock best). "
              "Worker processes are for PostgreSQL: give --database postgresql+psycopg://user@host/db "
              "(or IMULAB_DATABASE_URL).", file=sys.stderr)
        return EXIT_UNUSABLE
    problem = (opts.concurrency < 1 and "--concurrency must be 1 or more") or \
        (min(opts.heartbeat_s, opts.recover_s) <= 0 and "--heartbeat-s and --recover-s must be more than 0") or \
        (opts.stalled_s <= opts.heartbeat_s and "--stalled-s must be longer than --heartbeat-s (else a live worker "
                                                "is taken for dead)") or \
        (opts.shutdown_timeout_s < 0 and "--shutdown-timeout-s must be 0 or more")
    if problem:
        print(f"imulab worker: {problem}", file=sys.stderr)
        return EXIT_UNUSABLE
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    opts = opts if opts.name else WorkerOptions(**{**opts.__dict__, "name": f"{socket.gethostname()}-{os.getpid()}"})
    engine = make_engine(opts.database_url)
    try:
        if not _wait_for_schema(engine, opts, shown):
            print(f"imulab worker: the database {shown} is not upgraded to this version's schema (or cannot be "
                  "reached); run `imulab db upgrade --database URL` first", file=sys.stderr)
            return EXIT_UNUSABLE
        log.info("imulab worker %s on %s", opts.name, shown)
        asyncio.run(_main(opts, make_sessionmaker(engine)))
    finally:
        engine.dispose()
    return 0

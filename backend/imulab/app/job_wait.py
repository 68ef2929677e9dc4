"""Awaiting a background job's row without holding a thread or a database connection.

A request that waits for a job (a certificate PDF, a replay's long poll) runs
on the event loop: it reads the job's row in one short call on a worker
thread (its transaction ended at once, so the connection goes back to the
pool), then sleeps with ``asyncio.sleep``, the sleeps doubling from
``first_s`` up to ``max_s``, until the row is finished or the wait is over.
A hundred such waits hold no thread between their reads, so the thread pool
(which serves every sync route, ``GET /api/health`` included) stays free.

Why polling the row and not the pub/sub channel (:mod:`imulab.app.pubsub`):
the row is the truth on every backend (a job run by this server's own thread
on SQLite, by an ``imulab worker`` on another host on PostgreSQL), a missed
notification could never make a wait miss the end, and a read every second at
most per waiting request is cheap beside a print of seconds.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import TypeVar

from starlette.concurrency import run_in_threadpool

T = TypeVar("T")


async def until(read: Callable[[], T], finished: Callable[[T], bool], wait_s: float, *,
                first_s: float = 0.05, max_s: float = 1.0) -> tuple[T, float]:
    """Await ``read()`` (a short blocking read, run on a worker thread) until ``finished`` of it, or ``wait_s``.

    Parameters
    ----------
    read : callable
        Reads the row and ends its transaction; called at once, then after
        each sleep, and once more at the end of the wait (so the answer is as
        fresh as the deadline).
    finished : callable
        Whether a value read ends the wait.
    wait_s : float
        Longest wait, s (0: one read).
    first_s, max_s : float
        The first sleep and the longest one, s (each sleep twice the one
        before: a job that ends soon is seen soon, a long one costs a read
        per ``max_s``).

    Returns
    -------
    (value, waited_s)
        The last value read and the seconds waited.
    """
    t0 = time.monotonic()
    delay = first_s
    while True:
        value = await run_in_threadpool(read)
        waited = time.monotonic() - t0
        if finished(value) or waited >= wait_s:
            return value, waited
        await asyncio.sleep(min(delay, wait_s - waited))
        delay = min(delay * 2, max_s)

"""A busy database: bounded waits, then 503 with ``Retry-After`` (never 500).

Every wait for the database is bounded by ``IMULAB_DB_BUSY_TIMEOUT_S``
(default :data:`DEFAULT_BUSY_TIMEOUT_S`): the SQLite write lock (an in-process
gate plus SQLite's own busy timeout for other processes, see db.py), a
PostgreSQL row or key lock (``lock_timeout``), and a free connection in the
pool. Past it, the request stops with nothing stored and the answer is 503 with
``Retry-After``, so a fixture retries (with the same ``Idempotency-Key``) rather
than reporting a server fault.
"""

from __future__ import annotations

import sqlalchemy as sa

from .config import DEFAULT_BUSY_TIMEOUT_S, get_settings  # noqa: F401  (the default, re-exported)
from .errors import Unavailable

#: Seconds a client is asked to wait before it retries.
RETRY_AFTER_S = 2

#: SQLite's messages for a lock it could not get in time.
_SQLITE_BUSY = ("database is locked", "database table is locked", "database is busy")
#: PostgreSQL SQLSTATEs of a transient conflict: lock_not_available, serialization_failure,
#: deadlock_detected, too_many_connections, cannot_connect_now.
_PG_BUSY = {"55P03", "40001", "40P01", "53300", "57P03"}


def busy_timeout_s() -> float:
    return get_settings().db_busy_timeout_s


class Busy(Unavailable):
    """The database stayed busy past the bound: 503 with Retry-After (``message`` says which wait, for the log)."""

    def __init__(self, message: str = "the database is busy", retry_after: int = RETRY_AFTER_S):
        super().__init__("the database is busy (other requests are being stored); nothing was stored: retry in "
                         f"{retry_after} s, with the same Idempotency-Key", headers={"Retry-After": str(retry_after)})
        self.log_message, self.retry_after = message, retry_after


def is_busy(exc: BaseException) -> bool:
    """True for a transient lock/connection shortage (worth a retry), False for anything else."""
    if isinstance(exc, Busy | sa.exc.TimeoutError):
        return True
    if isinstance(exc, sa.exc.DBAPIError):
        orig = exc.orig
        code = getattr(orig, "sqlstate", None) or getattr(getattr(orig, "diag", None), "sqlstate", None)
        if code in _PG_BUSY:
            return True
        return any(m in str(orig).lower() for m in _SQLITE_BUSY)
    return False

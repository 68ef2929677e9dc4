"""Callbacks and a status that threads wait on: what every device stream shares.

:class:`Hub` is a thread-safe list of subscribers (a failing one is logged,
never fatal); :class:`StatusMixin` gives a stream its ``status``/``message``,
told to the ``status_hub`` subscribers on each change and awaited with
:meth:`~StatusMixin.wait_status`; :func:`call_soon` inside :func:`batched` posts
a thread's callbacks to each event loop once per batch. The GX3 and GPS streams
(:mod:`imulab.devices.manager`) and a MAVLink vehicle
(:mod:`imulab.devices.mavlink`) use both.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

_local = threading.local()


def call_soon(loop, fn, *args) -> None:
    """``loop.call_soon_threadsafe(fn, *args)``; inside a :func:`batched` block the call is collected and
    posted with the block's other calls for that loop, in one ``call_soon_threadsafe`` at the block's end
    (a loop woken once per port tick, not once per unit and block). A closed loop is skipped."""
    batch = getattr(_local, "batch", None)
    if batch is not None:
        batch.setdefault(loop, []).append((fn, args))
        return
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:  # the loop is closed (server stopping)
        pass


def _run_calls(calls):
    for fn, args in calls:
        try:
            fn(*args)
        except Exception:
            log.exception("device callback failed in the event loop")


@contextlib.contextmanager
def batched():
    """Collect the :func:`call_soon` calls made in this thread until the block ends (nested: the outer one)."""
    if getattr(_local, "batch", None) is not None:
        yield
        return
    _local.batch = {}
    try:
        yield
    finally:
        batch, _local.batch = _local.batch, None
        for loop, calls in batch.items():
            try:
                loop.call_soon_threadsafe(_run_calls, calls)
            except RuntimeError:
                pass


class Hub:
    """Thread-safe list of callbacks; ``on_change()`` (optional) is called after each add and remove."""

    def __init__(self, on_change: Callable[[], None] | None = None):
        self._lock = threading.Lock()
        self._subs: list[Callable] = []
        self._on_change = on_change

    def __len__(self) -> int:
        with self._lock:
            return len(self._subs)

    def add(self, cb) -> Callable[[], None]:
        """Subscribe ``cb``; returns the function that unsubscribes it."""
        with self._lock:
            self._subs.append(cb)
        if self._on_change is not None:
            self._on_change()

        def remove():
            with self._lock:
                if cb in self._subs:
                    self._subs.remove(cb)
            if self._on_change is not None:
                self._on_change()

        return remove

    def emit(self, *args):
        with self._lock:
            subs = list(self._subs)
        for cb in subs:
            try:
                cb(*args)
            except Exception:  # a subscriber bug must not stop the reader
                log.exception("device subscriber failed")


class StatusMixin:
    """``status`` and ``message`` under the condition ``_status_cv``, told to ``status_hub`` on change.

    The class sets ``status``, ``message``, ``status_hub`` (a :class:`Hub`) and
    ``_status_cv`` (a :class:`threading.Condition`) in its ``__init__``.
    """

    status: str
    message: str
    status_hub: Hub
    _status_cv: threading.Condition

    def _set_status(self, status: str, message: str = ""):
        with self._status_cv:
            changed = (status, message) != (self.status, self.message)
            self.status, self.message = status, message
            self._status_cv.notify_all()
        if changed:
            self.status_hub.emit(self, status, message)

    def wait_status(self, statuses, timeout: float) -> str:
        """Block until the status is one of ``statuses`` (or timeout); returns it."""
        end = time.monotonic() + timeout
        with self._status_cv:
            while self.status not in statuses:
                left = end - time.monotonic()
                if left <= 0:
                    break
                self._status_cv.wait(left)
            return self.status

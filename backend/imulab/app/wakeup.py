"""A condition that threads notify and coroutines await: long polls that hold no thread.

The procedures' long poll (``GET /api/procedures/{id}?known=&wait_s=``) waits
for a key that a runner thread, a request's commit or the pub/sub listener
thread changes. Waiting on a :class:`threading.Condition` would hold one of
the pool's threads (40, shared by every sync route) for up to 5 s per poll; a
:class:`Wakeup` is that condition, and :meth:`Wakeup.wait_for_async` waits on
the event loop instead: ``notify_all`` (called by a thread, with the lock
held) sets the waiting coroutines' events through their loops.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable


class Wakeup(threading.Condition):
    """:class:`threading.Condition` whose ``notify_all`` also wakes :meth:`wait_for_async` on event loops."""

    def __init__(self):
        super().__init__()
        self._loops: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()

    def notify_all(self) -> None:
        super().notify_all()
        for loop, event in list(self._loops):
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # that loop is closed (its server stopped): nobody left to wake
                self._loops.discard((loop, event))

    async def wait_for_async(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Await until ``predicate()`` (evaluated with the lock held, on the loop: keep it a quick look) is
        true, or ``timeout`` s; returns its last value, as :meth:`threading.Condition.wait_for` does."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            event = asyncio.Event()
            with self:
                result = predicate()
                left = deadline - loop.time()
                if result or left <= 0:
                    return result
                self._loops.add((loop, event))
            try:
                await asyncio.wait_for(event.wait(), left)
            except TimeoutError:
                pass
            finally:
                with self:
                    self._loops.discard((loop, event))

"""imulab.app.wakeup.Wakeup: the procedures' long polls wait on the event loop, woken by threads.

No timed asserts: what is checked is order and completion (the pool's threads serve other work while every
wait is pending; a notify from another thread ends them all).
"""

from __future__ import annotations

import asyncio
import threading

from anyio import to_thread

from imulab.app.wakeup import Wakeup

#: More than anyio's default thread limiter (40), which every sync route shares.
N_WAITS = 60
#: Bound of a wait that should end by a notify (only reached by a broken Wakeup).
LONG_S = 120.0


def test_waits_hold_no_thread_and_a_thread_wakes_them_all():
    cond, changed = Wakeup(), []

    async def scenario():
        waits = [asyncio.create_task(cond.wait_for_async(lambda: bool(changed), LONG_S)) for _ in range(N_WAITS)]
        await asyncio.sleep(0)  # every wait has looked and is pending
        # The pool's threads are all free: 60 blocking calls at once complete while the waits are pending.
        assert await asyncio.gather(*(to_thread.run_sync(lambda: 1) for _ in range(N_WAITS))) == [1] * N_WAITS
        assert not any(w.done() for w in waits)

        def change():
            with cond:
                changed.append(True)
                cond.notify_all()

        threading.Thread(target=change).start()
        return await asyncio.gather(*waits)

    assert asyncio.run(scenario()) == [True] * N_WAITS
    assert not cond._loops  # every waiter took itself off


def test_a_wait_ends_false_after_its_timeout_and_true_at_once_when_already_true():
    cond = Wakeup()

    async def scenario():
        return await cond.wait_for_async(lambda: False, 0.01), await cond.wait_for_async(lambda: True, LONG_S)

    assert asyncio.run(scenario()) == (False, True)


def test_threads_still_wait_on_it_as_on_a_condition():
    cond, changed, got = Wakeup(), [], []

    def waiter():
        with cond:
            got.append(cond.wait_for(lambda: bool(changed), LONG_S))

    t = threading.Thread(target=waiter)
    t.start()
    with cond:
        changed.append(True)
        cond.notify_all()
    t.join(LONG_S)
    assert got == [True]

"""The shared reading path of issue 14 item 4: one port selector and one dispatch thread for every unit, one
event-loop wake-up per tick, and one simulator thread (SimHost) for many units.

Counted, not timed: records a unit's timer says it sent against the records delivered; calls posted to a
loop against the batches that carried them.
"""

from __future__ import annotations

import threading

import numpy as np

from imulab.devices import gx3, hub
from imulab.devices.manager import DeviceManager
from imulab.devices.simulators import SimHost, SimulatedGX3


class _Loop:
    """Stands in for an asyncio loop: counts the call_soon_threadsafe calls and runs them at once."""

    def __init__(self):
        self.posts = 0

    def call_soon_threadsafe(self, fn, *args):
        self.posts += 1
        fn(*args)


def test_a_batch_posts_once_per_loop():
    a, b, seen = _Loop(), _Loop(), []
    with hub.batched():
        for i in range(5):
            hub.call_soon(a, seen.append, ("a", i))
            hub.call_soon(b, seen.append, ("b", i))
        with hub.batched():  # nested: the outer batch posts
            hub.call_soon(a, seen.append, ("a", 5))
        assert seen == []  # nothing runs before the batch ends
    assert (a.posts, b.posts) == (1, 1)
    assert [x for x in seen if x[0] == "a"] == [("a", i) for i in range(6)]  # in order
    hub.call_soon(a, seen.append, ("a", 6))  # outside a batch: posted at once
    assert a.posts == 2 and seen[-1] == ("a", 6)


def test_units_on_one_simulator_thread_and_one_selector_lose_nothing(tmp_path):
    """Four units served by one SimHost thread, read by the manager's shared selector: every record between
    the first and the last delivered arrives, in order, with no gap, in blocks delivered from one thread."""
    dm = DeviceManager()
    try:
        devs = dm.connect_simulated(seed=140, rate_hz=200.0, imus=4, gps=False, table=False, chamber=False,
                                    link_dir=str(tmp_path))
        ids = [d["id"] for d in devs]
        threads = {dm.simulator(i)._thread for i in ids}
        assert len(threads) == 1 and isinstance(dm.simulator(ids[0])._host, SimHost)
        got = {i: [] for i in ids}
        enough = threading.Event()
        emitters = set()

        def on_block(block, i):
            got[i].append(block)
            emitters.add(threading.current_thread().name)
            if all(sum(len(b) for b in g) >= 400 for g in got.values()):
                enough.set()

        subs = [dm.subscribe(i, lambda b, i=i: on_block(b, i)) for i in ids]
        assert enough.wait(60.0)
        for s in subs:
            s.close()
        for i in ids:
            ticks = np.concatenate([b.ticks for b in got[i]])
            steps = np.diff(ticks)
            assert np.all(np.abs(steps - gx3.TICK_HZ / 200) < 1), (i, np.unique(steps))  # none lost, none twice
            assert sum(b.missing for b in got[i][1:]) == 0
        assert "port-dispatch" in emitters
    finally:
        dm.shutdown()


def test_a_unit_leaves_its_host_and_the_others_go_on(tmp_path):
    host = SimHost()
    try:
        sims = [SimulatedGX3(seed=150 + k, link=str(tmp_path / f"gx3-{k}")).start(host) for k in range(2)]
        drivers = [gx3.connect(s.port) for s in sims]
        for d in drivers:
            d.set_sampling(rate_hz=100.0)
            d.start_streaming()
        drivers[0].close()
        sims[0].close()  # removed from the host; the symlink goes
        assert not (tmp_path / "gx3-0").exists()
        n = 0
        while n < 50:
            b = drivers[1].read_samples(0.05)
            n += len(b) if b is not None else 0
        drivers[1].close()
        sims[1].close()
    finally:
        host.close()

"""N simulated GX3-25s read at once lose no record when their readers are starved (issue 17, item 2).

Every unit is counted, not timed: the records a unit's timer says it sent between the first and
the last one received ((t_last - t_first) x 200 + 1) against the records received, and the
simulator's own count of bytes it could not put on the line. Fixed seeds; real ptys, the real
driver and the device manager's reader threads.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from imulab.devices import gx3
from imulab.devices.manager import DeviceManager

RATE_HZ = 200.0
N = 4


def _count(blocks) -> dict:
    t = np.concatenate([b.t for b in blocks])
    expected = int(round((t[-1] - t[0]) * RATE_HZ)) + 1
    return {"records": int(t.size), "expected": expected, "lost": expected - int(t.size),
            "gaps": sum(int(b.missing) for b in blocks[1:])}


@pytest.fixture()
def four_units(tmp_path):
    dm = DeviceManager()
    # A 2 kB line buffer (a real port's kernel buffer holds ~4 kB): with the pty's ~20 kB the bytes of about
    # 3.5 s of a 200 Hz stream wait for the host; a host that does not read for longer loses the rest.
    devs = dm.connect_simulated(seed=170, rate_hz=RATE_HZ, imus=N, gps=False, table=False, chamber=False,
                                link_dir=str(tmp_path), line_buffer=2048)
    try:
        yield dm, [d["id"] for d in devs if d["kind"] == "imu"]
    finally:
        dm.shutdown()


def test_starved_readers_lose_no_record(four_units):
    """Every unit's data thread is held for 6 s (longer than the line holds): its port's own reader keeps
    draining the port meanwhile, so every record arrives once the thread runs again."""
    dm, ids = four_units
    for i in ids:
        dm.wait_status(i, ("streaming",), timeout=30.0)
    got = {i: [] for i in ids}
    held = {i: threading.Event() for i in ids}
    subs = []
    for i in ids:
        def on_block(b, i=i):
            got[i].append(b)
            if len(got[i]) == 8 and not held[i].is_set():
                held[i].set()
                time.sleep(6.0)  # the thread that parses and hands out this unit's samples is starved
        subs.append(dm.subscribe(i, on_block))
    for i in ids:
        assert held[i].wait(30.0), f"{i} sent no data"
    # 6 s held plus a little streaming after it: wait for the records of the hold, counted not timed
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not all(
            got[i] and got[i][-1].host_time > time.time() - 0.5 and _count(got[i])["records"] > 7.5 * RATE_HZ
            for i in ids):
        time.sleep(0.2)
    for s in subs:
        s.close()
    for i in ids:
        c = _count(got[i])
        why = repr((i, c, dm.simulator(i).stats, dm.get(i)["stats"]))
        assert c["records"] > 6 * RATE_HZ, why  # the hold is inside what was counted
        assert c["lost"] == 0 and c["gaps"] == 0, why
        assert dm.simulator(i).stats["bytes_overflow"] == 0, why


def test_a_starved_simulator_sends_its_records_before_the_stream_restarts(make_sim):
    """The host re-sends continuous mode after a silence (the reader's stall recovery) while the unit's
    thread was starved: the records due before the command still come, so none is lost."""
    sim = make_sim(seed=171)
    drv = gx3.connect(sim.port, timeout=5.0)
    try:
        drv.set_sampling(rate_hz=RATE_HZ)
        drv.start_streaming()
        blocks = []
        while sum(len(b) for b in blocks) < 60:
            b = drv.read_samples(0.05)
            if b is not None:
                blocks.append(b)
        with sim._lock:  # the simulator's thread cannot run (a starved process): nothing is sent
            restart = threading.Thread(target=drv.start_streaming, kwargs={"decoder": drv.decoder})
            restart.start()
            time.sleep(1.0)
        restart.join(10.0)
        assert not restart.is_alive()
        while sum(len(b) for b in blocks) < 60 + 1.5 * RATE_HZ:
            b = drv.read_samples(0.05)
            if b is not None:
                blocks.append(b)
    finally:
        drv.close()
    c = _count(blocks)
    assert c["lost"] == 0 and c["gaps"] == 0, c

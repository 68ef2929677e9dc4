"""The live feed's hand-over from the reader thread: one loop wake-up per batch, the send loop woken per display point."""

from __future__ import annotations

import asyncio
import threading
import types

import numpy as np


class _Devices:
    """What LiveFeed reads of the DeviceManager: a stream with a rate, and subscribe."""

    def __init__(self, rate_hz: float):
        self.stream_ = types.SimpleNamespace(settings=types.SimpleNamespace(rate_hz=rate_hz), rate_hz=rate_hz,
                                             rx_time=123.0)

    def stream(self, device_id):
        return self.stream_


def _block(seq: int, n: int):
    from imulab.devices.gx3 import SampleBlock

    i = np.arange(seq, seq + n)
    return SampleBlock(seq=seq, t=i * 0.005, accel=np.zeros((n, 3)), gyro=np.zeros((n, 3)),
                       timer=i.astype(np.int64) * 312, ticks=i.astype(np.int64) * 312, host_time=1.0)


def test_blocks_queued_while_the_loop_is_busy_cost_one_wake_up_and_wake_the_sender_per_point():
    from imulab.app.devices.live import LiveFeed

    async def run():
        loop = asyncio.get_running_loop()
        feed = LiveFeed(loop, _Devices(200.0), {"id": "imu-1", "kind": "imu"}, hz=50.0)  # k = 4
        posted = []
        post = feed._post
        feed._post = lambda fn, *a: (posted.append(fn), post(fn, *a))
        # Three 2-record blocks from the reader thread while the loop does not run: one wake-up posted.
        t = threading.Thread(target=lambda: [feed._from_reader(_block(2 * j, 2)) for j in range(3)])
        t.start()
        t.join()
        assert len(posted) == 1
        await asyncio.sleep(0)  # the loop takes the three
        assert feed.buffered == 6 and feed.event.is_set() and feed._rx_time == 123.0
        msg = feed.take_data()
        assert (msg["seq"], msg["n"], msg["rx_time"]) == (0, 4, 123.0)  # one point; 2 records carried
        feed.event.clear()
        feed._from_reader(_block(6, 1))  # 3 of the next point's 4: the sender is not woken
        await asyncio.sleep(0)
        assert not feed.event.is_set() and not feed.ready()
        feed._from_reader(_block(7, 1))
        await asyncio.sleep(0)
        assert feed.event.is_set() and feed.ready()
        msg = feed.take_data()
        assert (msg["seq"], msg["n"]) == (4, 4)
        assert len(posted) == 3

    asyncio.run(run())

"""The live feed's hand-over from the reader thread: one loop wake-up per batch, the send loop woken per display point."""

from __future__ import annotations

import asyncio
import threading
import types

import numpy as np
import pytest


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


def _points(t, a, g, k):
    """The display points as the feed defined them: np.mean of each k, np.linalg.norm, np.round."""
    n = (len(t) // k) * k
    return {"t": np.round(t[:n].reshape(-1, k).mean(1), 4),
            "accel": np.round(a[:n].reshape(-1, k, 3).mean(1).T, 6),
            "gyro": np.round(g[:n].reshape(-1, k, 3).mean(1).T, 7),
            "norm": np.round(np.linalg.norm(a[:n], axis=1).reshape(-1, k).mean(1), 6)}


@pytest.mark.parametrize("longest, per", [(7, 3), (120, 3), (4, 25)])  # a tick's few samples; long blocks; a backlog
def test_display_points_are_the_rounded_means_of_each_k_across_blocks_and_carries(longest, per):
    import orjson

    from imulab.app.devices.live import LiveFeed
    from imulab.devices.gx3 import SampleBlock

    rng = np.random.default_rng(7)
    for rate, hz in ((200.0, 50.0), (200.0, 70.0), (100.0, 100.0), (200.0, 30.0), (200.0, 4.0)):  # k = 4, 3, 1, 7, 50
        feed = LiveFeed(None, _Devices(rate), {"id": "imu-1", "kind": "imu"}, hz=hz)
        k, sizes = feed.decimation(), rng.integers(1, longest, 40)
        seqs = np.concatenate([[0], np.cumsum(sizes)])
        n_all = int(seqs[-1])
        t = np.arange(n_all) / rate + 12.345
        a = rng.normal(0, 9.8, (n_all, 3))
        g = rng.normal(0, 0.3, (n_all, 3))
        got = {"t": [], "accel": [[], [], []], "gyro": [[], [], []], "norm": []}
        for j in range(0, len(sizes), per):  # `per` blocks a message; what is left of a k waits for the next
            for s0, s1 in zip(seqs[j:j + per], seqs[j + 1:j + per + 1]):
                feed.blocks.append(SampleBlock(seq=int(s0), t=t[s0:s1], accel=a[s0:s1], gyro=g[s0:s1],
                                               timer=np.arange(s0, s1) * 312, ticks=np.arange(s0, s1) * 312,
                                               host_time=1.0))
            msg = feed.take_data()
            if msg is None:
                continue
            m = orjson.loads(orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY))
            got["t"] += m["t"]
            got["norm"] += m["norm"]
            for c in range(3):
                got["accel"][c] += m["accel"][c]
                got["gyro"][c] += m["gyro"][c]
        want = _points(t, a, g, k)
        # Bit for bit what np.mean / np.round gave (the same sums in the same order).
        assert got == {key: v.tolist() for key, v in want.items()}, (rate, hz)


def test_a_non_finite_sample_reaches_the_display_as_numpy_rounds_it():
    """A NaN or an infinity from the unit (its checksum held) gives the point NaN / inf, as np.round did, and
    stops nothing; the next point is finite again."""
    import math

    from imulab.app.devices.live import LiveFeed
    from imulab.devices.gx3 import SampleBlock

    feed = LiveFeed(None, _Devices(200.0), {"id": "imu-1", "kind": "imu"}, hz=100.0)  # k = 2
    a = np.zeros((4, 3))
    a[0, 0], a[1, 1] = np.nan, np.inf
    feed.blocks.append(SampleBlock(seq=0, t=np.arange(4) * 0.005, accel=a, gyro=np.full((4, 3), 1e300),
                                   timer=np.arange(4) * 312, ticks=np.arange(4) * 312, host_time=1.0))
    msg = feed.take_data()
    assert msg["n"] == 4 and math.isnan(msg["accel"][0][0]) and msg["accel"][1][0] == math.inf
    assert msg["accel"][0][1] == 0.0 and msg["gyro"][0] == [1e300, 1e300]
    ref = np.round(np.full(2, 1e300), 7)
    assert msg["gyro"][0] == ref.tolist()


def test_a_backlog_with_a_hole_restarts_the_group_at_the_hole():
    """Blocks joined for numpy stop at a hole in seq: the samples before it that made no whole group are
    dropped, and the next group starts at the hole's far side (as one block at a time does)."""
    from imulab.app.devices.live import LiveFeed
    from imulab.devices.gx3 import SampleBlock

    rng = np.random.default_rng(3)
    a, g = rng.normal(0, 9.8, (44, 3)), rng.normal(0, 0.3, (44, 3))
    t = np.arange(44) * 0.005
    seq = np.r_[np.arange(22), np.arange(22) + 100]  # a hole of 78 samples after the 22nd
    feed = LiveFeed(None, _Devices(200.0), {"id": "imu-1", "kind": "imu"}, hz=50.0)  # k = 4
    for i in range(0, 44, 2):
        feed.blocks.append(SampleBlock(seq=int(seq[i]), t=t[i:i + 2], accel=a[i:i + 2], gyro=g[i:i + 2],
                                       timer=seq[i:i + 2] * 312, ticks=seq[i:i + 2] * 312, host_time=1.0))
    msg = feed.take_data()
    keep = np.r_[np.arange(20), np.arange(22, 42)]
    want = _points(t[keep], a[keep], g[keep], 4)
    assert (msg["seq"], msg["n"], msg["timer_last"]) == (0, 40, 119 * 312)
    assert msg["t"] == want["t"].tolist() and msg["accel"] == want["accel"].tolist()
    assert msg["norm"] == want["norm"].tolist()


def test_the_pacer_keeps_the_mean_rate_and_lets_a_point_after_a_late_message_go_at_once():
    """Points every 20 ms at 50 messages a second: one message 15 ms late must not make the next wait (the
    fixed gap after the last send did, and the delay piled up); over any stretch the rate stays bounded."""
    from imulab.app.devices import live

    p = live._Pacer(50.0, 3, now=0.0)
    sent = []
    for i in range(200):
        due = 0.02 * i + (0.015 if i == 10 else 0.0)  # the 11th goes late
        t = due + p.wait(due)
        p.take(t)
        sent.append(t)
    sent = np.array(sent)
    assert sent[11] == pytest.approx(0.22)  # on time again right after the late one
    assert np.all(sent >= 0.02 * np.arange(200) - 1e-12)
    # A flood: ready all the time. The burst goes at once, then 50 a second: n messages in t s <= 3 + 50 t.
    p, t, times = live._Pacer(50.0, 3, now=0.0), 0.0, []
    for _ in range(500):
        t += p.wait(t)
        p.take(t)
        times.append(t)
    times = np.array(times)
    assert times[2] == 0.0 and times[3] == pytest.approx(0.02)
    for w in (0.02, 0.1, 1.0, 5.0):
        counts = np.searchsorted(times, times + w, side="left") - np.arange(len(times))
        assert counts.max() <= 3 + 50 * w + 1e-9

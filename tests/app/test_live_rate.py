"""The live page's measured rate: records over a window of seconds, not one stats interval."""

from __future__ import annotations

import collections

import numpy as np


def _feed():
    from imulab.app.devices.live import LiveFeed

    feed = LiveFeed.__new__(LiveFeed)  # only the rate's state; no loop, no device
    feed._counts = collections.deque()
    return feed


def test_bursty_reads_give_a_steady_rate():
    from imulab.app.devices.live import RATE_MIN_SPAN_S, RATE_WINDOW_S

    feed, burst, every = _feed(), 100, 0.5  # 200 Hz arriving in lumps of 100 records every 0.5 s
    seen = []
    for t in np.arange(0.0, 20.0, 0.3):  # stats every 0.3 s: one interval alone reads 0 or 333 Hz
        r = feed.measured_rate(int(burst * np.floor(t / every)), float(t))
        if t < RATE_MIN_SPAN_S - 1e-9:
            assert r is None
        else:
            seen.append(r)
    # Quantisation by one burst over the window: |error| <= burst / span, span >= the window once full.
    late = seen[int(RATE_WINDOW_S / 0.3):]
    assert late and max(abs(r - 200.0) for r in late) <= burst / RATE_WINDOW_S + 1e-9


def test_a_restarted_count_starts_the_window_again():
    feed = _feed()
    for t in range(6):
        feed.measured_rate(200 * t, float(t))
    assert feed.measured_rate(10, 6.0) is None  # the driver reconnected: its count went back
    assert feed.measured_rate(10 + 400, 8.0) == 200.0

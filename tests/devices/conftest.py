"""Fixtures for the device tests: a simulated GX3-25 on a real pty and helpers.

No mocks of the serial layer: the driver opens the pty through pyserial like
a real port; the simulator serves the protocol's bytes on the other end.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from imulab.devices import gx3


@pytest.fixture()
def sim(make_sim):
    return make_sim()


@pytest.fixture()
def driver(sim):
    d = gx3.connect(sim.port)
    yield d
    d.close()


def stream(drv: gx3.GX3Driver, seconds: float, *, during=None) -> list[gx3.SampleBlock]:
    """Read samples for ``seconds`` of wall time; ``during(elapsed)`` is called between reads."""
    out = []
    t0 = time.monotonic()
    while (el := time.monotonic() - t0) < seconds:
        if during is not None:
            during(el)
        b = drv.read_samples(0.05)
        if b is not None:
            out.append(b)
    return out


def concat(blocks):
    t = np.concatenate([b.t for b in blocks])
    a = np.concatenate([b.accel for b in blocks])
    g = np.concatenate([b.gyro for b in blocks])
    return t, a, g


def mean_sigma(sensor, n_records: int, decimation: int) -> np.ndarray:
    """1-sigma of the mean of n consecutive output records, per axis.

    The unit draws internal samples at 1 kHz with white sigma ``white *
    sqrt(1000)`` and outputs the moving average of ``window`` of them every
    ``decimation`` ms. Averaging n outputs weights the ~``n * decimation``
    internal samples they cover about equally (each one sits in
    window/decimation outputs of weight 1/(n window)), so the mean's white
    part has sigma ``white * sqrt(1000) / sqrt(n * decimation)``. The
    Gauss-Markov bias (sigma ``bias_instability``, correlation 100-200 s >>
    the capture) is a constant offset over the capture: add it in quadrature.
    """
    white = np.broadcast_to(np.asarray(sensor.white, dtype=float), (3,))
    bi = np.broadcast_to(np.asarray(sensor.bias_instability, dtype=float), (3,))
    return np.sqrt((white * math.sqrt(1000.0)) ** 2 / (n_records * decimation) + bi**2)

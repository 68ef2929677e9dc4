"""Every line fault of issue 4, each with the real driver over a pty against the simulator."""

from __future__ import annotations

import time

import numpy as np
import pytest

from imulab.core import earth
from imulab.devices import gx3
from imulab.devices.errors import BaudMismatch, DeviceMismatch, DeviceTimeout, PortNotFound
from imulab.devices.manager import ImuStream

from .conftest import concat, stream


def _once(action):
    """A ``during`` callback that runs ``action`` once, 0.3 s into the capture."""
    state = {"done": False}

    def during(elapsed):
        if not state["done"] and elapsed > 0.3:
            state["done"] = True
            action()

    return during


def _plausible(a):
    # Every record that comes out is a real one: |accel| near 1 g (the unit is
    # still; bias and scale spread are well under 2 m/s^2 for ImuModel.gx3_25).
    assert np.all(np.abs(np.linalg.norm(a, axis=1) - earth.G0) < 2.0)


@pytest.fixture()
def streaming(driver):
    driver.set_sampling(rate_hz=200)
    driver.start_streaming()
    return driver


def test_garbage_bytes_between_records(sim, streaming):
    blocks = stream(streaming, 0.7, during=_once(lambda: sim.inject_garbage(200)))
    _, a, _ = concat(blocks)
    assert sim.stats["garbage_bytes"] == 200
    assert sum(b.discarded_bytes for b in blocks) == 200
    assert sum(b.missing for b in blocks) == 0
    _plausible(a)


def test_a_corrupted_record_is_a_gap_not_a_sample(sim, streaming):
    blocks = stream(streaming, 0.7, during=_once(lambda: sim.corrupt_next(1)))
    _, a, _ = concat(blocks)
    assert sim.stats["records_corrupted"] == 1
    assert sum(b.discarded_bytes for b in blocks) == 31
    gaps = [g for b in blocks for g in b.gaps]
    assert [g.missing for g in gaps] == [1]
    _plausible(a)


def test_dropped_records_are_detected_from_the_timer(sim, streaming):
    blocks = stream(streaming, 0.7, during=_once(lambda: sim.drop_next(3)))
    t, _, _ = concat(blocks)
    gaps = [g for b in blocks for g in b.gaps]
    assert [g.missing for g in gaps] == [3]
    assert gaps[0].t_after - gaps[0].t_before == pytest.approx(4 * 0.005, abs=2e-5)
    assert sum(b.discarded_bytes for b in blocks) == 0
    # Everything else is there: count + missing spans the capture exactly.
    assert len(t) + 3 == round(t[-1] / 0.005) + 1


def test_timer_rollover(make_sim):
    sim = make_sim(timer_start=gx3.TIMER_MODULUS - int(0.3 * gx3.TICK_HZ))
    with gx3.connect(sim.port) as drv:
        drv.set_sampling(rate_hz=200)
        drv.start_streaming()
        blocks = stream(drv, 0.8)
    t, _, _ = concat(blocks)
    raw = np.concatenate([b.timer for b in blocks])
    assert raw.max() > gx3.TIMER_MODULUS - gx3.TICK_HZ and raw.min() < gx3.TICK_HZ  # it wrapped
    np.testing.assert_allclose(np.diff(t), 0.005, atol=1.5 / gx3.TICK_HZ)
    assert sum(b.missing for b in blocks) == 0 and not any(b.restarts for b in blocks)


def test_unplug_mid_capture_reconnects_and_loses_no_acknowledged_data(sim):
    got, statuses = [], []
    s = ImuStream(sim.port, rate_hz=200, reconnect_s=0.1,
                  on_status=lambda _s, status, msg: statuses.append((status, msg)))
    s.blocks.add(got.append)
    s.connect_once()
    s.start()
    try:
        time.sleep(0.5)
        sim.unplug()
        assert s.wait_status(("disconnected",), 3.0) == "disconnected"
        time.sleep(0.3)
        sim.replug()
        assert s.wait_status(("streaming",), 5.0) == "streaming"
        time.sleep(0.5)
    finally:
        s.stop()
    assert s.reconnects == 1
    kinds = [st for st, _ in statuses]
    assert kinds[:2] == ["connecting", "streaming"] and "disconnected" in kinds and kinds[-2:] == ["streaming", "stopped"]
    assert any("pulled" in m or "does not exist" in m for st, m in statuses if st == "disconnected")
    # Delivered blocks are contiguous (nothing delivered twice or skipped) ...
    seqs = [(b.seq, len(b)) for b in got]
    assert all(s1 == s0 + n0 for (s0, n0), (s1, _) in zip(seqs, seqs[1:]))
    t = np.concatenate([b.t for b in got])
    assert np.all(np.diff(t) > 0)
    # ... every delivered record is one the unit sent, and none is lost silently:
    # delivered + reported missing covers the whole span, with one gap at the unplug.
    timers = np.concatenate([b.timer for b in got])
    assert set(timers.tolist()) <= set(sim.sent_timers)
    gaps = [g for b in got for g in b.gaps]
    assert len(gaps) == 1 and gaps[0].missing > 0.3 / 0.005
    assert len(t) + gaps[0].missing == round(t[-1] / 0.005) + 1
    # Before the unplug, every record the unit handed to the line up to the last
    # delivered one was delivered (no hole in acknowledged data).
    sent = np.array(sim.sent_timers)
    before = timers[t <= gaps[0].t_before]
    first, last = np.flatnonzero(sent == before[0])[0], np.flatnonzero(sent == before[-1])[0]
    np.testing.assert_array_equal(sent[first:last + 1], before)


def test_a_unit_that_never_answers_times_out_with_a_clear_message(sim):
    sim.set_silent(True)
    with pytest.raises(DeviceTimeout) as e:
        gx3.connect(sim.port, timeout=0.3)
    assert f"no reply from {sim.port}" in e.value.message and "nothing was received" in e.value.message
    assert "powered" in e.value.message


def test_another_model_on_the_port(make_sim):
    sim = make_sim(model_name="3DM-GX3-45")
    with pytest.raises(DeviceMismatch) as e:
        gx3.connect(sim.port)
    assert e.value.message.startswith(f"port {sim.port} answers as 3DM-GX3-45, expected 3DM-GX3-25")


def test_baud_mismatch_idle_unit_is_found_by_probing(make_sim):
    sim = make_sim(baud=460800)
    with pytest.raises(BaudMismatch) as e:
        gx3.connect(sim.port, 115200, timeout=0.3)
    assert "answers at 460800 baud, not 115200" in e.value.message
    with gx3.connect(sim.port, 460800) as drv:
        assert drv.info.model == "3DM-GX3-25"


def test_baud_mismatch_while_streaming_is_garbage_not_data(sim, streaming):
    streaming.stall_s = 0.4
    stream(streaming, 0.2)
    sim.set_device_baud(230400)  # the unit's speed changes behind the host's back
    with pytest.raises(BaudMismatch, match="baud rate is probably wrong"):
        stream(streaming, 2.0)


def test_no_such_port(tmp_path):
    with pytest.raises(PortNotFound, match="does not exist"):
        gx3.connect(str(tmp_path / "nothing"))


def test_driver_reconnect_after_the_cable_is_pulled(sim, streaming):
    import threading

    from imulab.devices.errors import DeviceDisconnected

    before = stream(streaming, 0.3)
    sim.unplug()
    threading.Timer(0.4, sim.replug, kwargs={"power_cycle": True}).start()  # the unit reboots too
    with pytest.raises(DeviceDisconnected, match="pulled"):
        stream(streaming, 1.0)
    info = streaming.reconnect(timeout=5.0)
    assert info.serial == sim.serial and sim.decimation == 5  # settings restored after the reboot
    after = stream(streaming, 0.3)
    for _ in range(10):  # a loaded host (both make-test passes at once) can stall 0.3 s: read on till data came
        if sum(len(b) for b in after) >= 20:
            break
        after += stream(streaming, 0.3)
    t = np.concatenate([b.t for b in before + after])
    assert np.all(np.diff(t) > 0)  # the rebooted unit's timer restarted: flagged, t still increases
    assert sum(len(b.restarts) for b in after) == 1
    assert t[-1] > 0.7  # the outage is in t (host-clock estimate across the restart)

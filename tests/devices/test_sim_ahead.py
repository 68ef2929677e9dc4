"""The simulated GX3-25 computes its stream AHEAD_S ahead in one block (devices/simulators.py): the bytes are
those of a record-by-record simulator, each record goes out at its due time, and a new pose is in the records
at once (the block not sent yet is drawn again, from the same noise). A fake clock: no waiting, no timing."""

from __future__ import annotations

import numpy as np
import pytest

from imulab.devices import gx3, simulators


#: What changes at 1.052 s: the fixture turns the unit +x up, or the host writes an accelerometer bias of -1 g on x.
EVENTS = {"turn": lambda sim: sim.fixture.set_face("+x"),
          "bias command": lambda sim: sim._execute(gx3.cmd_accel_bias([-1.0, 0.0, 0.0]))}
#: Commands that read and change nothing the stream holds (each at the given device ms).
READS = {"temperature poll": gx3.cmd_temperatures(), "firmware": gx3.cmd_firmware(), "id string": gx3.cmd_id_string(1)}


def _stream(monkeypatch, ahead_s: float, *, event: str | None = None, seconds: float = 2.0, reads=()):
    """(bytes on the wire, device ms of each write) of a 200 Hz 0xC2 stream ticked every 3 ms."""
    monkeypatch.setattr(simulators, "AHEAD_S", ahead_s)
    now = [0.0]
    sim = simulators.SimulatedGX3(7, clock=lambda: now[0])
    sim.link.plug()
    wire, writes = bytearray(), []

    def send(data):
        wire.extend(data)
        writes.append((round(now[0] * 1000), len(data)))

    monkeypatch.setattr(sim, "_send", send)
    try:
        sim._execute(gx3.cmd_sampling(func=1, decimation=5))
        sim._execute(gx3.cmd_continuous(0xC2))
        wire.clear()
        writes.clear()
        for ms in range(1, int(seconds * 1000) + 1):
            now[0] = ms / 1000.0
            if event is not None and ms == 1052:  # inside a block computed ahead
                EVENTS[event](sim)
            if ms % 250 == 0:
                for cmd in reads:
                    sim._execute(cmd)
            if ms % 3 == 0:
                sim._tick()
    finally:
        sim.close()
    return bytes(wire), writes


def _records(wire: bytes) -> np.ndarray:
    return gx3.StreamParser((0xC2,)).feed(wire).records[0xC2]


@pytest.mark.parametrize("ahead_s", [0.1, 1.0])
def test_the_stream_computed_ahead_is_the_record_by_record_stream_byte_for_byte(monkeypatch, ahead_s):
    lazy, lazy_writes = _stream(monkeypatch, 0.0)
    ahead, ahead_writes = _stream(monkeypatch, ahead_s)
    assert ahead == lazy and len(_records(ahead)) == 399
    assert ahead_writes == lazy_writes  # the same records written at the same ticks: nothing sent early


@pytest.mark.parametrize("read", sorted(READS))
def test_a_command_that_only_reads_leaves_the_records_computed_ahead_as_they_are(monkeypatch, read):
    """The 1 Hz temperature poll (and the identity reads) keep the block computed ahead: the stream is the
    record-by-record one with the replies between its records, and no record is drawn twice."""
    plain = _records(_stream(monkeypatch, 0.0)[0])
    drawn = []
    fill = simulators.SimulatedGX3._fill
    monkeypatch.setattr(simulators.SimulatedGX3, "_fill", lambda self, k: drawn.append(k) or fill(self, k))
    wire, _ = _stream(monkeypatch, 1.0, reads=[READS[read]])
    assert len(drawn) == 2  # one block a second of the 2 s, none drawn again after a read
    got = gx3.StreamParser((0xC2, READS[read][0])).feed(wire).records
    assert len(got[READS[read][0]]) == 8  # a reply every 250 ms
    assert got[0xC2].tobytes() == plain.tobytes()  # every record, byte for byte


@pytest.mark.parametrize("event", sorted(EVENTS))
def test_a_new_pose_or_setting_is_in_the_next_records_with_the_same_noise(monkeypatch, event):
    lazy = _records(_stream(monkeypatch, 0.0, event=event)[0])
    ahead = _records(_stream(monkeypatch, 0.1, event=event)[0])
    assert np.array_equal(lazy["timer"], ahead["timer"])
    t_ms = (lazy["timer"].astype(np.int64) - int(lazy["timer"][0])) * 2 // 125 + 5  # the first record at 5 ms
    a_lazy, a_ahead = (np.array(r["accel"].tolist()) for r in (lazy, ahead))
    changed = np.abs(a_ahead[:, 0]) > 0.9  # gravity on x (+x up), or the -1 g written on x
    assert not changed[t_ms < 1052].any() and changed[t_ms >= 1072].all()  # the onboard window is 15 ms
    # the window and the 3 ms tick straddle the change (a record or two); before and after, the same records
    same = (t_ms < 1052) | (t_ms >= 1072)
    np.testing.assert_array_equal(a_ahead[same], a_lazy[same])


@pytest.mark.parametrize("fault", ["drop_next", "corrupt_next"])
def test_faults_apply_to_records_computed_ahead(monkeypatch, fault):
    monkeypatch.setattr(simulators, "AHEAD_S", 0.1)
    now = [0.0]
    sim = simulators.SimulatedGX3(3, clock=lambda: now[0])
    sim.link.plug()
    wire = bytearray()
    monkeypatch.setattr(sim, "_send", wire.extend)
    try:
        sim._execute(gx3.cmd_sampling(func=1, decimation=5))
        sim._execute(gx3.cmd_continuous(0xC2))
        wire.clear()
        for ms in range(1, 501):
            now[0] = ms / 1000.0
            if ms == 250:
                getattr(sim, fault)(3)
            sim._tick()
    finally:
        sim.close()
    p = gx3.StreamParser((0xC2,)).feed(bytes(wire))
    assert len(p.records[0xC2]) == 100 - 3  # 0.5 s at 200 Hz, 3 dropped or failing their checksum

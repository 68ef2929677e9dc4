"""The 3DM-GX3-25 protocol without a port: layouts, commands, parser, timer, gaps."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from imulab.devices import gx3

# Reply lengths from docs/formats.md §4.3.
REFERENCE_LENGTHS = {
    0xC1: 31, 0xC2: 31, 0xC3: 31, 0xC5: 43, 0xC7: 19, 0xC8: 67, 0xCB: 43, 0xCC: 79, 0xCE: 19,
    0xCF: 31, 0xD1: 15, 0xD3: 43, 0xDF: 23,
    0xC4: 8, 0xE9: 7, 0xEA: 20, 0xDB: 19, 0xD9: 10, 0xD7: 7, 0xC9: 19, 0xCA: 19, 0xCD: 19, 0xD0: 9,
    0xD4: 4, 0x21: 3,
}


def c2_stream(n, *, step_ms=5, timer0=0, seed=0):
    rng = np.random.default_rng(seed)
    m = np.arange(n) * step_ms
    values = {"accel": rng.normal(0, 1, (n, 3)), "rate": rng.normal(0, 0.1, (n, 3)),
              "timer": (timer0 + (m * 125) // 2) % gx3.TIMER_MODULUS}
    return gx3.encode_records(0xC2, values, n), values


def test_reply_lengths_match_the_manual():
    assert {k: s.length for k, s in gx3.SPECS.items()} == REFERENCE_LENGTHS
    assert set(gx3.DATA_RECORDS) == {0xC1, 0xC2, 0xC3, 0xC5, 0xC7, 0xC8, 0xCB, 0xCC, 0xCE, 0xCF, 0xD1, 0xD3, 0xDF}


def test_command_bytes():
    assert gx3.cmd_continuous(0xC2) == bytes([0xC4, 0xC1, 0x29, 0xC2])
    assert gx3.cmd_stop() == bytes([0xFA, 0x75, 0xB4])
    assert gx3.cmd_reset() == bytes([0xFE, 0x9E, 0x3A])
    assert gx3.cmd_firmware() == b"\xE9"
    assert gx3.cmd_id_string(2) == b"\xEA\x02"
    db = gx3.cmd_sampling(1, decimation=5, flags=0x0013, window=15, mag_window=17)
    assert db[:4] == bytes([0xDB, 0xA8, 0xB9, 1])
    assert struct.unpack(">HHBB", db[4:10]) == (5, 0x0013, 15, 17)
    assert gx3.cmd_comm(1, 460800)[:5] == bytes([0xD9, 0xC3, 0x55, 1, 1])
    assert struct.unpack(">I", gx3.cmd_comm(1, 460800)[5:9]) == (460800,)
    assert gx3.cmd_timer(1, 7) == bytes([0xD7, 0xC1, 0x29, 1, 0, 0, 0, 7])
    assert gx3.cmd_accel_bias([0.5, 0, 0])[:3] == bytes([0xC9, 0xB7, 0x44])
    assert gx3.cmd_gyro_bias([0, 0, 0])[:3] == bytes([0xCA, 0x12, 0xA5])
    assert gx3.cmd_capture_gyro_bias(10000) == bytes([0xCD, 0xC1, 0x29, 0x27, 0x10])
    assert gx3.cmd_store_bias(2) == bytes([0xD0, 0xC1, 0x29, 0, 2])
    assert gx3.cmd_mode(3) == bytes([0xD4, 0xA3, 0x47, 3])
    # Every command has the length the device-side table expects.
    cmds = [gx3.cmd_continuous(0xC2), gx3.cmd_stop(), gx3.cmd_reset(), gx3.cmd_firmware(), gx3.cmd_id_string(0),
            db, gx3.cmd_comm(0), gx3.cmd_timer(0), gx3.cmd_accel_bias([0, 0, 0]), gx3.cmd_gyro_bias([0, 0, 0]),
            gx3.cmd_capture_gyro_bias(100), gx3.cmd_store_bias(1), gx3.cmd_mode(0), gx3.cmd_poll(0xCC)]
    for c in cmds:
        assert len(c) == gx3.COMMANDS[c[0]][0], hex(c[0])


def test_checksum_and_error_reply():
    body = bytes([0xE9, 0, 0, 0x04, 0x67])  # firmware 1127
    assert gx3.checksum(body) == 0xE9 + 0x04 + 0x67
    assert gx3.with_checksum(body)[-2:] == struct.pack(">H", 0xE9 + 0x04 + 0x67)
    p = gx3.StreamParser((0xE9, 0x21)).feed(b"\x21\x00\x21" + gx3.with_checksum(body))
    assert len(p.records[0x21]) == 1
    assert int(p.records[0xE9]["firmware"][0]) == 1127


@pytest.mark.parametrize("little_endian", [False, True])
def test_every_data_record_round_trips(little_endian):
    rng = np.random.default_rng(3)
    for cmd, spec in gx3.DATA_RECORDS.items():
        dt = spec.dtype(little_endian)
        values = {}
        for name, code, shape in spec.fields:
            shp = (4,) + (shape or ())
            values[name] = rng.integers(0, 4000, shp) if code == "u2" else rng.normal(0, 1, shp).astype(np.float32)
        values["timer"] = np.array([1, 2, 3, 2**32 - 1])
        data = gx3.encode_records(cmd, values, 4, little_endian=little_endian)
        assert len(data) == 4 * spec.length
        p = gx3.StreamParser((cmd,), little_endian=little_endian).feed(data)
        rec = p.records[cmd]
        assert rec.dtype == dt and len(rec) == 4
        for name in values:
            np.testing.assert_array_equal(rec[name], values[name])
        si = gx3.to_si(rec)
        if "accel" in si:
            np.testing.assert_allclose(si["accel"], values["accel"].astype(float) * 9.80665, rtol=1e-12)
    # Floats flip with the flag; the timer and checksum stay big-endian.
    be = gx3.encode_records(0xC2, {"accel": [1.0, 0, 0], "timer": 1}, 1)
    le = gx3.encode_records(0xC2, {"accel": [1.0, 0, 0], "timer": 1}, 1, little_endian=True)
    assert be[1:5] == struct.pack(">f", 1.0) and le[1:5] == struct.pack("<f", 1.0)
    assert be[25:29] == le[25:29] == b"\x00\x00\x00\x01"


def test_garbage_between_records_is_skipped_and_counted():
    data, values = c2_stream(50)
    garbage = bytes([0xC2, 0x00, 0xFF, 0xC2, 0xC2]) + bytes(range(40))
    stream = data[:31 * 20] + garbage + data[31 * 20:]
    p = gx3.StreamParser((0xC2,))
    out = p.feed(stream)
    rec = out.records[0xC2]
    np.testing.assert_array_equal(rec["timer"], values["timer"])
    assert out.discarded == len(garbage) == p.discarded


def test_a_corrupted_record_never_comes_out():
    data, values = c2_stream(30)
    bad = bytearray(data)
    bad[31 * 10 + 7] ^= 0x10  # one bit in record 10's accel
    p = gx3.StreamParser((0xC2,))
    rec = p.feed(bytes(bad)).records[0xC2]
    assert len(rec) == 29
    assert values["timer"][10] not in set(rec["timer"].tolist())
    assert p.discarded == 31
    np.testing.assert_array_equal(np.delete(values["timer"], 10), rec["timer"])


def test_records_split_across_reads_at_every_offset():
    data, values = c2_stream(12)
    junk = b"\x00\xC2\x13"
    stream = junk + data[:93] + junk + data[93:]  # junk at a record boundary
    for size in (1, 2, 7, 30, 31, 32, 64):
        p = gx3.StreamParser((0xC2,))
        recs = [p.feed(stream[i:i + size]).records.get(0xC2) for i in range(0, len(stream), size)]
        got = np.concatenate([r for r in recs if r is not None])
        np.testing.assert_array_equal(got["timer"], values["timer"])
        assert p.discarded == 2 * len(junk)


def test_a_false_header_with_a_valid_checksum_loses_to_the_record_train():
    # Garbage G (10 bytes) starting with 0xC2, then records. Craft record 0's bytes
    # 19..20 so that a fake 31-byte "record" at G[0] (G + record 0's first 21 bytes)
    # has a valid checksum: a leftmost-first rule would keep the fake and lose
    # record 0. The record train (0 ends where 1 starts) must win.
    data, values = c2_stream(5)
    recs = bytearray(data)
    g = bytearray(10)
    g[0], g[1] = 0xC2, 100
    s0 = sum(g) + sum(recs[0:19])
    recs[19], recs[20] = (s0 >> 8) & 0xFF, s0 & 0xFF
    recs[29:31] = struct.pack(">H", sum(recs[0:29]) & 0xFFFF)  # record 0 stays valid
    stream = bytes(g) + bytes(recs)
    fake = np.frombuffer(stream[:31], np.uint8)
    assert (int(fake[:29].sum()) & 0xFFFF) == (int(fake[29]) << 8 | int(fake[30]))  # the trap is set
    p = gx3.StreamParser((0xC2,))
    out = p.feed(stream).records[0xC2]
    np.testing.assert_array_equal(out["timer"], values["timer"])
    assert p.discarded == len(g)


def test_timer_unwraps_across_rollover_and_flags_restarts():
    timer0 = gx3.TIMER_MODULUS - 62_500 // 2  # 0.5 s before the wrap
    data, values = c2_stream(400, timer0=timer0)  # 2 s at 200 Hz
    rec = gx3.StreamParser((0xC2,)).feed(data).records[0xC2]
    dec = gx3.SampleDecoder(period_ticks=gx3.TICK_HZ / 200)
    blocks = [dec.decode(rec[i:i + 37]) for i in range(0, len(rec), 37)]
    t = np.concatenate([b.t for b in blocks])
    assert np.all(rec["timer"][1:] >= 0) and rec["timer"].min() < 1000  # it did wrap
    np.testing.assert_allclose(np.diff(t), 0.005, atol=1.5 / gx3.TICK_HZ)  # 312/313 ticks
    assert t[-1] == pytest.approx(399 * 0.005, abs=1e-4)
    assert dec.gaps == 0 and dec.restarts == 0
    # A timer that jumps back (reset) is a restart, not a 19 h forward step.
    u = gx3.TimerUnwrapper()
    ticks, steps, restarts = u.unwrap([1000, 1312, 50, 362], restart_step=312)
    assert restarts.tolist() == [2] and np.all(np.diff(ticks) > 0)


def test_gaps_from_timer_steps():
    n = 100
    m = np.arange(n) * 5
    timer = (m * 125) // 2
    keep = np.ones(n, bool)
    keep[[10, 50, 51, 52]] = False  # one lost, then three lost
    rec = np.zeros(keep.sum(), gx3.SPECS[0xC2].dtype())
    rec["timer"] = timer[keep]
    b = gx3.SampleDecoder(period_ticks=gx3.TICK_HZ / 200).decode(rec)
    assert [(g.index, g.missing) for g in b.gaps] == [(10, 1), (49, 3)]
    assert b.gaps[0].t_before == pytest.approx(0.045, abs=2e-5)
    assert b.gaps[0].t_after == pytest.approx(0.055, abs=2e-5)
    idx, miss = gx3.find_gaps(np.full(20, 312.5), 312.5)
    assert idx.size == 0


def _reference_valid_offsets(buf, kinds):
    """Checksum-valid offsets the plain numpy way (every candidate's L bytes gathered)."""
    found = []
    for k in kinds:
        L = gx3.SPECS[k].length
        cand = np.flatnonzero(buf[: buf.size - L + 1] == k)
        rows = np.lib.stride_tricks.sliding_window_view(buf, L)[cand]
        s = rows[:, : L - 2].sum(axis=1, dtype=np.uint32) & 0xFFFF
        rx = (rows[:, L - 2].astype(np.uint32) << 8) | rows[:, L - 1]
        found.append(cand[s == rx])
    return np.sort(np.concatenate(found))


@pytest.mark.parametrize("seed", range(4))
def test_compiled_scan_equals_the_numpy_reference_on_noisy_streams(seed):
    # Records, error replies, garbage rich in header bytes and corrupted records,
    # cut at random points: the compiled checksum scan must find exactly the
    # offsets the vectorised numpy formulation finds, and the parser must
    # accept the same records whether the stream comes whole or in pieces.
    rng = np.random.default_rng(seed)
    blob, _ = c2_stream(400, seed=seed)
    parts = []
    for k in range(0, 400 * 31, 31):
        r = rng.random()
        rec = bytearray(blob[k:k + 31])
        if r < 0.05:
            rec[int(rng.integers(1, 29))] ^= 0x10
        parts.append(bytes(rec))
        if r > 0.9:
            parts.append(rng.choice(np.array([0xC2, 0x21, 0x00, 0x55], np.uint8), int(rng.integers(1, 40))).tobytes())
        if r > 0.97:
            parts.append(b"\x21\x00\x21")  # the error reply
    data = b"".join(parts)
    buf = np.frombuffer(data, np.uint8)
    for kinds in ((0xC2,), (0x21, 0xC2)):
        lens = np.zeros(256, np.int64)
        for k in kinds:
            lens[k] = gx3.SPECS[k].length
        cand = np.flatnonzero((lens > 0)[buf])
        ours, _ = gx3._jit(gx3._valid_offsets)(buf, cand, lens)
        assert np.array_equal(ours, _reference_valid_offsets(buf, kinds))
        assert np.array_equal(gx3._valid_offsets_numpy(buf, cand, lens), ours)  # the small-buffer path
    whole = gx3.StreamParser((0xC2,)).feed(data).get(0xC2)
    p = gx3.StreamParser((0xC2,))
    cuts = np.sort(rng.integers(0, len(data), 30))
    pieces = [p.feed(data[a:b]).get(0xC2) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)])]
    pieces = np.concatenate([x for x in pieces if x is not None])
    assert np.array_equal(pieces["timer"], whole["timer"])


@pytest.mark.parametrize("little_endian", [False, True])
def test_compiled_c2_decode_equals_the_structured_fields(little_endian):
    blob, values = c2_stream(1000, seed=3)  # 31 kB: above the compiled path's threshold
    if little_endian:
        blob = gx3.encode_records(0xC2, values, 1000, little_endian=True)
    rec = gx3.StreamParser((0xC2,), little_endian=little_endian).feed(blob).get(0xC2)
    accel, gyro, timer = gx3._c2_decode(rec)
    assert np.array_equal(accel, rec["accel"].astype(np.float64) * gx3.G)
    assert np.array_equal(gyro, rec["rate"].astype(np.float64))
    assert np.array_equal(timer, rec["timer"].astype(np.int64))
    block = gx3.SampleDecoder(period_ticks=312.5).decode(rec)
    assert np.array_equal(block.accel, accel) and np.array_equal(block.timer, values["timer"])


def _garbled(n, seed):
    """n 200 Hz records (the timer crossing its rollover) with garbage bursts rich in header bytes,
    records with one flipped bit, dropped records and records cut short; returns the stream and the
    indices of the records that arrive intact."""
    rng = np.random.default_rng(seed)
    blob, values = c2_stream(n, timer0=gx3.TIMER_MODULUS - 62_500 * 3, seed=seed)
    parts, intact = [], []
    for k in range(n):
        rec = bytearray(blob[31 * k:31 * (k + 1)])
        r = rng.random()
        if r < 0.02:
            rec[int(rng.integers(0, 31))] ^= 1 << int(rng.integers(0, 8))  # any byte, the header included
        elif r < 0.03:
            continue  # dropped
        elif r < 0.04:
            rec = rec[:int(rng.integers(1, 31))]  # cut short: the rest is garbage for the parser
        else:
            intact.append(k)
        parts.append(bytes(rec))
        if rng.random() < 0.03:
            parts.append(rng.choice(np.array([0xC2, 0x00, 0xFF, 0x13], np.uint8), int(rng.integers(1, 64))).tobytes())
    return b"".join(parts), values, np.array(intact)


@pytest.mark.parametrize("chunk", [17, 4096, 65536])
def test_a_garbled_stream_yields_exactly_the_intact_records(chunk):
    # Property test on a fixed seed, through the small-buffer numpy path (17 B, 4 KiB reads) and
    # the compiled one (64 KiB): every intact record comes out once, in order, with its values,
    # no damaged one ever does, and the decoder's gap count equals the records that did not arrive.
    n = 6000
    data, values, intact = _garbled(n, seed=20261217)
    p = gx3.StreamParser((0xC2,))
    dec = gx3.SampleDecoder(period_ticks=gx3.TICK_HZ / 200)
    blocks = []
    for i in range(0, len(data), chunk):
        r = p.feed(data[i:i + chunk]).get(0xC2)
        if r is not None:
            blocks.append(dec.decode(r))
    timer = np.concatenate([b.timer for b in blocks])
    np.testing.assert_array_equal(timer, values["timer"][intact])
    accel = np.concatenate([b.accel for b in blocks])
    np.testing.assert_array_equal(accel, values["accel"][intact].astype(np.float32).astype(np.float64) * gx3.G)
    assert dec.missing == n - intact.size and dec.restarts == 0
    t = np.concatenate([b.t for b in blocks])
    np.testing.assert_allclose(t, (intact - intact[0]) * 0.005, atol=1.5 / gx3.TICK_HZ)  # across the rollover


def test_compiled_clock_equals_the_numpy_clock():
    # Large blocks go through the compiled unwrap + gap pass, small ones through numpy:
    # the same ticks, times, gaps (by sample number) and restarts whatever the blocking.
    data, values, intact = _garbled(3000, seed=5)
    rec = gx3.StreamParser((0xC2,)).feed(data).get(0xC2).copy()
    rec["timer"][1500] = 12345  # a timer that jumps back: a restart
    out = {}
    for size in (3000, 700, 40):  # 700 and 3000 records: compiled; 40: numpy
        dec = gx3.SampleDecoder(period_ticks=gx3.TICK_HZ / 200)
        bl = [dec.decode(rec[i:i + size], host_time=0.0) for i in range(0, len(rec), size)]
        out[size] = (np.concatenate([b.ticks for b in bl]), np.concatenate([b.t for b in bl]),
                     [(b.seq + g.index, g.missing, g.t_before, g.t_after) for b in bl for g in b.gaps],
                     [b.seq + i for b in bl for i in b.restarts], dec.missing)
    for size in (700, 40):
        np.testing.assert_array_equal(out[size][0][:1500], out[3000][0][:1500])
        np.testing.assert_array_equal(out[size][1][:1500], out[3000][1][:1500])
        assert out[size][3] == out[3000][3] == [1500]
        # after the restart the times carry the host-clock step, which differs between runs
        gaps = [g if g[0] < 1500 else g[:2] for g in out[size][2] if g[0] != 1500]
        assert gaps == [g if g[0] < 1500 else g[:2] for g in out[3000][2] if g[0] != 1500] and len(gaps) > 20

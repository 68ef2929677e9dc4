"""Capture blobs: float32 where the samples are a sensor's own singles, float64 otherwise; lossless both
ways, the SHA-256 always that of the float64 bytes, and the blobs of earlier releases read the same."""

from __future__ import annotations

import hashlib
import zlib

import numpy as np
import pytest

from imulab.app.captures import blob
from imulab.core import earth, sim


def bits(a):
    return np.ascontiguousarray(a, dtype="<f8").view("<u8")


def cases():
    rng = np.random.default_rng(7)
    noise64 = 9.8 + 0.004 * rng.standard_normal((3000, 3))
    single = noise64.astype(np.float32).astype(np.float64)
    odd = single.copy()
    odd[5, 1] = np.nan                      # NaN is never equal to itself: float64
    big = single.copy()
    big[0, 0] = 1e300                       # beyond float32's range: float64
    tiny = single.copy()
    tiny[1, 2] = 1e-310                     # a float64 subnormal that float32 cannot hold: float64
    signed = single.copy()
    signed[2, :] = [-0.0, np.inf, -np.inf]  # exact in float32, the sign of zero kept
    late = single.copy()
    late[-1, -1] = noise64[-1, -1]          # singles but for the last sample: float64
    counts = np.round(16384 + 20 * rng.standard_normal((3000, 6)))  # ADC counts at rest: exact, compressible
    return {"float64 noise": (noise64, 8), "sensor singles": (single, 4), "NaN": (odd, 8), "huge": (big, 8),
            "subnormal": (tiny, 8), "a double at the end": (late, 8), "signed zero and infinities": (signed, 4), "counts": (counts, 4),
            "one channel": (single[:, 0], 4), "empty": (np.zeros((0, 3)), 4)}


@pytest.mark.parametrize("name", list(cases()))
def test_every_blob_reads_back_bit_for_bit_with_the_float64_digest(name):
    a, width = cases()[name]
    data, digest, shape = blob.pack(a)
    a2 = a[:, None] if a.ndim == 1 else a
    assert shape == a2.shape
    assert digest == hashlib.sha256(np.ascontiguousarray(a2, dtype="<f8").tobytes()).hexdigest()
    assert len(zlib.decompress(data)) == width * a2.size  # the stored width
    got = blob.unpack(data, *shape, digest)
    assert got.dtype == np.float64 and np.array_equal(bits(got), bits(a2))
    assert blob.sha256(data, *shape) == digest


@pytest.mark.parametrize("n", [700, 2000, 3000])  # 8.4, 24 and 36 kB of singles: each past the probe
def test_sensor_singles_take_half_the_bytes_and_no_deflate(n):
    a = cases()["sensor singles"][0][:n]
    data, _, _ = blob.pack(a)
    assert len(data) < 0.51 * a.nbytes  # stored: the float32 bytes and zlib's few framing bytes
    # The noise is left stored (the probe saves < half): zlib's level-0 header; integer counts are deflated.
    assert data[1] == 0x01 and [d[1] for d, _, _ in blob.pack_all([a, a[:10]])] == [0x01, 0x01]
    counts = cases()["counts"][0][:n]
    assert len(blob.pack(counts)[0]) < 0.5 * counts.astype(np.float32).nbytes


def test_pack_all_stores_each_capture_as_pack_would():
    singles, _ = cases()["sensor singles"]
    noise, _ = cases()["float64 noise"]
    for group in ([singles, singles[:100]], [noise, singles]):
        for (d, h, s), a in zip(blob.pack_all(group), group):
            assert (h, s) == blob.pack(a)[1:]
            assert np.array_equal(blob.unpack(d, *s, h), a)


@pytest.mark.parametrize("level", [0, 1])
def test_the_blobs_of_earlier_releases_read_the_same(level):
    a, _ = cases()["sensor singles"]  # stored as float64 before this release
    old = zlib.compress(a.tobytes(), level)
    digest = hashlib.sha256(a.tobytes()).hexdigest()
    assert np.array_equal(blob.unpack(old, *a.shape, digest), a)
    assert blob.sha256(old, *a.shape) == digest


def test_a_blob_of_the_wrong_length_or_digest_is_refused():
    a, _ = cases()["sensor singles"]
    data, digest, shape = blob.pack(a)
    with pytest.raises(ValueError, match="not 2999 x 3"):
        blob.unpack(data, 2999, 3)
    flipped = bytearray(zlib.decompress(data))
    flipped[0] ^= 1
    with pytest.raises(ValueError, match="SHA-256"):
        blob.unpack(zlib.compress(bytes(flipped)), *shape, digest)


def test_a_calibration_posted_in_the_devices_own_units_is_stored_as_singles(client, auth, unit,
                                                                            session_factory):
    """A GX3-25 fixture posts what the device sent (g, as float32): the captures are stored in half the
    bytes and come back exactly; the calibration is the same as from the float64 values."""
    from imulab.app.captures.repository import for_calibration, samples

    model = sim.ImuModel.gx3_25(11)
    caps = sim.six_face_captures(model, fs=100.0, seconds=2.0, rng=np.random.default_rng(11))
    faces = {k: (v / earth.G0).astype(np.float32).astype(np.float64) for k, v in caps.items()}
    r = client.post(f"/api/units/{unit}/accel-calibrations", headers=auth("fixture"),
                    json={"rate_hz": 100.0, "units": "g", "faces": {k: v.tolist() for k, v in faces.items()}})
    assert r.status_code == 201, r.text
    with session_factory() as s:
        stored = for_calibration(s, r.json()["id"])
        assert [c.label for c in stored] == list(earth.FACES)
        for cap in stored:
            assert len(zlib.decompress(cap.data)) == 4 * cap.n_samples * cap.n_channels
            assert np.array_equal(samples(cap), faces[cap.label])  # also checks the SHA-256

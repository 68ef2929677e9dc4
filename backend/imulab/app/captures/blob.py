"""Raw samples <-> compressed blob with its SHA-256.

A blob is a zlib stream (level 1, or level 0: stored) of the samples as little-endian float32 where every
sample is a float32 exactly, else as float64. A sensor's own samples are float32 (the GX3-25 sends IEEE-754
singles; docs/formats.md §4), and posted as the device gave them (in g or rad/s) they stay exact in
float64: their float32 bytes are the same numbers in half the bytes, for a cast and a comparison. A rate
table's 24 such captures cost 2.7 ms of CPU with their SHA-256 (576 kB) where zlib took 26 ms to reach
650 kB (2026-12-18). The reader tells the two apart by
the length: n_samples x n_channels x 4 or x 8 bytes. The SHA-256 is always that of the float64 bytes, so a
capture's digest (and the inputs digest and signatures built on it) does not depend on how it is stored.
"""

from __future__ import annotations

import hashlib
import zlib

import numpy as np


#: A capture longer than a probe is deflated only when its first PROBE_BYTES shrink by MIN_SAVING at
#: level 1: full-mantissa float64 noise shrinks by ~7 % for ~25x the CPU of storing it (level 0, still a
#: zlib stream that :func:`unpack` reads the same). (It was "longer than four probes": a 10 s capture at
#: 200 Hz is 48 kB as float64 but 24 kB as float32, and 24 of them deflated cost a rate table ~19 ms.)
PROBE_BYTES = 8192
MIN_SAVING = 0.10
#: The same for float32 bytes. What the cast leaves is the sensor's noise: zlib shrinks it by 9-14 % (the
#: simulator's GX3-25) for ~33 ns a byte, where PostgreSQL spends ~9 ns storing a byte (bench/line.py), so
#: it is deflated only where the probe halves it (a constant or quantized channel: counts, a zero axis).
MIN_SAVING_F32 = 0.50


def _level(stored, min_saving: float = MIN_SAVING) -> int:
    """1, or 0 (stored) where the probe says compression would save little."""
    if len(stored) > PROBE_BYTES and len(zlib.compress(stored[:PROBE_BYTES], 1)) > (1 - min_saving) * PROBE_BYTES:
        return 0
    return 1


def _raw(samples) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(samples, dtype="<f8"))
    return a[:, None] if a.ndim == 1 else a


def _bytes(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, without a copy (hashlib and zlib read any buffer)."""
    return memoryview(a).cast("B") if a.size else memoryview(b"")  # (a view with a zero in its shape won't cast)


def _stored(a: np.ndarray) -> tuple[memoryview, float]:
    """(the bytes to store, the probe's saving to deflate them): float32 where the cast is exact."""
    # Exact means equal as float64: NaN (never equal) and values beyond float32's range (cast to inf) stay
    # float64. The first samples tell most float64 data at once, before a cast of the whole.
    with np.errstate(over="ignore"):
        head = a.reshape(-1)[:64]
        if np.array_equal(head.astype("<f4"), head):
            f = a.astype("<f4")
            if np.array_equal(f, a):
                return _bytes(f), MIN_SAVING_F32
    return _bytes(a), MIN_SAVING


def pack(samples) -> tuple[bytes, str, tuple[int, int]]:
    """(zlib stream, sha256 of the raw little-endian float64 bytes, shape)."""
    a = _raw(samples)
    stored, saving = _stored(a)
    return zlib.compress(stored, _level(stored, saving)), hashlib.sha256(_bytes(a)).hexdigest(), a.shape


def pack_all(captures: list) -> list[tuple[bytes, str, tuple[int, int]]]:
    """:func:`pack` of each of one request's captures, compressed or stored as the longest one's probe says:
    they come from one sensor in one unit, so one probe tells for all (24 probes were ~2 ms of a
    rate-table request)."""
    if not captures:
        return []
    arrays = [_raw(c) for c in captures]
    stored = [_stored(a) for a in arrays]
    longest = max(range(len(stored)), key=lambda i: len(stored[i][0]))
    level = _level(*stored[longest])
    return [(zlib.compress(s, level), hashlib.sha256(_bytes(a)).hexdigest(), a.shape)
            for a, (s, _) in zip(arrays, stored)]


def samples(data: bytes, n_samples: int, n_channels: int) -> np.ndarray:
    """The float64 samples of a blob (read-only when stored as float64); ValueError if its length is
    neither shape's."""
    raw = zlib.decompress(data)
    n = n_samples * n_channels
    if len(raw) == 8 * n:
        a = np.frombuffer(raw, dtype="<f8")
    elif len(raw) == 4 * n:
        a = np.frombuffer(raw, dtype="<f4").astype("<f8")
    else:
        raise ValueError(f"capture blob holds {len(raw)} bytes, not {n_samples} x {n_channels} samples")
    return a.reshape(n_samples, n_channels)


def sha256(data: bytes, n_samples: int, n_channels: int) -> str:
    """SHA-256 of a blob's samples as float64 bytes: what :func:`pack` returned for them."""
    return hashlib.sha256(_bytes(samples(data, n_samples, n_channels))).hexdigest()


def unpack(data: bytes, n_samples: int, n_channels: int, sha256: str | None = None) -> np.ndarray:
    a = samples(data, n_samples, n_channels)
    if sha256 is not None and hashlib.sha256(_bytes(a)).hexdigest() != sha256:
        raise ValueError("capture blob does not match its SHA-256")
    return a

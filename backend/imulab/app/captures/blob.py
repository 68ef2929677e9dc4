"""Raw samples <-> compressed blob with its SHA-256."""

from __future__ import annotations

import hashlib
import zlib

import numpy as np


#: A capture longer than four probes is deflated only when its first PROBE_BYTES shrink by MIN_SAVING at
#: level 1: full-mantissa float64 noise shrinks by ~7 % for ~25x the CPU of storing it (level 0, still a
#: zlib stream that :func:`unpack` reads the same); float32 sensor data read as float64 shrinks by ~half.
PROBE_BYTES = 8192
MIN_SAVING = 0.10


def _level(raw: bytes) -> int:
    """1, or 0 (stored) where the probe says compression would save little."""
    if len(raw) > 4 * PROBE_BYTES and len(zlib.compress(raw[:PROBE_BYTES], 1)) > (1 - MIN_SAVING) * PROBE_BYTES:
        return 0
    return 1


def deflate(raw: bytes) -> bytes:
    """``raw`` as a zlib stream: level 1, or stored (level 0) where compression would save little."""
    return zlib.compress(raw, _level(raw))


def _raw(samples) -> tuple[bytes, tuple[int, int]]:
    a = np.ascontiguousarray(np.asarray(samples, dtype="<f8"))
    if a.ndim == 1:
        a = a[:, None]
    return a.tobytes(), a.shape


def pack(samples) -> tuple[bytes, str, tuple[int, int]]:
    """(zlib stream, sha256 of the raw little-endian float64 bytes, shape)."""
    raw, shape = _raw(samples)
    return deflate(raw), hashlib.sha256(raw).hexdigest(), shape


def pack_all(captures: list) -> list[tuple[bytes, str, tuple[int, int]]]:
    """:func:`pack` of each of one request's captures, compressed or stored as the longest one's probe says:
    they come from one sensor in one unit, so one probe tells for all (24 probes were ~2 ms of a
    rate-table request)."""
    if not captures:
        return []
    raws = [_raw(c) for c in captures]
    level = _level(max(raws, key=lambda r: len(r[0]))[0])
    return [(zlib.compress(raw, level), hashlib.sha256(raw).hexdigest(), shape) for raw, shape in raws]


def unpack(data: bytes, n_samples: int, n_channels: int, sha256: str | None = None) -> np.ndarray:
    raw = zlib.decompress(data)
    if sha256 is not None and hashlib.sha256(raw).hexdigest() != sha256:
        raise ValueError("capture blob does not match its SHA-256")
    return np.frombuffer(raw, dtype="<f8").reshape(n_samples, n_channels)

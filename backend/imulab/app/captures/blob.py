"""Raw samples <-> compressed blob with its SHA-256."""

from __future__ import annotations

import hashlib
import zlib

import numpy as np


def pack(samples) -> tuple[bytes, str, tuple[int, int]]:
    """(compressed bytes, sha256 of the raw little-endian float64 bytes, shape)."""
    a = np.ascontiguousarray(np.asarray(samples, dtype="<f8"))
    if a.ndim == 1:
        a = a[:, None]
    raw = a.tobytes()
    return zlib.compress(raw, 1), hashlib.sha256(raw).hexdigest(), a.shape


def unpack(data: bytes, n_samples: int, n_channels: int, sha256: str | None = None) -> np.ndarray:
    raw = zlib.decompress(data)
    if sha256 is not None and hashlib.sha256(raw).hexdigest() != sha256:
        raise ValueError("capture blob does not match its SHA-256")
    return np.frombuffer(raw, dtype="<f8").reshape(n_samples, n_channels)

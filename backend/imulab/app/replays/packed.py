"""Trajectories of a stored replay result as packed float64 columns, and the answer's JSON bytes.

A 300 s drive at 200 Hz keeps ~20,000 samples of ten columns per solution;
as JSON lists that is 400,000 floats per solution, and the standard library's
encoder (the JSON column's) spends ~15 us on each. Stored packed instead, each
column is one base64 string of its little-endian float64 bytes (~11 bytes per
value against ~19 as text, exact to the bit), which the JSON column writes and
reads as a single string. Results stored before (plain lists) read the same.

The answer is built from the arrays by orjson (``OPT_SERIALIZE_NUMPY``) in one
pass: no per-sample Python on the way out either.
"""

from __future__ import annotations

import base64

import numpy as np
import orjson

#: Marks a packed trajectory in the stored JSON (and the layout of its columns).
ENCODING = "f8le-base64"
#: Column -> values per sample.
COLUMNS = {"t": 1, "lat_deg": 1, "lon_deg": 1, "alt_m": 1, "velocity_ned": 3, "rph_deg": 3}


def pack(traj: dict) -> dict:
    """``traj`` (columns as arrays or lists, as :meth:`imulab.core.nav.Trajectory.to_dict` or a ``Trajectory``'s
    attributes) -> the stored form: {"encoding", "n", column: base64 string}; other keys are kept as they are."""
    n = len(traj["t"])
    out: dict = {"encoding": ENCODING, "n": n}
    for key, value in traj.items():
        if key in COLUMNS and value is not None:
            a = np.ascontiguousarray(np.asarray(value, dtype="<f8"))
            out[key] = base64.b64encode(a.tobytes()).decode("ascii")
        elif key not in COLUMNS:
            out[key] = value
    return out


def unpack(stored: dict) -> dict:
    """The stored form (packed or plain lists) -> columns as float64 arrays ((n,) or (n, 3))."""
    if stored.get("encoding") != ENCODING:
        return {k: (np.asarray(v, dtype=float) if k in COLUMNS and v is not None else v) for k, v in stored.items()}
    n = int(stored["n"])
    out: dict = {}
    for key, value in stored.items():
        if key in ("encoding", "n"):
            continue
        if key in COLUMNS and isinstance(value, str):
            a = np.frombuffer(base64.b64decode(value), dtype="<f8")
            out[key] = a.reshape(n, COLUMNS[key]) if COLUMNS[key] > 1 else a
        else:
            out[key] = value
    return out


def trajectory_dict(traj) -> dict:
    """The columns of a :class:`imulab.core.nav.Trajectory` as arrays (no copies)."""
    return {key: getattr(traj, key) for key in COLUMNS}


def decimate(traj: dict, max_points: int | None) -> dict:
    """Every k-th sample of the columns so that at most ``max_points`` remain (all when None)."""
    n = len(traj["t"])
    if not max_points or n <= max_points:
        return traj
    k = int(np.ceil(n / max_points))
    return {key: (np.ascontiguousarray(v[::k]) if key in COLUMNS and v is not None else v) for key, v in traj.items()}


def dumps(content: dict) -> bytes:
    """JSON bytes of an answer holding arrays (NaN and infinities as null, as the stored JSON has them)."""
    return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY, default=_contiguous)


def _contiguous(value):
    if isinstance(value, np.ndarray):  # a strided view: orjson encodes only C-contiguous arrays
        return np.ascontiguousarray(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")

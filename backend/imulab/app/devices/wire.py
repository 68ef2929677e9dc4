"""Device data as pub/sub messages: a station's sample blocks and GPS fixes, and back.

A block travels exactly (float64 and uint32 little-endian, base64), so a
browser connected to any API server sees the same numbers as one connected to
the station: ``{"type": "block", "device", "seq", "t", "accel", "gyro",
"timer", "gaps" [[index, missing, t_before, t_after]], "restarts", "discarded_bytes",
"host_time"}``. A block larger than a NOTIFY payload allows is split into
consecutive blocks (``seq`` continues). Fixes: ``{"type": "fixes", "device",
"fixes": [GpsFix.to_dict()]}``; statuses: ``{"type": "status", "device",
"status", "message"}``.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import numpy as np

from ...devices import gx3

#: Samples per message: 7 float64 + 1 uint32 per sample is 60 bytes, 80 in base64; 80 x 80 = 6.4 kB.
MAX_SAMPLES = 80


def _b64(a: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _arr(s: str, dtype, shape) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype).reshape(shape).copy()


def block_messages(device_id: str, block: gx3.SampleBlock) -> list[dict]:
    """The messages of one block (several when it is longer than :data:`MAX_SAMPLES`)."""
    out = []
    n = len(block)
    for lo in range(0, n, MAX_SAMPLES):
        hi = min(n, lo + MAX_SAMPLES)
        gaps = [[int(g.index) - lo, int(g.missing), float(g.t_before), float(g.t_after)]
                for g in block.gaps if lo <= g.index < hi]
        restarts = [int(i) - lo for i in block.restarts if lo <= i < hi]
        out.append({"type": "block", "device": device_id, "seq": int(block.seq) + lo,
                    "t": _b64(block.t[lo:hi], "<f8"), "accel": _b64(block.accel[lo:hi], "<f8"),
                    "gyro": _b64(block.gyro[lo:hi], "<f8"), "timer": _b64(block.timer[lo:hi], "<u4"),
                    "gaps": gaps, "restarts": restarts,
                    "discarded_bytes": int(block.discarded_bytes) if lo == 0 else 0,
                    "host_time": float(block.host_time)})
    return out


def block_from_message(msg: dict) -> gx3.SampleBlock:
    t = _arr(msg["t"], "<f8", (-1,))
    n = t.size
    return gx3.SampleBlock(seq=int(msg["seq"]), t=t, accel=_arr(msg["accel"], "<f8", (n, 3)),
                           gyro=_arr(msg["gyro"], "<f8", (n, 3)), timer=_arr(msg["timer"], "<u4", (n,)),
                           ticks=np.zeros(n, dtype=np.int64),
                           gaps=tuple(gx3.Gap(int(i), int(m), float(a), float(b)) for i, m, a, b in msg.get("gaps", ())),
                           restarts=tuple(int(i) for i in msg.get("restarts", ())),
                           discarded_bytes=int(msg.get("discarded_bytes", 0)), host_time=float(msg["host_time"]))


@dataclass(frozen=True)
class RemoteFix:
    """A GPS fix as the station sent it (``to_dict`` is all the live feed needs)."""

    data: dict

    def to_dict(self) -> dict:
        return dict(self.data)


def fixes_message(device_id: str, fixes) -> dict:
    return {"type": "fixes", "device": device_id, "fixes": [f.to_dict() for f in fixes]}


def fixes_from_message(msg: dict) -> list[RemoteFix]:
    return [RemoteFix(f) for f in msg.get("fixes", ())]

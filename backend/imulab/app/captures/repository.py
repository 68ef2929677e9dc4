from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy.orm import Session

from .blob import pack, unpack
from ..db import utcnow
from .models import Capture


def add(session: Session, *, unit_id: int, label: str, rate_hz: float, units: str, samples, calibration_id=None,
        seq: int = 0, status: str = "complete", packed=None) -> Capture:
    """A capture row (not flushed). ``packed``: ``pack(samples)`` done beforehand, outside the transaction."""
    data, sha, (n, k) = packed or pack(samples)
    cap = Capture(unit_id=unit_id, calibration_id=calibration_id, seq=seq, label=label, rate_hz=rate_hz, units=units,
                  n_samples=n, n_channels=k, data=data, sha256=sha, status=status)
    session.add(cap)
    return cap


def add_all(session: Session, rows: list[dict]) -> None:
    """Capture rows (the columns of :class:`Capture` as dicts, ``packed`` beside the samples or instead)
    inserted in one executemany (psycopg: one pipelined round trip of one prepared statement), without ORM
    objects: a calibration's 6-24 captures are written, never read back in the request but by their query."""
    values = []
    for r in rows:
        r = dict(r)
        data, sha, (n, k) = r.pop("packed", None) or pack(r.pop("samples"))
        r.pop("samples", None)
        values.append({"seq": 0, "status": "complete", "created_at": utcnow(), **r, "data": data, "sha256": sha,
                       "n_samples": n, "n_channels": k})
    if values:
        session.execute(sa.insert(Capture), values)


def for_calibration(session: Session, calibration_id: int) -> list[Capture]:
    return list(session.scalars(sa.select(Capture).where(Capture.calibration_id == calibration_id).order_by(Capture.seq)))


def get(session: Session, capture_id: int) -> Capture | None:
    return session.get(Capture, capture_id)


def samples(cap: Capture):
    return unpack(cap.data, cap.n_samples, cap.n_channels, cap.sha256)

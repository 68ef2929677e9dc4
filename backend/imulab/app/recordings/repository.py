"""All database access of recordings (the recorder thread and the requests)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from ...core import capture_csv
from ..captures.blob import pack, unpack
from ..db import utcnow
from .models import Recording, RecordingChunk

#: Channels of a chunk, in order (the capture CSV's columns).
COLUMNS = capture_csv.COLUMNS


def add(session: Session, **fields) -> Recording:
    row = Recording(**fields)
    session.add(row)
    session.flush()
    return row


def get(session: Session, recording_id: int, *, for_update: bool = False) -> Recording | None:
    if for_update:
        return session.scalar(sa.select(Recording).where(Recording.id == recording_id).with_for_update())
    return session.get(Recording, recording_id)


def for_unit(session: Session, unit_id: int, limit: int = 200) -> list[Recording]:
    return list(session.scalars(sa.select(Recording).where(Recording.unit_id == unit_id)
                                .order_by(Recording.id.desc()).limit(limit)))


def add_chunk(session: Session, recording_id: int, seq: int, samples: np.ndarray, *, missing: int, gaps: int,
              discarded_bytes: int, t0: float | None = None) -> None:
    """Append chunk ``seq`` (n, 7) and advance the recording's counters, in the caller's transaction.

    Writes only (an INSERT, then an UPDATE with increments): on SQLite a
    transaction that reads before it writes fails if another connection
    committed in between, and the recorder commits while requests run.
    """
    data, sha, (n, k) = pack(samples)
    assert k == len(COLUMNS)
    session.execute(sa.insert(RecordingChunk).values(
        recording_id=recording_id, seq=seq, n_samples=n, t_first=float(samples[0, 0]), t_last=float(samples[-1, 0]),
        missing=int(missing), data=data, sha256=sha, created_at=utcnow()))
    values = dict(n_chunks=Recording.n_chunks + 1, n_samples=Recording.n_samples + n,
                  missing=Recording.missing + int(missing), gaps=Recording.gaps + int(gaps),
                  discarded_bytes=Recording.discarded_bytes + int(discarded_bytes), updated_at=utcnow())
    if t0 is not None:
        values["t0"] = sa.func.coalesce(Recording.t0, t0)
    session.execute(sa.update(Recording).where(Recording.id == recording_id).values(**values))


def finish(session: Session, recording_id: int, status: str, reason: str) -> int:
    """Set the final status of a recording that is still "recording"; returns rows changed (0 or 1)."""
    return session.execute(sa.update(Recording).where(Recording.id == recording_id, Recording.status == "recording")
                           .values(status=status, end_reason=reason[:500], finished_at=utcnow(),
                                   updated_at=utcnow())).rowcount


def chunk_totals(session: Session, recording_id: int) -> tuple[int, int, int]:
    """(chunks, samples, missing) as the chunk table has them."""
    n, s, m = session.execute(
        sa.select(sa.func.count(), sa.func.coalesce(sa.func.sum(RecordingChunk.n_samples), 0),
                  sa.func.coalesce(sa.func.sum(RecordingChunk.missing), 0))
        .where(RecordingChunk.recording_id == recording_id)).one()
    return int(n), int(s), int(m)


def iter_chunks(session: Session, recording_id: int, batch: int = 64) -> Iterator[np.ndarray]:
    """The chunks' samples in order, each checked against its SHA-256, ``batch`` rows per query."""
    seq = -1
    while True:
        rows = list(session.scalars(sa.select(RecordingChunk)
                                    .where(RecordingChunk.recording_id == recording_id, RecordingChunk.seq > seq)
                                    .order_by(RecordingChunk.seq).limit(batch)))
        if not rows:
            return
        for c in rows:
            yield unpack(c.data, c.n_samples, len(COLUMNS), c.sha256)
            seq = c.seq
        session.expunge_all()  # keep memory flat on long recordings


def samples(session: Session, recording_id: int) -> np.ndarray:
    parts = list(iter_chunks(session, recording_id))
    return np.concatenate(parts) if parts else np.zeros((0, len(COLUMNS)))


def left_recording(session: Session) -> list[Recording]:
    """Recordings still marked "recording" (at start-up: left by a server that stopped)."""
    return list(session.scalars(sa.select(Recording).where(Recording.status == "recording").order_by(Recording.id)))

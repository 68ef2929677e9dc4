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


_CHUNKS = RecordingChunk.__table__
_RECS = Recording.__table__
#: One recording's counters advanced by one chunk (Core, executemany: one statement for every recording of a
#: group commit; the ORM's per-statement bulk path was most of the commit's CPU). coalesce(t0, NULL) keeps t0.
_ADVANCE = (sa.update(_RECS).where(_RECS.c.id == sa.bindparam("b_id"))
            .values(n_chunks=_RECS.c.n_chunks + 1, n_samples=_RECS.c.n_samples + sa.bindparam("b_n"),
                    missing=_RECS.c.missing + sa.bindparam("b_missing"), gaps=_RECS.c.gaps + sa.bindparam("b_gaps"),
                    discarded_bytes=_RECS.c.discarded_bytes + sa.bindparam("b_discarded"),
                    t0=sa.func.coalesce(_RECS.c.t0, sa.bindparam("b_t0", type_=sa.Float)),
                    updated_at=sa.bindparam("b_now")))


def add_chunks(session: Session, chunks: list[dict]) -> None:
    """Append several recordings' chunks and advance their counters, in the caller's transaction.

    ``chunks``: dicts with ``recording_id, seq, samples`` (n, 7), ``missing, gaps, discarded_bytes, t0``
    (``t0`` None: leave it). Two statements whatever their number (an INSERT and an UPDATE, each executed
    for many rows), and writes only (the UPDATE increments): on SQLite a transaction that reads before it
    writes fails if another connection committed in between, and the recorder commits while requests run.
    """
    if not chunks:
        return
    now = utcnow()
    rows, advances = [], []
    for c in chunks:
        samples = c["samples"]
        data, sha, (n, k) = pack(samples)
        assert k == len(COLUMNS)
        rows.append(dict(recording_id=c["recording_id"], seq=c["seq"], n_samples=n, t_first=float(samples[0, 0]),
                         t_last=float(samples[-1, 0]), missing=int(c["missing"]), data=data, sha256=sha,
                         created_at=now))
        advances.append(dict(b_id=c["recording_id"], b_n=n, b_missing=int(c["missing"]), b_gaps=int(c["gaps"]),
                             b_discarded=int(c["discarded_bytes"]), b_t0=c["t0"], b_now=now))
    session.execute(sa.insert(_CHUNKS), rows)
    session.execute(_ADVANCE, advances)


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

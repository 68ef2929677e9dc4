"""Certificate PDFs as background jobs: printed once by a job, then served from the database.

``GET /api/calibrations/{id}/certificate?format=pdf`` answers as it always
did (the PDF, or 503 saying why there is none), but the printing (headless
Chromium, seconds of CPU) runs on the job engine: ``imulab worker`` processes
on PostgreSQL, the server's own job thread on SQLite (:mod:`imulab.app.jobs`).
The request finds or queues the job of the certificate's current content,
awaits it on the event loop (at most :data:`WAIT_S`; no thread or connection
held meanwhile, :mod:`imulab.app.job_wait`) and serves the stored PDF; later
requests for the same content are served from the row without printing.

One PDF per content: the row is unique on (calibration, :func:`content_key`),
so two requests at once make one row and one job, and the PDF is written in
the same conditional update that marks the row ``done``, by the first run to
finish (a worker killed mid-job leaves the job to another; a second run stores
nothing).
"""

from __future__ import annotations

import hashlib
from datetime import datetime, timezone

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from ...core.errors import InputError
from ..db import read_only
from ..errors import Unavailable
from ..job_wait import until
from ..jobs import handler, submit_after_commit
from . import certificate
from .models import CertificatePdf

KIND = "certificate-pdf"
#: Longest wait of a request for its PDF, s (then 503 with Retry-After; the job goes on).
WAIT_S = 120.0
#: First and longest pause between two reads of a waiting request, s (a print takes seconds).
POLL_S = 0.1
POLL_MAX_S = 1.0
#: The issue line's stand-in when the content key is computed (so the key does not change every second).
_KEY_ISSUE = {"issued_at": datetime(2000, 1, 1, tzinfo=timezone.utc), "issued_by": ""}


class StillPrinting(Unavailable):
    """The PDF is not printed yet (503 with Retry-After; the same request later gets it)."""

    def __init__(self, waited_s: float):
        super().__init__(f"the certificate is still being printed to PDF (waited {waited_s:.0f} s; the background "
                         "job goes on): retry in a few seconds, or print the HTML certificate",
                         headers={"Retry-After": "5"})


def content_key(ctx: dict) -> str:
    """SHA-256 of the certificate's HTML with a fixed issue line: what the certificate says, not when it was asked."""
    return hashlib.sha256(certificate.render_html({**ctx, **_KEY_ISSUE}).encode()).hexdigest()


@handler(KIND, CertificatePdf)
def _print(session: Session, row: CertificatePdf, progress) -> bytes:
    """The job: print the row's HTML (the PDF bytes are the job's result, stored with ``done``)."""
    html = row.html
    session.rollback()  # end the read before Chromium runs (SQLite: no lock held)
    progress(0.0)  # a stopping worker hands the job back here
    try:
        return certificate.html_to_pdf(html)
    except certificate.PdfUnavailable as exc:  # stored as the row's error; the request answers 503 with it
        raise InputError("format", exc.message) from None


def _find(session: Session, calibration_id: int, key: str):
    """(id, status, error) of the row of this content, or None (a read, ended)."""
    with read_only():
        row = session.execute(sa.select(CertificatePdf.id, CertificatePdf.status, CertificatePdf.error).where(
            CertificatePdf.calibration_id == calibration_id, CertificatePdf.content_sha256 == key)).first()
        session.commit()
    return row


def _queue(session: Session, runner, calibration_id: int, key: str, html: str, principal) -> None:
    """A new row and its job, or a failed row queued again (a concurrent request may have done either first)."""
    found = _find(session, calibration_id, key)
    if found is None:
        row = CertificatePdf(calibration_id=calibration_id, content_sha256=key, html=html, status="queued",
                             progress=0.0, created_by=principal.name)
        session.add(row)
        try:
            session.flush()
            row_id = row.id
            session.commit()
        except IntegrityError:  # another request made the row (and queued its job) first
            session.rollback()
            return
    elif found.status == "failed":  # Chromium was missing or timed out then: try again
        done = session.execute(sa.update(CertificatePdf).where(
            CertificatePdf.id == found.id, CertificatePdf.status == "failed").values(
            status="queued", progress=0.0, error=None, finished_at=None)).rowcount
        session.commit()
        if not done:
            return
        row_id = found.id
    else:
        return
    submit_after_commit(runner, KIND, row_id)


def start(session: Session, runner, ctx: dict, html: str, principal) -> str:
    """The content key of the certificate, its job queued unless its PDF is stored or being printed (a blocking
    call of short transactions: run it on a worker thread)."""
    calibration_id, key = ctx["cal"].id, content_key(ctx)
    found = _find(session, calibration_id, key)
    if found is None or found.status == "failed":
        _queue(session, runner, calibration_id, key, html, principal)
    return key


def _stored(session: Session, row_id: int) -> bytes:
    with read_only():
        data = session.scalar(sa.select(CertificatePdf.result).where(CertificatePdf.id == row_id))
        session.commit()
    return data


async def pdf(session: Session, runner, ctx: dict, html: str, principal, *, wait_s: float | None = None) -> bytes:
    """The certificate's PDF: stored, or printed by a job this request queues (or another did) and awaits.

    The wait holds no thread and no connection (:func:`imulab.app.job_wait.until`: short reads of the row
    on a worker thread, asyncio sleeps between them). Raises :class:`certificate.PdfUnavailable` (503) when
    the job failed (no Chromium, say: the message says what to install), :class:`StillPrinting` (503,
    Retry-After) when it is not done within ``wait_s`` (default :data:`WAIT_S`, read at the call).
    """
    wait_s = WAIT_S if wait_s is None else wait_s
    key = await run_in_threadpool(start, session, runner, ctx, html, principal)
    calibration_id = ctx["cal"].id
    found, waited = await until(lambda: _find(session, calibration_id, key),
                                lambda row: row is not None and row.status in ("done", "failed"), wait_s,
                                first_s=POLL_S, max_s=POLL_MAX_S)
    if found is not None and found.status == "done":
        return await run_in_threadpool(_stored, session, found.id)
    if found is not None and found.status == "failed":
        raise certificate.PdfUnavailable((found.error or {}).get("message") or "the PDF could not be printed")
    raise StillPrinting(waited)

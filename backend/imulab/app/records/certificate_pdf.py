"""Certificate PDFs as background jobs: printed once by a job, then served from the database.

``GET /api/calibrations/{id}/certificate?format=pdf`` answers as it always
did (the PDF, or 503 saying why there is none), but the printing (headless
Chromium, seconds of CPU) runs on the job engine: ``imulab worker`` processes
on PostgreSQL, the server's own job thread on SQLite (:mod:`imulab.app.jobs`).
The request finds or queues the job of the certificate's current content,
waits for it (at most :data:`WAIT_S`) and serves the stored PDF; later
requests for the same content are served from the row without printing.

One PDF per content: the row is unique on (calibration, :func:`content_key`),
so two requests at once make one row and one job, and the PDF is written in
the same conditional update that marks the row ``done``, by the first run to
finish (a worker killed mid-job leaves the job to another; a second run stores
nothing).
"""

from __future__ import annotations

import hashlib
import time
from datetime import datetime, timezone

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from ...core.errors import InputError
from ..db import read_only
from ..errors import Unavailable
from ..jobs import handler, submit_after_commit
from . import certificate
from .models import CertificatePdf

KIND = "certificate-pdf"
#: Longest wait of a request for its PDF, s (then 503 with Retry-After; the job goes on).
WAIT_S = 120.0
#: Poll interval of a waiting request, s.
POLL_S = 0.1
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


def pdf(session: Session, runner, ctx: dict, html: str, principal, *, wait_s: float | None = None) -> bytes:
    """The certificate's PDF: stored, or printed by a job this request queues (or another did) and waits for.

    Raises :class:`certificate.PdfUnavailable` (503) when the job failed (no
    Chromium, say: the message says what to install), :class:`StillPrinting`
    (503, Retry-After) when it is not done within ``wait_s`` (default :data:`WAIT_S`, read at the call).
    """
    wait_s = WAIT_S if wait_s is None else wait_s
    calibration_id, key = ctx["cal"].id, content_key(ctx)
    found = _find(session, calibration_id, key)
    if found is None or found.status == "failed":
        _queue(session, runner, calibration_id, key, html, principal)
    t0 = time.monotonic()
    while True:
        found = _find(session, calibration_id, key)
        if found is not None and found.status == "done":
            with read_only():
                data = session.scalar(sa.select(CertificatePdf.result).where(CertificatePdf.id == found.id))
                session.commit()
            return data
        if found is not None and found.status == "failed":
            raise certificate.PdfUnavailable((found.error or {}).get("message") or "the PDF could not be printed")
        if time.monotonic() - t0 > wait_s:
            raise StillPrinting(time.monotonic() - t0)
        time.sleep(POLL_S)

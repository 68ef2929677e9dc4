"""Certificate PDFs as background jobs (imulab.app.records.certificate_pdf): printed once, served from the
database afterwards, printed again when the certificate's content changes; on PostgreSQL by ``imulab worker``
processes, a worker killed mid-job leaving the job to another and exactly one stored PDF.

The PostgreSQL tests run real workers (tests/app/job_worker.py) as tests/app/test_job_engine.py does; no timed
asserts (every wait is bounded generously and only fails when it runs out).
"""

from __future__ import annotations

import os
import signal
import threading
import uuid

import numpy as np
import pytest
import sqlalchemy as sa

from imulab.core import sim
from tests.app.test_job_engine import WAIT_S, _wait, needs_pg, worker

CHROMIUM = "/usr/bin/chromium"
needs_chromium = pytest.mark.skipif(not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)),
                                    reason=f"{CHROMIUM} is missing (make chromium installs it)")


def _calibration(client, headers) -> int:
    serial = f"PDF-{uuid.uuid4().hex[:8]}"
    r = client.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=headers)
    assert r.status_code == 201, r.text
    caps = sim.six_face_captures(sim.ImuModel.gx3_25(5), fs=100.0, seconds=2.0, rng=np.random.default_rng(5))
    r = client.post(f"/api/units/{serial}/accel-calibrations", headers=headers,
                    json={"rate_hz": 100.0, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _pdf(client, headers, cid):
    return client.get(f"/api/calibrations/{cid}/certificate", params={"format": "pdf"}, headers=headers)


@pytest.fixture()
def printer(monkeypatch):
    """A stand-in for Chromium that counts its prints (each PDF differs, as Chromium's creation dates do)."""
    from imulab.app.records import certificate

    calls = []

    def fake(html: str, **kw) -> bytes:
        calls.append(html)
        return b"%PDF-1.4 print " + str(len(calls)).encode()

    monkeypatch.setattr(certificate, "html_to_pdf", fake)
    return calls


def _rows(session_factory, cid) -> list[tuple]:
    from imulab.app.records.models import CertificatePdf

    with session_factory() as s:
        return [tuple(r) for r in s.execute(sa.select(CertificatePdf.status, CertificatePdf.result).where(
            CertificatePdf.calibration_id == cid).order_by(CertificatePdf.id))]


def test_the_pdf_is_printed_once_then_served_from_storage(client, auth, session_factory, printer):
    cid = _calibration(client, auth("technician"))
    first = _pdf(client, auth(), cid)
    assert first.status_code == 200 and first.headers["content-type"] == "application/pdf", first.text
    again = _pdf(client, auth("supervisor"), cid)  # another reader, later: the stored PDF, not a new print
    assert again.content == first.content == b"%PDF-1.4 print 1" and len(printer) == 1
    assert _rows(session_factory, cid) == [("done", first.content)]
    # What it certifies changes (an annotation): printed again, the first PDF kept.
    r = client.patch(f"/api/calibrations/{cid}", json={"notes": "re-levelled"}, headers=auth("technician"))
    assert r.status_code == 200, r.text
    changed = _pdf(client, auth(), cid)
    assert changed.status_code == 200 and changed.content == b"%PDF-1.4 print 2" and "re-levelled" in printer[-1]
    assert [st for st, _ in _rows(session_factory, cid)] == ["done", "done"]


def test_a_failed_print_is_503_and_the_next_request_prints_again(client, auth, session_factory, monkeypatch):
    from imulab.app.records import certificate

    cid = _calibration(client, auth("technician"))
    monkeypatch.setattr(certificate, "chromium_path", lambda: None)
    r = _pdf(client, auth(), cid)
    assert r.status_code == 503 and "Chromium" in r.json()["detail"], r.text
    assert [st for st, _ in _rows(session_factory, cid)] == ["failed"]
    monkeypatch.setattr(certificate, "html_to_pdf", lambda html, **kw: b"%PDF-1.4 now")
    r = _pdf(client, auth(), cid)
    assert r.status_code == 200 and r.content == b"%PDF-1.4 now"
    assert _rows(session_factory, cid) == [("done", b"%PDF-1.4 now")]  # the same row, queued again


def test_a_job_run_twice_stores_one_pdf(client, auth, session_factory, printer, monkeypatch):
    from imulab.app.jobs import JobRunner
    from imulab.app.records import certificate_pdf

    cid = _calibration(client, auth("technician"))
    runner = client.app.state.jobs
    monkeypatch.setattr(runner, "submit", lambda kind, row_id: None)  # queued, not run
    monkeypatch.setattr(certificate_pdf, "WAIT_S", 0.0)
    r = _pdf(client, auth(), cid)
    assert r.status_code == 503 and r.headers["retry-after"] and "still being printed" in r.json()["detail"]
    [(status, _)] = _rows(session_factory, cid)
    assert status == "queued"
    from imulab.app.records.models import CertificatePdf

    with session_factory() as s:
        row_id = s.scalar(sa.select(CertificatePdf.id).where(CertificatePdf.calibration_id == cid))
    inline = JobRunner(session_factory, mode="inline")
    assert inline.run(certificate_pdf.KIND, row_id) == "done"
    assert inline.run(certificate_pdf.KIND, row_id) == "skipped"  # a retried job stores nothing
    assert _rows(session_factory, cid) == [("done", b"%PDF-1.4 print 1")] and len(printer) == 1
    assert _pdf(client, auth(), cid).content == b"%PDF-1.4 print 1"


@pytest.fixture()
def served(fresh_database, monkeypatch):
    """(url, TestClient, headers) of an app on a fresh database whose jobs run as they do in production:
    the server's own job thread on SQLite, the job engine (``imulab worker``) on PostgreSQL."""
    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app
    from imulab.app.records import certificate_pdf

    url = fresh_database
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="technician", name="pdf-test")
        s.commit()
    eng.dispose()
    monkeypatch.setattr(certificate_pdf, "WAIT_S", 3 * WAIT_S)  # a worker to start, and Chromium, under load
    with TestClient(create_app(Settings(database_url=url))) as client:
        yield url, client, {"Authorization": f"Bearer {token}"}


@needs_chromium
def test_the_servers_own_job_thread_prints_on_sqlite(served):
    url, client, headers = served
    if not url.startswith("sqlite"):
        pytest.skip("on PostgreSQL the job engine's workers print (the test below)")
    cid = _calibration(client, headers)
    r = _pdf(client, headers, cid)
    assert r.status_code == 200 and r.content.startswith(b"%PDF"), r.text[:300]
    assert _pdf(client, headers, cid).content == r.content  # served from storage


def _state(url, cid) -> tuple[list, list]:
    """(certificate rows' (id, status), procrastinate jobs' (status, attempts)) of calibration ``cid``."""
    eng = sa.create_engine(url)
    try:
        with eng.connect() as c:
            rows = [tuple(r) for r in c.execute(sa.text(
                "SELECT id, status FROM certificate_pdfs WHERE calibration_id = :c ORDER BY id"), {"c": cid})]
            jobs = [tuple(r) for r in c.execute(sa.text(
                "SELECT status::text, attempts FROM procrastinate.procrastinate_jobs WHERE task_name = 'imulab.job' "
                "AND args->>'kind' = 'certificate-pdf' AND (args->>'row_id')::int = ANY(:ids) ORDER BY id"),
                {"ids": [r[0] for r in rows] or [0]})]
            return rows, jobs
    finally:
        eng.dispose()


@needs_pg
@needs_chromium
def test_a_worker_killed_mid_print_another_finishes_it_with_one_pdf(served, tmp_path):
    url, client, headers = served
    cid = _calibration(client, headers)
    answer = {}
    asking = threading.Thread(target=lambda: answer.update(r=_pdf(client, headers, cid)), daemon=True)
    with worker(url, tmp_path, "pdf-a", "slow-pdf:600") as (a, log_a):
        asking.start()  # the request waits for its PDF
        _wait(lambda: _state(url, cid)[0][-1:] and _state(url, cid)[0][-1][1] == "running"
              and _state(url, cid)[1] == [("doing", 0)], "worker A to take the print", logs=[log_a])
        a.send_signal(signal.SIGKILL)
        a.wait(timeout=30)
    assert "r" not in answer  # nobody printed it yet: the request still waits
    with worker(url, tmp_path, "pdf-b") as (b, log_b):
        asking.join(timeout=3 * WAIT_S)
        assert not asking.is_alive(), log_b.read_text(errors="replace")[-3000:]
        b.send_signal(signal.SIGTERM)
        assert b.wait(timeout=WAIT_S) == 0
    r = answer["r"]
    assert r.status_code == 200 and r.content.startswith(b"%PDF"), r.text[:300]
    rows, jobs = _state(url, cid)
    assert [st for _, st in rows] == ["done"]  # one row, one stored PDF
    assert [st for st, _ in jobs] == ["succeeded"] and jobs[0][1] >= 1, jobs  # retried once after the kill
    assert _pdf(client, headers, cid).content == r.content  # and it is what is served from now on

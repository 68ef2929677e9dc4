"""Requests that wait for a background job hold no thread: 60 certificate-PDF waits on one slow job (more
than the 40 threads of the pool that serves every sync route) leave the server answering everything else.

On SQLite the job runs on the server's own job thread (held by a gate here); on PostgreSQL on an ``imulab
worker`` (tests/app/job_worker.py ``gate-pdf``, held until a file exists). No timed asserts: the health check
and a unit's GET must answer while every wait is still pending (the job cannot finish before the test opens
its gate), and each wait is bounded generously only so that a broken server fails instead of hanging.
"""

from __future__ import annotations

import threading

import pytest

from tests.app.test_certificate_jobs import _calibration, _pdf, served  # noqa: F401  (served: a fixture)
from tests.app.test_job_engine import WAIT_S, _wait, worker

#: Concurrent waits: more than anyio's default thread limiter (40), which every sync route shares.
N_WAITS = 60


@pytest.fixture()
def waits_counted(monkeypatch):
    """The number of PDF requests that have reached their wait (each computes its content key just before)."""
    from imulab.app.records import certificate_pdf

    seen, lock = [0], threading.Lock()
    key = certificate_pdf.content_key

    def counted(ctx):
        with lock:
            seen[0] += 1
        return key(ctx)

    monkeypatch.setattr(certificate_pdf, "content_key", counted)
    return lambda: seen[0]


def _flood(client, headers, cid, answers: list) -> list[threading.Thread]:
    threads = [threading.Thread(target=lambda: answers.append(_pdf(client, headers, cid)), daemon=True)
               for _ in range(N_WAITS)]
    for t in threads:
        t.start()
    return threads


def _others_answer_while_waiting(client, headers, serial, answers: list, waiting, logs=()) -> None:
    """With every wait pending: the health check and the unit's GET answer (each in a thread joined
    within WAIT_S), and no wait has ended (the job is gated)."""
    _wait(lambda: waiting() >= N_WAITS, f"{N_WAITS} PDF requests to be waiting", logs=logs)
    got = {}
    probes = [threading.Thread(target=lambda: got.update(health=client.get("/api/health")), daemon=True),
              threading.Thread(target=lambda: got.update(unit=client.get(f"/api/units/{serial}", headers=headers)),
                               daemon=True)]
    for t in probes:
        t.start()
    for t in probes:
        t.join(timeout=WAIT_S)
    assert sorted(got) == ["health", "unit"], f"answered while {N_WAITS} PDF waits were pending: {sorted(got)}"
    assert got["health"].status_code == 200 and got["unit"].status_code == 200, (got["health"].text, got["unit"].text)
    assert answers == [], "a PDF wait ended before its job could"


def _all_served(threads, answers: list, content: bytes) -> None:
    for t in threads:
        t.join(timeout=3 * WAIT_S)
    assert len(answers) == N_WAITS
    assert {(r.status_code, r.content) for r in answers} == {(200, content)}, answers[0].text[:300]


def test_pdf_waits_hold_no_thread_on_the_servers_job_thread(served, waits_counted, monkeypatch):  # noqa: F811
    from imulab.app.records import certificate

    url, client, headers = served
    if not url.startswith("sqlite"):
        pytest.skip("on PostgreSQL the job engine's workers print (the test below)")
    gate = threading.Event()

    def gated(html: str, **kw) -> bytes:
        gate.wait(timeout=3 * WAIT_S)
        return b"%PDF-1.4 gated"

    monkeypatch.setattr(certificate, "html_to_pdf", gated)
    cid = _calibration(client, headers)
    serial = client.get(f"/api/calibrations/{cid}", headers=headers).json()["unit"]
    answers: list = []
    threads = _flood(client, headers, cid, answers)
    try:
        _others_answer_while_waiting(client, headers, serial, answers, waits_counted)
    finally:
        gate.set()
    _all_served(threads, answers, b"%PDF-1.4 gated")


def test_pdf_waits_hold_no_thread_with_a_job_engine_worker(served, waits_counted, tmp_path):  # noqa: F811
    url, client, headers = served
    if not url.startswith("postgresql"):
        pytest.skip("the job engine runs on PostgreSQL (the test above is SQLite's)")
    gate = tmp_path / "print-now"
    cid = _calibration(client, headers)
    serial = client.get(f"/api/calibrations/{cid}", headers=headers).json()["unit"]
    answers: list = []
    with worker(url, tmp_path, "pdf-gate", f"gate-pdf:{gate}") as (_, log):
        threads = _flood(client, headers, cid, answers)
        try:
            _others_answer_while_waiting(client, headers, serial, answers, waits_counted, logs=[log])
        finally:
            gate.touch()
        _all_served(threads, answers, b"%PDF-1.4 gated")

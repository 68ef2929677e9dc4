"""``serve --workers N``: the answer to a large upload ends its connection (imulab.app.balance), so the next
request is accepted by whichever process gets to it first; small requests keep theirs."""

from __future__ import annotations

import asyncio

from imulab.app.balance import CLOSE_AFTER_BYTES, CloseAfterUpload


def _answer(content_length: int | None) -> list[tuple[bytes, bytes]]:
    sent = []

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 201, "headers": [(b"content-type", b"application/json")]})
        await send({"type": "http.response.body", "body": b"{}"})

    async def send(message):
        sent.append(message)

    headers = [] if content_length is None else [(b"content-length", str(content_length).encode())]
    scope = {"type": "http", "method": "POST", "path": "/api/units/X/accel-calibrations", "headers": headers}
    asyncio.run(CloseAfterUpload(app)(scope, None, send))
    assert sent[1] == {"type": "http.response.body", "body": b"{}"}
    return sent[0]["headers"]


def test_a_large_upload_ends_its_connection():
    assert (b"connection", b"close") in _answer(CLOSE_AFTER_BYTES)
    assert (b"connection", b"close") in _answer(3_200_000)


def test_small_requests_keep_their_connection():
    for n in (None, 0, 2_000, CLOSE_AFTER_BYTES - 1):
        assert all(k != b"connection" for k, _ in _answer(n)), n


def test_only_processes_that_share_a_socket_close():
    from imulab.app.config import Settings
    from imulab.app.main import create_app

    def has_it(app) -> bool:
        return any(m.cls is CloseAfterUpload for m in app.user_middleware)

    assert not has_it(create_app(Settings(database_url="sqlite://")))  # one process: keep-alive as ever
    assert has_it(create_app(Settings(database_url="sqlite://", shares_socket=True)))  # serve --workers N's apps

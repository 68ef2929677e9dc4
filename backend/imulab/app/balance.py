"""Spreading uploads over the server processes of ``imulab serve --workers N``.

The N processes accept on one listening socket, and a connection stays with
the process that accepted it. A fixture that keeps its connection open sends
every calibration to that one process, and when many fixtures connect at once
one process can accept them all (asyncio accepts whatever is waiting in one
go): measured with bench/line.py, 2 processes answered all of 30 fixtures'
calibrations from one process while the other idled. A proxy in front
(docker-compose.yml's nginx) balances each request; without one, this
middleware closes the connection after a large upload (a calibration body),
so the fixture's next request is a new connection, accepted by whichever
process gets to it first: the least busy one. A connection costs well under
a millisecond on a LAN; a calibration costs tens of milliseconds of computing.
Small requests (the browser's) keep their connections.

Why not ``SO_REUSEPORT`` (one listening socket per process): the kernel then
picks the process by a hash of the connection's addresses, blind to how busy
each one is, so a process with a queue still gets its share of new
connections; on the shared socket the process that is free to accept first
takes it. Measured with bench/line.py (50 fixtures): 151/149 calibrations with
2 processes, 79/77/73/71 with 4; 637/563 with 200 fixtures on 2.
"""

from __future__ import annotations

#: Uploads of at least this many bytes end their connection (a calibration body is 0.1-4 MB).
CLOSE_AFTER_BYTES = 64 * 1024


class CloseAfterUpload:
    """ASGI middleware: ``Connection: close`` on the answer to a request of ``Content-Length`` >= ``min_bytes``."""

    def __init__(self, app, min_bytes: int = CLOSE_AFTER_BYTES):
        self.app, self.min_bytes = app, min_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not self._large(scope):
            return await self.app(scope, receive, send)

        async def send_closing(message):
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"connection"]
                message = {**message, "headers": [*headers, (b"connection", b"close")]}
            await send(message)

        return await self.app(scope, receive, send_closing)

    def _large(self, scope) -> bool:
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                return v.isdigit() and int(v) >= self.min_bytes
        return False

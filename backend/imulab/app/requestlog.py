"""One log line per request, with its request id (also the ``X-Request-ID`` header of every answer).

The id is the caller's ``X-Request-ID`` when it is a sane token (1-64 of
``A-Z a-z 0-9 . _ -``: a proxy's or a fixture's own id, so one request can be
followed through the proxy, this server and the fixture's log), else 16 new
hex digits. It is in ``request.state.request_id`` and :data:`REQUEST_ID`, and
the 500 answer quotes it (errors.py). The line (logger ``imulab.access``):
``<id> <client> "<METHOD> <path>" <status> <ms> ms``, no query string (it may
hold secrets; security.py redacts the rest).
"""

from __future__ import annotations

import logging
import re
import time
import uuid
from contextvars import ContextVar

log = logging.getLogger("imulab.access")

REQUEST_ID: ContextVar[str | None] = ContextVar("imulab_request_id", default=None)
_VALID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
HEADER = b"x-request-id"


class RequestLog:
    """Pure ASGI middleware (streams and WebSockets pass through untouched but for the id)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        given = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == HEADER), "")
        rid = given if _VALID.match(given) else uuid.uuid4().hex[:16]
        scope.setdefault("state", {})["request_id"] = rid
        token = REQUEST_ID.set(rid)
        t0 = time.perf_counter()
        scope["state"]["started"] = t0  # a handler's Server-Timing counts the body's receipt from here
        status = [None]

        async def send_with_id(message):
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                message["headers"] = [*(h for h in message.get("headers", ()) if h[0].lower() != HEADER),
                                      (HEADER, rid.encode())]
            elif message["type"] == "websocket.accept":
                status[0] = 101
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            REQUEST_ID.reset(token)
            client = scope.get("client")
            method = scope.get("method", "WS")
            log.info('%s %s "%s %s" %s %.1f ms', rid, client[0] if client else "-", method, scope.get("path", ""),
                     status[0] if status[0] is not None else "-", (time.perf_counter() - t0) * 1000)

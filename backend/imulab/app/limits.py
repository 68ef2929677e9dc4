"""Request body size limit (pure ASGI, so nothing larger is ever buffered)."""

from __future__ import annotations

import json

from .db import READ_ONLY


def _mib(n: int) -> str:
    return f"{n / 1048576:.0f} MiB" if n >= 1048576 else f"{n} bytes"


#: Paths whose bodies are file uploads (multipart), held to ``max_upload_bytes`` instead.
UPLOAD_PATHS = ("/api/replays/upload",)


class BodySizeLimit:
    def __init__(self, app, max_bytes: int, max_upload_bytes: int | None = None):
        self.app = app
        self.max_bytes = max_bytes
        self.max_upload_bytes = max(max_bytes, max_upload_bytes or max_bytes)

    def _reject(self, size_text: str, limit: int):
        setting = "IMULAB_MAX_UPLOAD_BYTES" if limit != self.max_bytes else "IMULAB_MAX_BODY_BYTES"
        body = json.dumps({"detail": f"request body {size_text} exceeds the limit of {_mib(limit)} "
                                     f"({setting}); send shorter captures or split the request"}).encode()
        return body

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.max_upload_bytes if scope.get("path") in UPLOAD_PATHS else self.max_bytes
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            return await self._send_413(send, f"of {int(declared)} bytes", limit)
        seen = 0
        too_big = False

        async def limited_receive():
            nonlocal seen, too_big
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    too_big = True
                    raise _TooLarge()
            return msg

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await self._send_413(send, "of more bytes", limit)

    async def _send_413(self, send, size_text, limit):
        body = self._reject(size_text, limit)
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    pass


#: GETs that write (the audit entry of an export or certificate) keep the write lock.
_WRITING_GET = ("/export", "/certificate")


class ReadOnlyGets:
    """Mark plain GET requests read-only for the database layer (db.READ_ONLY)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] in ("GET", "HEAD") \
                and not scope["path"].endswith(_WRITING_GET):
            token = READ_ONLY.set(True)
            try:
                return await self.app(scope, receive, send)
            finally:
                READ_ONLY.reset(token)
        return await self.app(scope, receive, send)

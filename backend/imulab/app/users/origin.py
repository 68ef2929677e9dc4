"""Login CSRF: a browser's ``Origin`` header must name this server (sign-in and the first admin's setup)."""

from __future__ import annotations

from urllib.parse import urlsplit

from fastapi import Request


def same_origin(request: Request) -> bool:
    """A browser's Origin header, when present, must name this server (login CSRF)."""
    origin = request.headers.get("origin")
    if not origin or origin == "null":
        return origin is None
    return urlsplit(origin).netloc.lower() == request.headers.get("host", "").lower()

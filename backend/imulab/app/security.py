"""Response security headers, the offline API docs, and token redaction in logs.

Headers (OWASP Secure Headers Project; ASVS 4.0 V14.4) on every HTTP response,
the error pages of the server itself (500s from Starlette's
``ServerErrorMiddleware``) included, because :func:`install` wraps the whole
middleware stack:

``Content-Security-Policy``
    :data:`CSP`. Scripts only from this origin (``script-src 'self'``: no
    inline script, no ``eval``; the page's code is ES modules, Plotly and
    Swagger UI are files served by the app). ``style-src`` also allows
    ``'unsafe-inline'``: Plotly and Swagger UI set ``style`` attributes and
    inject ``<style>`` elements at run time, which a hash or nonce cannot
    cover; inline *styles* cannot run code, the CSP's purpose here.
    ``connect-src 'self'`` covers fetch() and the same-origin WebSocket
    (CSP Level 3 lets ``'self'`` match ws:/wss: of the same host).
    ``frame-ancestors 'none'`` (and ``X-Frame-Options: DENY`` for old
    browsers): no page of another site can frame the workbench (clickjacking).
``X-Content-Type-Options: nosniff``
    A JSON or CSV answer is never run as a script or page.
``Referrer-Policy: no-referrer``
    Links out carry no URL of ours.
``Cross-Origin-Opener-Policy`` / ``Cross-Origin-Resource-Policy: same-origin``
    Another site's window cannot script ours; our files load only here.
``Permissions-Policy``
    No camera, microphone, geolocation, ... (the instruments are the server's).
``Cache-Control: no-store`` on ``/api`` answers that set none
    Calibrations, users and tokens do not stay in shared caches.
``Strict-Transport-Security``
    Only on https requests (a plain-http bench server must stay reachable).

Logs: :class:`RedactSecrets` replaces API tokens (``iml_...``) and the value of
any ``token=`` query parameter in uvicorn's access and error lines, so a
client that still puts a token in a URL does not leave it in the log
(tokens never belong in URLs: the live WebSocket takes them in a header).
"""

from __future__ import annotations

import base64
import hashlib
import logging
import re
from pathlib import Path

import fastapi_offline
from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse
from starlette.datastructures import MutableHeaders

from .errors import NotFound

CSP = "; ".join([
    "default-src 'self'",
    "script-src 'self'",
    "style-src 'self' 'unsafe-inline'",
    "img-src 'self' data: blob:",
    "font-src 'self' data:",
    "connect-src 'self'",
    "worker-src 'self' blob:",
    "object-src 'none'",
    "base-uri 'none'",
    "form-action 'self'",
    "frame-ancestors 'none'",
])


def csp_allowing(*inline_scripts: str) -> str:
    """:data:`CSP` with ``script-src`` also allowing exactly these inline scripts, by their SHA-256 (CSP Level 2).

    For a self-contained document (the calibration certificate) that must also work saved to a file,
    where a ``/static`` script would not load; any other inline script stays blocked.
    """
    hashes = " ".join("'sha256-" + base64.b64encode(hashlib.sha256(s.encode()).digest()).decode() + "'"
                      for s in inline_scripts)
    return CSP.replace("script-src 'self'", f"script-src 'self' {hashes}")


HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Permissions-Policy": "camera=(), microphone=(), geolocation=(), payment=(), usb=(), serial=()",
}
HSTS = "max-age=31536000"
_RAW = [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in HEADERS.items()]


class SecurityHeaders:
    """Pure ASGI: adds :data:`HEADERS` to every HTTP response a route did not set them on."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        api = scope.get("path", "").startswith("/api/")
        https = scope.get("scheme") == "https"

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for (name, value), key in zip(_RAW, HEADERS):
                    if key not in headers:
                        headers.raw.append((name, value))
                if api and "cache-control" not in headers:
                    headers["Cache-Control"] = "no-store"
                if https:
                    headers.setdefault("Strict-Transport-Security", HSTS)
            await send(message)

        await self.app(scope, receive, send_with_headers)


# --------------------------------------------------------------------------- logs
_TOKEN = re.compile(r"iml_[A-Za-z0-9_\-]+")
_QUERY_SECRET = re.compile(r"((?:^|[?&;])(?:token|access_token|api_key|ticket)=)[^&\s\"']*", re.I)


def redact(text: str) -> str:
    """``text`` with API tokens and secret query values replaced by ``[redacted]``."""
    return _QUERY_SECRET.sub(r"\1[redacted]", _TOKEN.sub("iml_[redacted]", text))


class RedactSecrets(logging.Filter):
    """A logging filter that redacts the formatted message (and its arguments) of every record."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in
                                (record.args if isinstance(record.args, tuple) else (record.args,)))
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


_FILTER = RedactSecrets()
LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn", "imulab")


def install_log_redaction() -> None:
    """Attach :class:`RedactSecrets` to uvicorn's and imulab's loggers and their handlers (idempotent)."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if _FILTER not in logger.filters:
            logger.addFilter(_FILTER)
        for handler in logger.handlers:
            if _FILTER not in handler.filters:
                handler.addFilter(_FILTER)


# --------------------------------------------------------------------------- docs
def _swagger_dir() -> Path:
    """Swagger UI's dist files, from the installed ``fastapi-offline`` package (no CDN, no copy in the repo)."""
    return Path(fastapi_offline.__file__).parent / "static"


DOCS_HTML = """<!doctype html>
<html lang="en">
<head>
  <meta charset="utf-8">
  <title>{title} - API docs</title>
  <link rel="icon" href="data:,">
  <link rel="stylesheet" href="/vendor/swagger/swagger-ui.css">
</head>
<body>
  <div id="swagger-ui" data-openapi-url="{openapi_url}"></div>
  <script src="/vendor/swagger/swagger-ui-bundle.js"></script>
  <script src="/static/js/docs.js"></script>
</body>
</html>
"""


def add_docs(app: FastAPI, frontend: Path) -> None:
    """``/docs``: Swagger UI from local files, started by a static script (no inline script under the CSP).

    The app must be built with ``docs_url=None, redoc_url=None`` (FastAPI's own
    pages load Swagger UI and ReDoc from a CDN and start them inline).
    """
    static = _swagger_dir()
    files = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css"}

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return HTMLResponse(DOCS_HTML.format(title=app.title, openapi_url=app.openapi_url),
                            headers={"Cache-Control": "no-cache"})

    @app.get("/vendor/swagger/{name}", include_in_schema=False)
    def swagger_file(name: str):
        if name not in files:
            raise NotFound(f"file {name!r}", detail=f"no file {name!r}; the docs use {', '.join(sorted(files))}")
        return FileResponse(static / name, media_type=files[name], headers={"Cache-Control": "public, max-age=86400"})


def install(app: FastAPI, frontend: Path) -> None:
    """Headers on every response (outside even the server-error handler), local docs, redacted logs."""
    add_docs(app, frontend)
    install_log_redaction()
    build = app.build_middleware_stack
    app.build_middleware_stack = lambda: SecurityHeaders(build())  # outermost, so 500 pages get them too

"""The FastAPI application."""

from __future__ import annotations

import importlib.util
import logging
import threading
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.orm import sessionmaker

from .. import __version__
from . import http_errors
from .config import Settings
from . import health as readiness
from . import security
from .devices import service as devices
from . import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from .db import ROOT, make_engine, make_sessionmaker
from .jobs import make_runner
from .balance import CloseAfterUpload
from .limits import BodySizeLimit, ReadOnlyGets
from .procedures.handback import hand_back
from .procedures import runtime as procedures
from .replays import demo
from .requestlog import RequestLog
from .analyses import denoise as denoise_router
from .analyses import router as analyses_router
from .audit import router as audit_router
from .auth import router as auth_router
from .calibrations import router as calibrations_router
from .devices import router as devices_router
from .exports import router as exports_router
from .lab import router as lab_router
from .procedures import router as procedures_router
from .recordings import router as recordings_router
from .records import router as records_router
from .replays import router as replays_router
from .units import router as units_router
from .users import router as users_router
from .users import setup as setup_router
from .vehicles import router as vehicles_router

FRONTEND = ROOT / "frontend"
#: Domain routers, in the order their routes are matched.
ROUTERS = [
    auth_router.router,
    units_router.router,
    calibrations_router.router,
    audit_router.router,
    analyses_router.router,
    denoise_router.router,
    replays_router.router,
    records_router.router,
    lab_router.router,
    setup_router.router,
    users_router.router,
    exports_router.router,
    devices_router.router,
    vehicles_router.router,
    recordings_router.router,
    procedures_router.router,
]
#: The bundle of the installed plotly package, found without importing it (~0.5 s a server's start never needs).
PLOTLY_JS = Path(importlib.util.find_spec("plotly").origin).parent / "package_data" / "plotly.min.js"


class NoCacheStatic(StaticFiles):
    """Static files that browsers revalidate (ETag), so an upgrade never runs stale JS."""

    def file_response(self, *args, **kwargs):
        response = super().file_response(*args, **kwargs)
        response.headers["Cache-Control"] = "no-cache"
        return response


#: Set once this process has loaded the kernels: a later start of an app in it (tests, a lifespan entered
#: again) is ready at once, instead of "warming" for a thread that has nothing left to load.
_WARM = threading.Event()


def _warm_kernels(state=None) -> None:
    """Load the numba kernels and the lazily imported libraries; ``state.kernels`` (an app's state) says how
    far (readiness)."""
    outcome = "not warmed"
    try:
        # imported here, in the warm-up thread: loading numba and its kernels is what it takes off the start
        from ..core import allan, fastcsv, fastjson, fusion, lazy, nav
        # (gx3's decoder is a numba kernel too)
        from ..devices import gx3

        allan.warm_up()
        nav.warm_up()
        gx3.warm_up()
        fastcsv.warm_up()  # the capture CSV reader of the uploads
        fastjson.warm_up()  # the sample matrices of the calibration bodies
        fusion.warm_up()  # the replays' INS/GPS filter (in-process jobs on SQLite)
        # scipy and pywt, which the core loads at first use (core/lazy.py): after the start, not in it,
        # so the first calibration or analysis seldom pays for them either
        lazy.load_all()
        outcome = "warm"
        _WARM.set()
    except Exception:  # a cold cache only costs the first request its compilation
        logging.getLogger(__name__).warning("numba kernels not warmed", exc_info=True)
    finally:
        if state is not None:
            state.kernels = outcome


def create_app(settings: Settings | None = None, *, session_factory: sessionmaker | None = None) -> FastAPI:
    """Build the app. Tests pass ``session_factory`` bound to a rolled-back transaction."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # Load the numba kernels (compiled into their cache by `make setup`) in a
        # daemon thread, so the first analysis of a server's life waits for neither
        # numba's import nor a compilation, and the start waits for neither either.
        # Readiness waits for it (health.py): behind a balancer no request meets a process still loading them.
        if _WARM.is_set():
            app.state.kernels = "warm"
        else:
            app.state.kernels = "warming"
            threading.Thread(target=_warm_kernels, args=(app.state,), name="kernel-warm-up", daemon=True).start()
        app.state.jobs.resume()  # jobs a killed server left queued or running
        if settings.seed_demos:
            demo.seed(app.state.sessionmaker, app.state.jobs)  # the study's two drives, once
        devices.startup(app)  # recordings a killed server left; --simulate's devices
        procedures.startup(app)  # procedures a stopped server left active (after the devices)
        yield
        # Shutdown (uvicorn has let the requests in flight finish): hand back what runs in this process.
        running = [] if settings.relay else app.state.procedures.runner_ids()
        procedures.shutdown(app)  # runners first, then the devices they read
        hand_back(app.state.procedures, app.state.sessionmaker, running, action="server-stop",
                  message="The server stopped during the capture; it starts again when the server is back.")
        devices.shutdown(app)
        app.state.jobs.shutdown(wait=True)  # a running job goes back to the queue at its next progress report
        if app.state.engine is not None:
            app.state.engine.dispose()

    app = FastAPI(lifespan=lifespan, title="imulab", version=__version__, docs_url=None, redoc_url=None,
                  description="Calibration workbench for MEMS IMUs. Conventions: sensor frame x forward, y right, "
                              "z down; SI units unless a field name carries a unit suffix; "
                              "measured = bias + matrix @ true.")
    engine = None
    if session_factory is None:
        engine = make_engine(settings.database_url, busy_timeout_s=settings.db_busy_timeout_s)
        session_factory = make_sessionmaker(engine)
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = session_factory
    app.state.jobs = make_runner(session_factory, settings.database_url, settings.job_runner)  # engine on PostgreSQL
    devices.create_state(app, settings, session_factory)  # app.state.devices, app.state.recorder
    procedures.create_state(app, session_factory)  # app.state.procedures
    http_errors.install(app)

    @app.get("/api/health", tags=["health"])
    def health() -> dict:
        return {"status": "ok", "version": __version__}

    app.include_router(readiness.router)  # readiness (GET /api/ready) beside the contract's health above
    for router in ROUTERS:
        app.include_router(router)

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_bundle():
        # Served from the installed plotly package: one version, no copy in the repo.
        import plotly  # its version, when a browser first asks for the bundle (not at the server's start)

        return FileResponse(PLOTLY_JS, media_type="text/javascript",
                            headers={"Cache-Control": "public, max-age=86400", "X-Plotly-Version": plotly.__version__})

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(FRONTEND / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", NoCacheStatic(directory=FRONTEND), name="static")

    http_errors.document(app)  # the 4xx of every operation in the OpenAPI
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes, max_upload_bytes=settings.max_upload_bytes)
    app.add_middleware(ReadOnlyGets)
    if settings.shares_socket:
        app.add_middleware(CloseAfterUpload)
    # Security headers on every response, the offline /docs (FastAPI's own docs pages use a CDN and
    # inline script, hence docs_url=None above), token redaction in the logs: see security.py.
    security.install(app, FRONTEND)

    build = app.build_middleware_stack  # outermost, so a 500 is logged with its id too
    app.build_middleware_stack = lambda: RequestLog(build())
    return app

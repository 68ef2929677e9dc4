"""The FastAPI application."""

from __future__ import annotations

from contextlib import asynccontextmanager
from pathlib import Path

import plotly
from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.orm import sessionmaker

from .. import __version__
from . import errors
from .config import Settings
from .db import ROOT, make_engine, make_sessionmaker
from .limits import BodySizeLimit

FRONTEND = ROOT / "frontend"
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


def create_app(settings: Settings | None = None, *, session_factory: sessionmaker | None = None) -> FastAPI:
    """Build the app. Tests pass ``session_factory`` bound to a rolled-back transaction."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        if app.state.engine is not None:
            app.state.engine.dispose()

    app = FastAPI(lifespan=lifespan, title="imulab", version=__version__,
                  description="Calibration workbench for MEMS IMUs. Conventions: sensor frame x forward, y right, "
                              "z down; SI units unless a field name carries a unit suffix; "
                              "measured = bias + matrix @ true.")
    engine = None
    if session_factory is None:
        engine = make_engine(settings.database_url)
        session_factory = make_sessionmaker(engine)
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = session_factory
    errors.install(app)

    from .audit.router import router as audit_router
    from .calibrations.router import router as calibrations_router
    from .units.router import router as units_router

    @app.get("/api/health", tags=["health"])
    def health() -> dict:
        return {"status": "ok", "version": __version__}

    app.include_router(units_router)
    app.include_router(calibrations_router)
    app.include_router(audit_router)

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_bundle():
        # Served from the installed plotly package: one version, no copy in the repo.
        return FileResponse(PLOTLY_JS, media_type="text/javascript",
                            headers={"Cache-Control": "public, max-age=86400", "X-Plotly-Version": plotly.__version__})

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(FRONTEND / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=FRONTEND), name="static")

    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    return app

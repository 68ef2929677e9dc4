"""The app's procedure runtime: ``app.state.procedures``, started and stopped with the app (main.py)."""

from __future__ import annotations

from .engine import ProcedureEngine
from .relay import RelayEngine


def create_state(app, session_factory) -> None:
    """``app.state.procedures``: the engine (no runner starts before :func:`startup`)."""
    if getattr(app.state.settings, "relay", False):  # a station runs them (relay.py)
        app.state.procedures = RelayEngine(app, session_factory, app.state.bus)
        return
    app.state.procedures = ProcedureEngine(app, session_factory)


def startup(app) -> None:
    """Resume the procedures a stopped server left active (after the devices are connected)."""
    app.state.procedures.startup()


def shutdown(app) -> None:
    """Stop the runners (before the devices stop); the database already holds every finished step."""
    app.state.procedures.shutdown()

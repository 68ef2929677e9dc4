"""Guided calibrations: six-face, rate-table and thermal procedures as persisted state machines.

* ``service.py``: the state machine (every transition committed) and the
  result, stored through the same code as the calibration REST endpoints;
* ``engine.py``: the live side, one runner thread per active procedure fed by
  the IMU's samples (``app.state.devices``), resumed after a restart;
* ``detect.py``: "is the unit in place and still / is the table at the rate",
  and the checks of one capture;
* ``plans.py``: the steps, their order, instructions and capture lengths;
* thermal (docs/method.md §7): ``thermal_plan.py`` (setpoints or a ramp, the
  estimated end), ``thermal_runner.py`` (chamber, soak, temperatures; its own
  runner thread), ``thermal_service.py`` (its transitions, the fit stored on
  finish).

REST (docs/contract.md §2.4): ``POST /api/units/{serial}/procedures``,
``GET /api/procedures/{id}``, ``POST /api/procedures/{id}/actions``; also
``GET /api/units/{serial}/procedures``, ``GET /api/procedures?active=true``,
``GET /api/procedures/{id}/events``.
"""

from __future__ import annotations


def create_state(app, session_factory) -> None:
    """``app.state.procedures``: the engine (no runner starts before :func:`startup`)."""
    if getattr(app.state.settings, "relay", False):  # a station runs them (relay.py)
        from .relay import RelayEngine

        app.state.procedures = RelayEngine(app, session_factory, app.state.bus)
        return
    from .engine import ProcedureEngine

    app.state.procedures = ProcedureEngine(app, session_factory)


def startup(app) -> None:
    """Resume the procedures a stopped server left active (after the devices are connected)."""
    app.state.procedures.startup()


def shutdown(app) -> None:
    """Stop the runners (before the devices stop); the database already holds every finished step."""
    app.state.procedures.shutdown()

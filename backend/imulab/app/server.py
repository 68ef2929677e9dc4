"""``imulab serve``: migrate, bootstrap a first token, run uvicorn (one process, or N on PostgreSQL).

* ``imulab serve`` (the default, ``make run``): one process with everything in
  it, devices and procedures included (SQLite or PostgreSQL), as before.
* ``imulab serve --workers N`` (N > 1, PostgreSQL only): N uvicorn worker
  processes on one port, each in relay mode (:mod:`imulab.app.devices.relay`,
  :mod:`imulab.app.procedures.relay`): the devices belong to ``imulab station``
  processes; with ``--simulate`` one station with the simulated bench is
  started beside them (and stopped with them). On SQLite, N > 1 is refused:
  SQLite has one writer at a time and no LISTEN/NOTIFY to carry live data
  between processes.
* ``imulab serve --relay``: one process in relay mode (a replica behind a
  load balancer, docker-compose.yml).

Shutdown (SIGTERM / SIGINT): uvicorn stops accepting, lets requests in flight
finish (at most :data:`GRACEFUL_S`), then the app hands back what runs in it:
a procedure capturing goes back to positioning of its step, a running job
back to the queue at its next progress report (jobs not started stay queued),
and the next start resumes both (main.py's lifespan; the database holds every
finished step, see procedures/engine.py).
"""

from __future__ import annotations

import contextlib
import copy
import signal
import socket
import subprocess
import sys
from os import getpid

import sqlalchemy as sa
import uvicorn
from sqlalchemy.engine import make_url
from uvicorn.config import LOGGING_CONFIG

from .auth.repository import count_tokens
from .auth.service import create_token
from .config import Settings, get_settings, pass_to_children
from . import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from .db import make_engine, make_sessionmaker, upgrade
from .main import create_app

#: Seconds uvicorn lets requests in flight finish after SIGTERM.
GRACEFUL_S = 30.0


class Refused(Exception):
    """A combination of options this backend cannot run (the message says why and what to do)."""


def _bootstrap_token(url: str) -> None:
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            if engine.dialect.name == "postgresql":  # replicas starting at once create one token, not one each
                s.execute(sa.text("SELECT pg_advisory_xact_lock(4242, 2)"))
            if count_tokens(s) == 0:
                _, plain = create_token(s, role="admin", name="bootstrap")
                s.commit()
                print("No API token existed; created an admin token (shown once). Paste it into the workbench "
                      "or send it as 'Authorization: Bearer <token>':", file=sys.stderr)
                print(f"    {plain}", file=sys.stderr)
    finally:
        engine.dispose()


def _log_config() -> dict:
    """uvicorn's logging, with API tokens and secret query values redacted from every line (security.py).

    uvicorn's access log is replaced by imulab's (requestlog.py: one line per request, with its id).
    """
    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact"] = {"()": "imulab.app.security.RedactSecrets"}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact")
    config["formatters"]["imulab"] = {"()": "logging.Formatter",
                                      "fmt": "%(asctime)s %(process)d %(levelname)s %(name)s: %(message)s"}
    config["handlers"]["imulab"] = {"formatter": "imulab", "class": "logging.StreamHandler",
                                    "stream": "ext://sys.stderr", "filters": ["redact"]}
    config["loggers"]["imulab"] = {"handlers": ["imulab"], "level": "INFO", "propagate": False}
    return config


def check_options(*, database: str, workers: int, relay: bool, simulate: bool) -> None:
    """Raise :class:`Refused` for what cannot run (N > 1 on SQLite, relay on SQLite)."""
    backend = make_url(database).get_backend_name()
    if workers < 1:
        raise Refused(f"--workers {workers}: give 1 or more server processes")
    if backend != "postgresql" and (workers > 1 or relay):
        what = f"--workers {workers}" if workers > 1 else "--relay"
        raise Refused(f"{what} needs PostgreSQL (--database postgresql+psycopg://...): SQLite lets one process "
                      "write at a time and has no LISTEN/NOTIFY to carry live data and procedure progress between "
                      "processes. On SQLite run one process: imulab serve [--simulate].")


def app_from_environment():
    """The app of one uvicorn worker process (``--workers N``): settings from the parent's environment."""
    env = get_settings()  # what the parent passed on (pass_to_children)
    return create_app(Settings(database_url=env.database_url, relay=True, seed_demos=env.demos, shares_socket=True))


def _start_station(database: str, imus: int = 1) -> subprocess.Popen:
    """``imulab station --simulate`` beside the workers of ``serve --workers N --simulate``."""
    cmd = [sys.executable, "-m", "imulab.cli", "station", "--simulate", "--database", database,
           "--name", f"{socket.gethostname()}-serve-{getpid()}", "--imus", str(imus)]
    return subprocess.Popen(cmd)  # inherits this environment


def serve(*, host: str, port: int, database: str, simulate: bool, workers: int = 1, relay: bool = False,
          imus: int = 1) -> int:
    try:
        check_options(database=database, workers=workers, relay=relay, simulate=simulate)
    except Refused as e:
        print(f"imulab serve: {e}", file=sys.stderr)
        return 2
    upgrade(database)  # idempotent; the embedded default needs no separate step
    _bootstrap_token(database)
    demos = get_settings().demos
    # No permessage-deflate on the WebSockets: the live messages are small (a few display points each, up to
    # 50 a second per device) and compressing them cost more CPU than the rest of their sending (issue 14).
    common = dict(host=host, port=port, log_level="info", log_config=_log_config(), access_log=False,
                  timeout_graceful_shutdown=GRACEFUL_S, ws_per_message_deflate=False)
    if workers == 1:
        station = _start_station(database, imus) if relay and simulate else None
        app = create_app(Settings(database_url=database, simulate=simulate and not relay, seed_demos=demos,
                                  relay=relay, simulate_imus=imus))
        print(f"imulab workbench on http://{host}:{port}/  (API docs: /docs, database: {database}"
              f"{', relay mode' if relay else ''})", file=sys.stderr)
        try:
            with _stopping_exits_0():
                uvicorn.run(app, **common)
        finally:
            _stop(station)
        return 0
    pass_to_children(database_url=database)  # the workers' settings (app_from_environment)
    station = _start_station(database, imus) if simulate else None
    print(f"imulab workbench on http://{host}:{port}/  ({workers} server processes, relay mode; API docs: /docs, "
          f"database: {database})", file=sys.stderr)
    try:
        uvicorn.run("imulab.app.server:app_from_environment", factory=True, workers=workers, **common)
    finally:
        _stop(station)
    return 0


@contextlib.contextmanager
def _stopping_exits_0():
    """A SIGTERM / SIGINT that uvicorn handled (a graceful stop) ends ``imulab serve`` with status 0.

    After its graceful shutdown uvicorn raises the signal again for the handler that was there before it;
    the default one would end the process as killed by the signal (status -15), as if the stop had failed.
    The stop was asked for and done, as ``imulab worker`` and ``imulab station`` report with status 0.
    """
    before = {sig: signal.signal(sig, lambda *_: None) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def _stop(proc: subprocess.Popen | None) -> None:
    if proc is None:
        return
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)

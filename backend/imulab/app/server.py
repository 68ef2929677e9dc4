"""``imulab serve``: migrate, bootstrap a first token, run uvicorn."""

from __future__ import annotations

import sys

from .config import Settings, get_settings


def _bootstrap_token(url: str) -> None:
    from .auth.repository import count_tokens
    from .auth.service import create_token
    from .db import make_engine, make_sessionmaker

    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            if count_tokens(s) == 0:
                _, plain = create_token(s, role="admin", name="bootstrap")
                s.commit()
                print("No API token existed; created an admin token (shown once). Paste it into the workbench "
                      "or send it as 'Authorization: Bearer <token>':", file=sys.stderr)
                print(f"    {plain}", file=sys.stderr)
    finally:
        engine.dispose()


def _log_config() -> dict:
    """uvicorn's logging, with API tokens and secret query values redacted from every line (security.py)."""
    import copy

    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact"] = {"()": "imulab.app.security.RedactSecrets"}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact")
    return config


def serve(*, host: str, port: int, database: str, simulate: bool) -> int:
    import uvicorn

    from .db import upgrade
    from .main import create_app

    upgrade(database)  # idempotent; the embedded default needs no separate step
    _bootstrap_token(database)
    app = create_app(Settings(database_url=database, simulate=simulate, seed_demos=get_settings().demos))
    print(f"imulab workbench on http://{host}:{port}/  (API docs: /docs, database: {database})", file=sys.stderr)
    uvicorn.run(app, host=host, port=port, log_level="info", log_config=_log_config())
    return 0

"""``imulab user create``: the first admin (or any user) from the command line."""

from __future__ import annotations

import sys

from ...core.errors import InputError
from ..auth.service import Principal
from .. import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from ..db import make_engine, make_sessionmaker
from ..errors import Conflict
from .schemas import UserCreate
from .service import create_user


def create_user_cli(url: str, *, username: str, role: str, password: str, display_name: str = "") -> None:
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as session:
            try:
                create_user(session, UserCreate(username=username, role=role, password=password,
                                                display_name=display_name), Principal(None, "cli", "admin"))
            except InputError as exc:
                raise SystemExit(f"imulab user create: {exc.field}: {exc.message}") from None
            except Conflict as exc:
                raise SystemExit(f"imulab user create: {exc.message}") from None
    finally:
        engine.dispose()
        sys.stdout.flush()

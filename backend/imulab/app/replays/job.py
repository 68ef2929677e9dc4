"""The job of a replay row: a posted drive, or a demo drive simulated first.

Its own module so that :mod:`.service` (the replay itself) and :mod:`.demo` (which
calls it) do not import each other.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from ..captures import repository as captures
from ..jobs import handler
from .demo import work as demo_work
from .models import Replay
from .service import run


@handler("replay", Replay)
def _work(session: Session, row: Replay, progress) -> dict:
    if "demo" in row.params:  # one job kind per table: the demo drives are replays too
        return demo_work(session, row, progress)
    cap = captures.get(session, row.imu_capture_id)
    samples, nmea, params = captures.samples(cap), row.nmea, row.params
    session.rollback()  # end the read before the long computation (SQLite: BEGIN IMMEDIATE locks)
    return run(samples, nmea, params, progress)

"""Handing procedures back when the process that runs their runners stops (a station, or one server).

A capture in progress goes back to positioning of its step (the partial
capture is dropped, every finished step is kept), so the database says what
happened while nothing runs it, and whoever runs it next (the restarted server,
the next station to own the IMU) starts that capture again.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable

from .transitions import SYSTEM, load, move

log = logging.getLogger(__name__)


def hand_back(engine, factory, ids: Iterable[int], *, action: str, message: str,
              notify: Callable | None = None) -> list[int]:
    """Capturing procedures among ``ids`` back to positioning (``engine``: its per-procedure locks; its
    runners already stopped); ``notify(proc)`` after each commit. The ids handed back."""
    back = []
    for pid in ids:
        try:
            with engine.lock(pid), factory() as s:
                proc = load(s, pid, for_update=True)
                if proc.state == "capturing":
                    move(s, proc, "positioning", actor=SYSTEM, action=action, message=message,
                         detail={"was": "capturing"})
                    s.commit()
                    back.append(pid)
                    if notify is not None:
                        notify(proc)
        except Exception:
            log.exception("handing back procedure %s failed", pid)
    return back

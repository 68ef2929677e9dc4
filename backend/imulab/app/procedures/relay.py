"""An API server's procedure engine when a station runs the procedures (relay mode).

The state machine is the same code (service.py) and the row the same truth,
committed by whichever process acted; only the live side moves. The
:class:`~.engine.ProcedureEngine` with its runner threads lives in the
station that owns the procedure's IMU (:mod:`imulab.app.station`). An API
server's :class:`RelayEngine`:

* ``notify(proc, place)`` after an operator's action commits: tells the
  stations (``imulab_station`` channel, ``{"op": "procedure", "id", "place"}``);
  the owner updates its runner (and places a simulated unit). A lost message
  costs at most the station's reconciliation period (it compares its runners
  with the rows every :data:`imulab.app.station.RECONCILE_S`);
* ``release(proc)``: asks the station to stop the procedure's rate table (a
  thermal run's chamber: to its end temperature);
* ``live(id)``: the last live hint (detection, seconds captured) the station
  published on ``imulab_progress``;
* ``await_change``: the long poll of ``GET /api/procedures/{id}?known=&wait_s=``,
  woken by the (state, step, attempt) keys every process publishes after a
  commit;
* ``lock(id)``: a lock in this process only; across processes the row lock
  (``SELECT ... FOR UPDATE``) and the key check of every transition serialise.
"""

from __future__ import annotations

import logging
import threading

from starlette.concurrency import run_in_threadpool

from ..wakeup import Wakeup
from . import detect, repository
from .engine import ProcedureEngine

log = logging.getLogger("imulab.procedures.relay")


class RelayEngine:
    """``app.state.procedures`` of an API server in relay mode (module docstring)."""

    def __init__(self, app, factory, bus, limits: detect.Limits = detect.LIMITS):
        self.app = app
        self.factory = factory
        self.bus = bus
        self.limits = limits
        self._mu = threading.Lock()
        self._locks: dict[int, threading.RLock] = {}
        self._keys: dict[int, tuple] = {}
        self._live: dict[int, dict] = {}
        self._changed = Wakeup()  # threads notify, the long polls await (no thread held)
        self.closed = False
        self._unsub = bus.subscribe("imulab_progress", self._on_progress)

    @property
    def devices(self):
        return getattr(self.app.state, "devices", None)

    def lock(self, procedure_id: int) -> threading.RLock:
        with self._mu:
            lk = self._locks.get(procedure_id)
            if lk is None:
                lk = self._locks[procedure_id] = threading.RLock()
            return lk

    # ------------------------------------------------------------ messages
    def _on_progress(self, msg: dict) -> None:
        t = msg.get("type")
        if t == "key":
            with self._changed:
                self._keys[int(msg["id"])] = tuple(msg["key"])
                self._changed.notify_all()
        elif t == "live":
            with self._mu:
                self._live[int(msg["id"])] = msg.get("live")

    def notify(self, proc, place: bool = False) -> None:
        key = (proc.state, proc.step_index, proc.attempt)
        with self._changed:
            self._keys[proc.id] = key
            self._changed.notify_all()
        self.bus.publish("imulab_progress", {"type": "key", "id": proc.id, "key": list(key)})
        if not self.bus.publish("imulab_station", {"op": "procedure", "id": proc.id, "place": bool(place)}):
            log.warning("procedure %s: the station was not told (channel down); it finds the change when it "
                        "next compares with the database", proc.id)

    def release(self, proc) -> None:
        if proc.table_device or getattr(proc, "chamber_device", None):
            self.bus.publish("imulab_station", {"op": "release", "id": proc.id})

    def place(self, phase) -> bool:
        return False  # the station places

    # ------------------------------------------------------------ reading
    def _follow(self, procedure_id: int) -> bool:
        """Start following a procedure's key from its row (a short read); False when there is no such row."""
        with self.factory() as s:
            proc = repository.get(s, procedure_id)
            if proc is None:
                return False
            current = (proc.state, proc.step_index, proc.attempt)
        with self._changed:
            self._keys.setdefault(procedure_id, current)
        return True

    async def await_change(self, procedure_id: int, known: tuple, timeout: float) -> bool:
        """True once the procedure's (state, step, attempt) differs from ``known``, else False after ``timeout``
        s; awaited on the event loop (the first read of a procedure not yet followed on a worker thread)."""
        with self._changed:
            followed = procedure_id in self._keys
        if not followed and not await run_in_threadpool(self._follow, procedure_id):
            return True
        return await self._changed.wait_for_async(lambda: self._keys.get(procedure_id) != known or self.closed,
                                                  timeout)

    def live(self, procedure_id: int) -> dict | None:
        with self._mu:
            live = self._live.get(procedure_id)
        return dict(live) if live else None

    truth = ProcedureEngine.truth  # reads self.devices only (here: the stations' rows)
    truth_of = ProcedureEngine.truth_of

    # ------------------------------------------------------------ lifecycle
    def startup(self) -> int:
        return 0  # the stations resume their procedures

    def shutdown(self) -> None:
        with self._changed:
            self.closed = True
            self._changed.notify_all()
        self._unsub()

"""The engine: one runner thread per active procedure, fed by the IMU's live samples.

``app.state.procedures`` is a :class:`ProcedureEngine`. The database row is the
truth (service.py commits every transition); the engine holds only what is
live: for each active procedure a :class:`Runner` that subscribes to the IMU
(:meth:`imulab.devices.manager.DeviceManager.subscribe_queue`, unbounded, so a
capture never drops a sample), places a simulated unit when a step asks for it,
watches the last ``settle_s`` of data while positioning
(:func:`.detect.status`), collects exactly the step's samples while capturing,
and hands them to the service (``positioned`` / ``captured``), which commits.

Locking: one re-entrant lock per procedure serialises the operator's actions
(request threads) and the runner's transitions; a transition also checks that
(state, step, attempt) is still the one the runner saw, so an abort or retake
that wins the race is never overwritten. A runner never holds its own lock
while calling the service.

After a restart, :meth:`ProcedureEngine.startup` resumes every active
procedure (service.resume_on_start). A runner waits (and says so in ``live``)
while its IMU is missing, streams at another rate, or is a different unit
(serial) from the one the procedure began with.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..wakeup import Wakeup
from . import detect, repository, service, thermal_runner
from .models import ACTIVE_STATES
from .slot_runner import SlotFeed, SlotRunner, StepPhase, slot_phases

log = logging.getLogger("imulab.procedures")

#: Blocks that arrived this soon after a simulated placement may hold samples
#: from before it (a block spans ~25 ms, the GX3-25's onboard window 15 ms).
PLACE_SKIP_S = 0.06


@dataclass(frozen=True)
class Phase(StepPhase):
    """What a runner needs to know about its procedure's current state."""

    version: int
    kind: str
    table: str | None


class Runner(SlotRunner):
    """The live side of one six-face or rate-table procedure (a daemon thread): every slot at once."""

    def _prepare(self, phase: Phase) -> bool:
        if not self._placed:
            self._place(phase)
        return True

    def _entered(self, phase: Phase):
        self._placed = not phase.place
        self._set_live(captured_s=0.0 if phase.state == "capturing" else None, phase=phase.state)

    def _place(self, phase: Phase):
        """Let the simulated fixture / the table driver put the units where the step asks."""
        self._placed = True
        if phase.state != "positioning":
            return
        try:
            did = self.engine.place(phase)
        except Exception as e:
            log.warning("procedure %s: placing failed: %s", self.pid, e)
            self._set_live(device=f"Could not set the {'fixture' if phase.kind == 'six-face' else 'table'}: "
                                  f"{getattr(e, 'message', e)}")
            return
        if did:
            for f in self._feeds.values():
                f.skip_until = time.time() + PLACE_SKIP_S
                f.win_a, f.win_g = np.empty((0, 3)), np.empty((0, 3))

    def _on_block(self, phase: Phase, feed: SlotFeed, block):
        if feed.skip_until and block.host_time and block.host_time < feed.skip_until:
            return
        feed.blocks += 1
        capturing = {sl.index for sl in phase.capturing}
        if phase.state == "capturing":
            if feed.index in capturing:
                self._capture(phase, feed, block)
            return
        a, g = feed.window(block, phase.settle_n)
        if phase.state == "positioning" and feed.index in capturing:
            st = detect.status(phase.kind, phase.step, a, g, self.engine.limits)
            full = a.shape[0] >= phase.settle_n
            det = st.to_dict()
            if st.ok and not full:
                det["ok"] = False
                det["message"] = (f"{st.message.rstrip('.')}: checking for {phase.settle_s:g} s "
                                  f"({a.shape[0] / phase.rate_hz:.1f} s so far).")
            feed.ok = bool(st.ok and full)
            self._slot_live(feed, detection=det)
            if all(self._feeds[i].ok for i in capturing):
                service.positioned(self.engine.factory, self.engine, self.pid, phase.key, det)
                # The service's notify() sets the next phase; the loop picks it up.
        elif feed.blocks % 4 == 1 and a.shape[0] >= 3:  # hints only (awaiting the operator, reviewing)
            self._slot_live(feed, detection=detect.status(phase.kind, phase.step, a, g, self.engine.limits).to_dict())

    def _capture(self, phase: Phase, feed: SlotFeed, block):
        feed.take(block, phase.capture_n)
        # Live hints during the capture (seconds so far; the last settle window: did it move?),
        # every 4th block: N slots' blocks all pass through this one thread.
        if feed.blocks % 4 == 1 or feed.cap_n >= phase.capture_n:
            tail = np.vstack(feed.cap)[-phase.settle_n:]
            self._slot_live(feed, captured_s=feed.cap_n / phase.rate_hz,
                            detection=detect.status(phase.kind, phase.step, tail[:, 1:4], tail[:, 4:7],
                                                    self.engine.limits).to_dict())
        feeds = [self._feeds[sl.index] for sl in phase.capturing]
        if any(f.cap_n < phase.capture_n for f in feeds):
            return
        taken = {f.index: f.taken() for f in feeds}
        try:
            service.captured(self.engine.factory, self.engine, self.pid, phase.key, taken)
        except Exception as e:  # e.g. the database went away: capture this step again
            log.exception("procedure %s: storing the capture failed", self.pid)
            self._set_live(device=f"The capture could not be stored ({type(e).__name__}); capturing it again.")


class ProcedureEngine:
    """Live side of every active procedure (``app.state.procedures``)."""

    def __init__(self, app, factory, limits: detect.Limits = detect.LIMITS):
        self.app = app
        self.factory = factory
        self.limits = limits
        self._mu = threading.Lock()
        self._locks: dict[int, threading.RLock] = {}
        self._runners: dict[int, Runner] = {}
        self._versions = itertools.count(1)
        #: (state, step_index, attempt) of each procedure as last committed, for long polls.
        self._keys: dict[int, tuple] = {}
        self._changed = Wakeup()  # threads notify, the long polls await (no thread held)
        self.closed = False
        #: Hooks of a station (app/station.py): ``on_key(id, key)`` after every committed change this
        #: engine learns of, ``on_live(id, live)`` on every live update of a runner. None in one process.
        self.on_key = None
        self.on_live = None

    @property
    def devices(self):
        return getattr(self.app.state, "devices", None)

    def lock(self, procedure_id: int) -> threading.RLock:
        with self._mu:
            lk = self._locks.get(procedure_id)
            if lk is None:
                lk = self._locks[procedure_id] = threading.RLock()
            return lk

    # ------------------------------------------------------------ state changes (called by the service)
    def phase(self, proc, place: bool = False) -> Phase:
        return Phase(version=next(self._versions), state=proc.state, kind=proc.kind, step_index=proc.step_index,
                     attempt=proc.attempt, step=dict(proc.plan[proc.step_index]), settle_s=proc.settle_s,
                     rate_hz=proc.rate_hz, slots=slot_phases(proc), table=proc.table_device,
                     simulated=proc.simulated, place=place)

    def notify(self, proc, place: bool = False) -> None:
        """The procedure's row changed (committed): update or start / stop its runner."""
        with self._changed:
            self._keys[proc.id] = (proc.state, proc.step_index, proc.attempt)
            self._changed.notify_all()
        if self.on_key is not None:
            self.on_key(proc.id, (proc.state, proc.step_index, proc.attempt))
        if proc.state not in ACTIVE_STATES:
            with self._mu:
                runner = self._runners.pop(proc.id, None)
            if runner is not None:
                runner.stop(timeout=0 if threading.current_thread() is runner.thread else 2.0)
            return
        if proc.kind == "thermal":  # its own live side: chamber, soak, temperatures (thermal_runner.py)
            ph, make = thermal_runner.thermal_phase(self, proc, place), thermal_runner.ThermalRunner
        else:
            ph, make = self.phase(proc, place), Runner
        with self._mu:
            if self.closed:
                return
            runner = self._runners.get(proc.id)
            if runner is None or not runner.thread.is_alive():
                runner = self._runners[proc.id] = make(self, proc.id, ph).start()
                return
        runner.set_phase(ph)

    def release(self, proc) -> None:
        """A procedure ended: stop its rate table (if it has a driver); a chamber goes to the end temperature."""
        if proc.kind == "thermal":
            thermal_runner.release(self, proc)
        if proc.table_device and self.devices is not None:
            try:
                self.devices.rate_table(proc.table_device).stop()
            except Exception as e:  # the end of a procedure must not fail on a table that went away
                log.warning("procedure %s: stopping table %s failed: %s", proc.id, proc.table_device, e)

    def place(self, phase: Phase) -> bool:
        """Put the units where the step asks, if something can (True); False when the operator does it."""
        dm = self.devices
        if dm is None:
            return False
        if phase.kind == "six-face":
            return self.turn(phase, phase.step["face"])
        if not phase.table:
            return False
        table = dm.rate_table(phase.table)
        c = phase.step["case"]
        if hasattr(table, "set_case"):
            table.set_case(c["roll_deg"], c["pitch_deg"], c["rpm"], c["direction"])
        else:
            table.set_tilt(c["roll_deg"], c["pitch_deg"])
            table.set_rate(c["rpm"], c["direction"])
        return True

    def turn(self, phase, face: str) -> bool:
        """A simulated fixture turns every slot's unit ``face`` up (one fixture holds them all); False without."""
        if not phase.simulated or self.devices is None:
            return False
        fixtures = []
        for sl in phase.slots:
            f = self.devices.fixture(sl.imu)
            if f is not None and all(f is not g for g in fixtures):
                fixtures.append(f)
        for f in fixtures:
            f.set_face(face)
        return bool(fixtures)

    # ------------------------------------------------------------ reading
    async def await_change(self, procedure_id: int, known: tuple, timeout: float) -> bool:
        """True once the procedure's (state, step, attempt) differs from ``known``, else False after ``timeout``
        s; awaited on the event loop, no thread held (:class:`imulab.app.wakeup.Wakeup`)."""
        with self._changed:
            if procedure_id not in self._keys:
                return True  # not followed here (finished long ago, or another server): answer at once
        return await self._changed.wait_for_async(lambda: self._keys.get(procedure_id) != known or self.closed,
                                                  timeout)

    def runner_key(self, procedure_id: int) -> tuple | None:
        """(state, step, attempt) the procedure's runner works on; None without a running runner."""
        with self._mu:
            runner = self._runners.get(procedure_id)
        return runner.key if runner is not None and runner.thread.is_alive() else None

    def runner_ids(self) -> list[int]:
        with self._mu:
            return list(self._runners)

    def live(self, procedure_id: int) -> dict | None:
        with self._mu:
            runner = self._runners.get(procedure_id)
        return runner.live() if runner is not None else None

    def truth(self, proc) -> dict | None:
        """The simulator's true parameters of the procedure's (slot 0's) unit."""
        return self.truth_of(proc.imu_device, proc.imu_serial)

    def truth_of(self, imu: str, imu_serial: str | None) -> dict | None:
        """The simulator's true parameters of the unit on ``imu`` (None if not the same simulated unit)."""
        dm = self.devices
        if dm is None:
            return None
        try:
            d = dm.get(imu)
        except KeyError:
            return None
        if not d.get("simulated") or (imu_serial and d.get("serial") != imu_serial):
            return None
        return d.get("truth")

    # ------------------------------------------------------------ lifecycle
    def startup(self) -> int:
        """Resume every active procedure (after a server start). Returns how many."""
        with self.factory() as s:
            ids = repository.active_ids(s)
        for pid in ids:
            try:
                service.resume_on_start(self.factory, self, pid)
            except Exception:
                log.exception("resuming procedure %s failed", pid)
        if ids:
            log.info("resumed %d procedure(s): %s", len(ids), ", ".join(map(str, ids)))
        return len(ids)

    def shutdown(self) -> None:
        with self._changed:
            self.closed = True
            self._changed.notify_all()
        with self._mu:
            self.closed = True
            runners = list(self._runners.values())
            self._runners.clear()
        for r in runners:
            r.stop()

"""What the runners of every kind share: one feed per slot, every slot's IMU read at once.

A procedure's runner (:mod:`.engine` for six-face and rate-table,
:mod:`.thermal_runner` for thermal) subscribes to each active slot's IMU
with a callback that tags the blocks with the slot and puts them on one
unbounded queue: the N reader threads (one per serial port) run
concurrently and no block is dropped; the runner's thread takes them in
arrival order and keeps, per slot, the settle window and the capture being
taken (:class:`SlotFeed`). The live hint holds every slot's
(``live["slots"]``) and slot 0's as the procedure's own.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np
from sqlalchemy.orm import object_session

from . import slots
from .runner_control import RunnerControl

log = logging.getLogger("imulab.procedures")

#: No block for this long while the device says streaming: tell the operator.
STALL_S = 2.0


@dataclass(frozen=True)
class SlotPhase:
    """One slot as its runner sees it: the IMU, the unit it began with, whether this step captures it."""

    index: int
    imu: str
    imu_serial: str | None
    capture: bool


@dataclass(frozen=True)
class StepPhase:
    """What every runner needs to know about its procedure's current step (the base of
    :class:`.engine.Phase` and :class:`.thermal_runner.ThermalPhase`, which add their kind's fields)."""

    state: str
    step_index: int
    attempt: int
    step: dict
    settle_s: float
    rate_hz: float
    slots: tuple[SlotPhase, ...]
    simulated: bool
    place: bool

    @property
    def key(self) -> tuple:
        return (self.state, self.step_index, self.attempt)

    @property
    def capture_n(self) -> int:
        return max(1, int(math.ceil(self.step["capture_s"] * self.rate_hz - 1e-9)))

    @property
    def settle_n(self) -> int:
        return max(3, int(math.ceil(self.settle_s * self.rate_hz - 1e-9)))

    @property
    def capturing(self) -> list[SlotPhase]:
        return [sl for sl in self.slots if sl.capture]


def slot_phases(proc) -> tuple[SlotPhase, ...]:
    """The active slots of ``proc`` (read in its own session) and whether the current step captures each."""
    session = object_session(proc)
    rows = slots.of(session, proc)
    want = set(slots.capturing(session, proc, rows))
    return tuple(SlotPhase(r.slot_index, r.imu_device, r.imu_serial, r.slot_index in want)
                 for r in slots.active(rows))


def imu_problem(dm, imu: str, imu_serial: str | None, rate_hz: float, what: str = "procedure") -> str | None:
    """Why a runner cannot read ``imu`` now (in words), or None."""
    if dm is None:
        return "the device manager is not running"
    try:
        d = dm.get(imu)
    except KeyError:
        return f"The IMU {imu} is not connected. Connect it; the {what} waits."
    if imu_serial and d.get("serial") and d["serial"] != imu_serial:
        return (f"{imu} is now unit {d['serial']}, but this {what} began with unit {imu_serial}. Connect that unit "
                "(or abort).")
    rate = d.get("rate_hz")
    if rate and abs(float(rate) - rate_hz) > 1e-6 * rate_hz:
        return f"{imu} samples at {float(rate):g} Hz; this {what} needs {rate_hz:g} Hz. Set the rate back."
    return None


class SlotFeed:
    """One slot's live data in a runner: its subscription, the settle window, the capture being taken."""

    def __init__(self, index: int):
        self.index = index
        self.sub = None
        self.last_block = time.monotonic()
        self.live: dict = {"index": index, "detection": None, "device": None, "captured_s": None}
        self.reset()

    def reset(self):
        self.win_a = np.empty((0, 3))
        self.win_g = np.empty((0, 3))
        self.cap: list[np.ndarray] = []
        self.cap_mono: list[np.ndarray] = []
        self.cap_n = 0
        self.missing = 0
        self.started_at = None
        self.t0 = None
        self.skip_until = 0.0
        self.blocks = 0
        self.ok = False

    def window(self, block, n: int):
        self.win_a = np.vstack([self.win_a, block.accel])[-n:]
        self.win_g = np.vstack([self.win_g, block.gyro])[-n:]
        return self.win_a, self.win_g

    def take(self, block, need: int, with_mono: bool = False) -> None:
        """Add the block's samples (t from the capture's first sample) up to ``need`` in all."""
        if self.started_at is None:
            self.started_at = datetime.now(timezone.utc)
            self.t0 = float(block.t[0])
            # Records lost before this block's first sample fell before the capture.
            self.missing += sum(gp.missing for gp in block.gaps if gp.index > 0)
        else:
            self.missing += block.missing
        rows = np.column_stack([block.t - self.t0, block.accel, block.gyro])[:max(need - self.cap_n, 0)]
        self.cap.append(rows)
        if with_mono:
            # Each sample's arrival on the monotonic clock of the temperature readings:
            # the block's arrival, less the device time to its last sample.
            mono_end = (block.host_time or time.time()) - (time.time() - time.monotonic())
            self.cap_mono.append((mono_end - (block.t[-1] - block.t))[:rows.shape[0]])
        self.cap_n += rows.shape[0]

    def taken(self) -> tuple[np.ndarray, int, datetime]:
        """(samples, missing, started_at) of the finished capture; the buffers are emptied."""
        out = (np.vstack(self.cap), int(self.missing), self.started_at)
        self.cap, self.cap_n, self.missing, self.started_at = [], 0, 0, None
        return out

    def close(self):
        if self.sub is not None:
            self.sub.close()
            self.sub = None


class SlotRunner(RunnerControl):
    """What the runners of every kind share: one :class:`SlotFeed` per slot, fed through one queue.

    Each slot's IMU is subscribed with a callback that tags its blocks with the
    slot (the reader threads of N IMUs run concurrently; the queue is
    unbounded, so no block is lost); the thread takes them in arrival order.

    The thread's outline is here once (:meth:`_run`); a kind fills in its
    middle: :meth:`_reset_feed` and :meth:`_entered` (a new phase), :meth:`_prepare` (before each
    block: place the units, drive the chamber), :meth:`_on_block` and
    :meth:`_finish` (when the thread ends).
    """

    what = "procedure"
    #: How long the thread waits for the next block before it runs :meth:`_prepare` again (s).
    block_wait_s = 0.25

    def __init__(self, engine, procedure_id: int, phase):
        super().__init__(engine, procedure_id, phase)
        self._queue: queue.Queue = queue.Queue()
        self._feeds: dict[int, SlotFeed] = {}

    # ------------------------------------------------------------ thread
    def _run(self):
        phase = None
        try:
            while not self._stop.is_set():
                with self._plock:
                    fresh, self._fresh = self._fresh, False
                    prev, phase = phase, self._phase
                if fresh:
                    self._enter(phase, prev)
                if not self._subscribe_missing(phase):
                    self._stop.wait(1.0)
                    continue
                if not self._prepare(phase):
                    continue
                got = self._next_block(phase, self.block_wait_s)
                if got is None:
                    continue
                try:
                    self._on_block(phase, *got)
                except Exception:  # a bug here must not kill the procedure's live side
                    log.exception("procedure %s: processing a block failed", self.pid)
                    self._slot_live(got[0], device="internal error while reading the IMU's data (see the server "
                                                   "log)")
                    self._stop.wait(0.5)
        finally:
            self._close_feeds()
            self._finish()

    def _enter(self, phase, prev) -> None:
        """A new phase: every feed starts afresh (unless only a slot was dropped)."""
        self._sync_feeds(phase)
        if prev is not None and prev.key == phase.key and not phase.place:
            return  # a slot dropped: the others go on where they are
        for f in self._feeds.values():
            f.reset()
            f.live["captured_s"] = 0.0 if phase.state == "capturing" else None
            self._reset_feed(f, phase)
        self._entered(phase)

    def _reset_feed(self, feed: SlotFeed, phase) -> None:
        """A kind's own per-slot state, afresh for a new phase."""

    def _entered(self, phase) -> None:  # pragma: no cover - every kind has its own
        raise NotImplementedError

    def _prepare(self, phase) -> bool:
        """Work before the next block (True: go on to read it; False: start the loop again)."""
        return True

    def _on_block(self, phase, feed: SlotFeed, block) -> None:  # pragma: no cover - every kind has its own
        raise NotImplementedError

    def _finish(self) -> None:
        """The thread ends (after the feeds closed)."""

    def _set_live(self, **kw):
        with self._plock:
            self._live.update(kw)
            self._live["slots"] = [dict(f.live) for f in self._feeds.values()]
            self._live["updated_at"] = datetime.now(timezone.utc).isoformat()
            live = self._publishable() if self.engine.on_live is not None else None
        if live is not None:  # a station publishes it (app/station.py)
            self.engine.on_live(self.pid, live)

    def _publishable(self) -> dict:
        return dict(self._live)

    def _slot_live(self, feed: SlotFeed, **kw):
        """Update one slot's hint; slot 0's (or the only one's) is also the procedure's own."""
        feed.live.update(kw)
        top = {}
        first = next(iter(self._feeds.values()), None)
        if feed is first:
            top = {k: v for k, v in kw.items() if k in ("detection", "captured_s")}
        if "device" in kw:
            problems = [(f"slot {f.index}: " if len(self._feeds) > 1 else "") + f.live["device"]
                        for f in self._feeds.values() if f.live.get("device")]
            top["device"] = " ".join(problems) or None
        self._set_live(**top)

    @property
    def key(self) -> tuple:
        with self._plock:
            return self._phase.key

    def _sync_feeds(self, phase) -> None:
        """One feed per active slot of ``phase`` (a dropped slot's feed closes)."""
        want = {sl.index for sl in phase.slots}
        for i in [i for i in self._feeds if i not in want]:
            self._feeds.pop(i).close()
        for sl in phase.slots:
            if sl.index not in self._feeds:
                self._feeds[sl.index] = SlotFeed(sl.index)

    def _subscribe_missing(self, phase) -> bool:
        """Subscribe every slot that has no subscription; True when all have one."""
        dm = self.engine.devices
        ok = True
        for sl in phase.slots:
            feed = self._feeds[sl.index]
            if feed.sub is not None:
                continue
            problem = imu_problem(dm, sl.imu, sl.imu_serial, phase.rate_hz, self.what) or self._other_problem(phase)
            if problem is None:
                try:
                    feed.sub = dm.subscribe(sl.imu, lambda b, i=sl.index: self._queue.put((i, b)))
                except KeyError as e:
                    problem = str(e)
            if problem is not None:
                ok = False
                self._slot_live(feed, device=problem, detection=None)
            else:
                feed.last_block = time.monotonic()
                self._slot_live(feed, device=None)
        return ok

    def _other_problem(self, phase) -> str | None:
        return None

    def _check_stalls(self, phase) -> None:
        now = time.monotonic()
        for sl in phase.slots:
            feed = self._feeds[sl.index]
            idle = now - feed.last_block
            if feed.sub is None or idle <= STALL_S:
                continue
            problem = self._stalled(sl, idle)
            self._slot_live(feed, device=problem)
            if problem and "not connected" in problem:
                feed.close()

    def _stalled(self, sl: SlotPhase, idle: float) -> str:
        try:
            d = self.engine.devices.get(sl.imu)
        except (KeyError, AttributeError):
            return f"The IMU {sl.imu} is not connected. Connect it; the {self.what} waits."
        return (f"No data from {sl.imu} for {idle:.0f} s ({d.get('status')}: {d.get('message') or 'no message'}). "
                f"Check the cable; the {self.what} waits.")

    def _next_block(self, phase, timeout: float):
        """(feed, block) of the next block of an active slot, or None after ``timeout`` s."""
        try:
            i, block = self._queue.get(timeout=timeout)
        except queue.Empty:
            self._check_stalls(phase)
            return None
        feed = self._feeds.get(i)
        if feed is None or feed.sub is None:
            return None  # a dropped slot's last blocks
        feed.last_block = time.monotonic()
        if feed.live.get("device"):
            self._slot_live(feed, device=None)
        return feed, block

    def _close_feeds(self):
        for f in self._feeds.values():
            f.close()

"""The recording threads: a device's sample blocks -> committed chunks, about once a second.

One :class:`RecordingWorker` per active recording, owned by the app's
:class:`Recorder`. A worker takes its IMU's :class:`~imulab.devices.gx3.SampleBlock` s
from an unbounded queue subscription (the device's reader thread never waits
for the database) and every ``chunk_s`` seconds (on a grid shared by all
workers) writes what it holds as one chunk with the recording's counters, in
one transaction with the other recordings' chunks due at the same tick
(:class:`_GroupCommit`; alone if that transaction fails). A commit that fails
(database briefly unavailable) keeps the samples in memory and is retried at
the next flush.

Ending:

* the requested number of samples is reached -> "complete";
* ``stop()`` (the stop endpoint) -> "complete", end_reason says who stopped it;
* the device reports "disconnected", "error" or "stopped" -> "interrupted"; the
  blocks it delivered before are written first, blocks of the reconnected
  stream are not, so the recording is one contiguous record. The reader thread
  puts its blocks in the queue before it reports the loss, so the status
  listener marks the place with a sentinel in the same queue;
* the server stops -> "interrupted" (a server killed without a chance to stop
  leaves "recording"; :meth:`Recorder.recover` marks it at the next start).
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from ..db import utcnow
from . import repository

log = logging.getLogger("imulab.recordings")

#: Device statuses that end a recording (see devices.manager.STATUSES).
LOST_STATUSES = ("disconnected", "error", "stopped")
#: Seconds of failing commits after which a recording gives up (interrupted).
DB_GIVE_UP_S = 30.0
#: Queue marker: every block before it arrived before the device was lost.
_LOST = object()


class RecordingWorker:
    """Records one IMU into one recording row; see the module docstring."""

    def __init__(self, owner: "Recorder", recording_id: int, device_id: str, target_samples: int):
        self.owner = owner
        self.recording_id = recording_id
        self.device_id = device_id
        self.target = int(target_samples)
        self.taken = 0  # samples accepted (committed + buffered)
        self.committed = 0
        self.n_chunks = 0
        self.t0: float | None = None
        self._pending: list[np.ndarray] = []
        self._pending_missing = 0
        self._pending_gaps = 0
        self._pending_discarded = 0
        self._lost: tuple[str, str] | None = None
        self._lost_seen = False  # the sentinel was taken from the queue
        self._stop: tuple[str, str] | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()  # a stop or a loss: flush now
        self.done = threading.Event()
        self.final_status: str | None = None
        dm = owner.devices
        self.stream = dm.stream(device_id)
        # Subscribe before the thread starts: no block between the request and the thread is lost.
        self.sub = dm.subscribe_queue(device_id)
        self.status_sub = dm.add_status_listener(self._on_status)
        self._thread = threading.Thread(target=self._run, name=f"recording-{recording_id}", daemon=True)

    # ------------------------------------------------------------ control
    def start(self) -> "RecordingWorker":
        self._thread.start()
        return self

    def stop(self, reason: str, status: str = "complete", timeout: float = 10.0) -> bool:
        """Ask the worker to write what it holds and finish; True once it has."""
        with self._lock:
            if self._stop is None:
                self._stop = (status, reason)
        self._wake.set()
        return self.done.wait(timeout)

    @property
    def buffered(self) -> int:
        return self.taken - self.committed

    def _on_status(self, device_id: str, status: str, message: str):
        # Runs in the device's reader thread, after it emitted every block it read.
        if device_id != self.device_id or status not in LOST_STATUSES:
            return
        with self._lock:
            if self._lost is None:
                self._lost = (status, message)
                self.sub.queue.put(_LOST)
        self._wake.set()

    # ------------------------------------------------------------ thread
    def _accept(self, block) -> None:
        if block is _LOST:
            self._lost_seen = True
            return
        if self._lost_seen:
            return  # the stream after a reconnect: not part of this record
        room = self.target - self.taken
        if room <= 0 or not len(block):
            return
        s = block.samples()
        n = min(len(s), room)
        s = s[:n].copy()
        if self.t0 is None:
            self.t0 = float(s[0, 0])
            first = True
        else:
            first = False
        s[:, 0] -= self.t0
        # A gap before the first accepted sample happened before the recording began.
        gaps = [g for g in block.gaps if g.index < n and not (first and g.index == 0)]
        restarts = [i for i in block.restarts if i < n and not (first and i == 0)]
        self._pending.append(s)
        self._pending_missing += sum(g.missing for g in gaps)
        self._pending_gaps += len(gaps) + len(restarts)
        self._pending_discarded += int(block.discarded_bytes)
        self.taken += n

    def _drain(self, q) -> None:
        """Accept every block queued so far (up to the loss marker: what follows it is not this record's)."""
        while not self._lost_seen:
            try:
                self._accept(q.get_nowait())
            except queue.Empty:
                return

    def _chunk(self) -> dict | None:
        """The pending samples as one chunk for :func:`repository.add_chunks` (None: nothing pending)."""
        if not self._pending:
            return None
        return dict(recording_id=self.recording_id, seq=self.n_chunks, samples=np.concatenate(self._pending),
                    missing=self._pending_missing, gaps=self._pending_gaps, discarded_bytes=self._pending_discarded,
                    t0=self.t0)

    def _write(self, session: Session, final: tuple[str, str] | None) -> None:
        """The pending chunk (and the ending) into the caller's transaction; nothing is kept as done yet."""
        chunk = self._chunk()
        repository.add_chunks(session, [chunk] if chunk else [])
        if final is not None:
            repository.finish(session, self.recording_id, final[0], final[1])

    def _committed(self) -> None:
        """The transaction holding :meth:`_write` committed: the pending samples are the database's now."""
        if self._pending:
            self.n_chunks += 1
        self.committed = self.taken
        self._pending.clear()
        self._pending_missing = self._pending_gaps = self._pending_discarded = 0

    def _commit_alone(self, final=None) -> bool:
        """This recording's pending chunk in a transaction of its own; False (samples kept) if it failed."""
        try:
            with self.owner.factory() as s:
                self._write(s, final)
                s.commit()
            self._committed()
            return True
        except Exception:
            log.exception("recording %s: committing a chunk failed; keeping %d samples to retry",
                          self.recording_id, self.buffered)
            return False

    def _try_flush(self, final=None) -> bool:
        # With the other recordings' chunks due at the same tick, in one transaction (_GroupCommit).
        return self.owner.group.commit(self, final)

    def _run(self) -> None:
        q = self.sub.queue
        chunk_s = self.owner.chunk_s
        next_flush = self.owner.next_tick(time.monotonic())
        failing_since: float | None = None
        final = None
        try:
            while True:
                if final is None:
                    # Wake for the flush, a stop or a loss, not for every block (32 units: 3200 blocks/s).
                    self._wake.wait(max(0.0, next_flush - time.monotonic()))
                    self._wake.clear()
                    self._drain(q)
                else:  # the last flush failed: retry it, take nothing more
                    time.sleep(min(1.0, chunk_s))
                if final is None:
                    with self._lock:
                        stop, lost = self._stop, self._lost
                    if self.taken >= self.target:
                        final = ("complete", f"recorded the requested {self.target} samples")
                    elif stop is not None or lost is not None:
                        # Blocks queued before the stop / the loss arrived before it: keep them.
                        end = time.monotonic() + 2.0
                        while self.taken < self.target and not self._lost_seen:
                            try:
                                if stop is not None:
                                    self._accept(q.get_nowait())
                                else:
                                    self._accept(q.get(timeout=max(0.0, end - time.monotonic())))
                            except queue.Empty:
                                break
                        if stop is not None:
                            final = stop
                        else:
                            final = ("interrupted", f"the device {self.device_id} went {lost[0]} ({lost[1]}); "
                                                    f"the {self.taken} samples received before are kept")
                now = time.monotonic()
                if now < next_flush and final is None:
                    continue
                next_flush = self.owner.next_tick(now)
                if self._try_flush(final):
                    failing_since = None
                    if final is not None:
                        self.final_status = final[0]
                        return
                else:
                    failing_since = failing_since or now
                    if now - failing_since > DB_GIVE_UP_S:
                        log.error("recording %s: giving up after %.0f s of failing commits", self.recording_id,
                                  now - failing_since)
                        self._pending.clear()
                        self._try_flush(("interrupted", "the database refused the recording's chunks for "
                                                        f"{DB_GIVE_UP_S:.0f} s; the chunks committed before are kept"))
                        self.final_status = "interrupted"
                        return
        finally:
            self.sub.close()
            self.status_sub.close()
            self.owner._forget(self)
            self.done.set()


class _GroupCommit:
    """The recordings' chunks due at one tick, written in one transaction.

    32 recordings committing a chunk each second were 32 transactions a second
    (a fifth of the server's CPU at 32 units, and 32 SQLite fsyncs). The workers
    flush on a shared grid (:meth:`Recorder.next_tick`); the first to ask becomes
    the leader, waits up to ``window`` s for the others due at the same tick,
    and writes them all in one transaction. If that transaction fails (one
    recording's row gone, the database down), each recording is committed alone,
    so one recording's fault does not hold back the others' samples, and a
    failing one keeps its samples to retry as before.
    """

    def __init__(self, recorder: "Recorder", window: float):
        self.recorder = recorder
        self.window = window
        self._cv = threading.Condition()
        self._batch: list[list] = []  # [worker, final, ok, done event]

    def commit(self, worker: RecordingWorker, final) -> bool:
        """Commit ``worker``'s pending chunk (and ending) with the others due; True once committed."""
        req = [worker, final, False, threading.Event()]
        with self._cv:
            self._batch.append(req)
            leader = len(self._batch) == 1
            self._cv.notify_all()
            if leader:
                batch = self._gather()
        if leader:
            self._write(batch)
        req[3].wait()
        return req[2]

    def _gather(self) -> list[list]:
        # Called with the condition held: wait for every active recording, at most the window.
        end = time.monotonic() + self.window
        while len(self._batch) < self.recorder.active() and (left := end - time.monotonic()) > 0:
            self._cv.wait(left)
        batch, self._batch = self._batch, []
        return batch

    def _write(self, batch: list[list]) -> None:
        together = False
        try:
            if len(batch) > 1:
                with self.recorder.factory() as s:
                    repository.add_chunks(s, [c for w, _, _, _ in batch if (c := w._chunk()) is not None])
                    for w, final, _, _ in batch:
                        if final is not None:
                            repository.finish(s, w.recording_id, final[0], final[1])
                    s.commit()
                together = True
        except Exception:
            log.warning("committing %d recordings' chunks together failed; committing each alone", len(batch),
                        exc_info=True)
        for req in batch:
            try:
                if together:
                    req[0]._committed()
                    req[2] = True
                else:
                    req[2] = req[0]._commit_alone(req[1])
            finally:
                req[3].set()


class Recorder:
    """The app's active recordings (``app.state.recorder``).

    Parameters
    ----------
    factory : sessionmaker
        Sessions for the workers (each flush uses its own short session).
    devices : DeviceManager
    chunk_s : float
        Seconds between committed chunks (what a crash can lose at most).
    """

    def __init__(self, factory: sessionmaker, devices, *, chunk_s: float = 1.0):
        self.factory = factory
        self.devices = devices
        self.chunk_s = float(chunk_s)
        self._lock = threading.Lock()
        self._workers: dict[int, RecordingWorker] = {}
        # The leader waits for the others a small part of a chunk (their drains take a few ms).
        self.group = _GroupCommit(self, window=min(0.05, self.chunk_s / 4))

    def next_tick(self, now: float) -> float:
        """The next flush time on the shared grid of ``chunk_s`` (monotonic s), after ``now``."""
        return (now // self.chunk_s + 1.0) * self.chunk_s

    def active(self) -> int:
        with self._lock:
            return len(self._workers)

    def start(self, recording_id: int, device_id: str, target_samples: int) -> RecordingWorker:
        w = RecordingWorker(self, recording_id, device_id, target_samples)
        with self._lock:
            self._workers[recording_id] = w
        return w.start()

    def worker(self, recording_id: int) -> RecordingWorker | None:
        with self._lock:
            return self._workers.get(recording_id)

    def _forget(self, w: RecordingWorker) -> None:
        with self._lock:
            if self._workers.get(w.recording_id) is w:
                del self._workers[w.recording_id]

    def stop(self, recording_id: int, reason: str, status: str = "complete", timeout: float = 10.0) -> bool:
        w = self.worker(recording_id)
        return True if w is None else w.stop(reason, status, timeout)

    def recover(self, only_devices=None) -> list[int]:
        """Mark recordings a stopped server left "recording" as interrupted; returns their ids.

        ``only_devices``: only those of these device ids (a station recovers its own devices' recordings).
        """
        out = []
        with self.factory() as s:
            for rec in repository.left_recording(s):
                if self.worker(rec.id) is not None:
                    continue
                if only_devices is not None and rec.device_id not in only_devices:
                    continue
                n, samples, missing = repository.chunk_totals(s, rec.id)
                rec.n_chunks, rec.n_samples, rec.missing = n, samples, missing
                rec.status, rec.finished_at = "interrupted", utcnow()
                rec.end_reason = (f"the server stopped while recording; the {n} committed chunks "
                                  f"({samples} samples) are kept")
                out.append(rec.id)
            s.commit()
        if out:
            log.warning("recordings %s were left recording by a stopped server: marked interrupted", out)
        return out

    def shutdown(self, reason: str = "the server stopped while recording", timeout: float = 10.0) -> None:
        """Write what every worker holds and mark its recording interrupted."""
        with self._lock:
            workers = list(self._workers.values())
        for w in workers:
            with w._lock:
                if w._stop is None:
                    w._stop = ("interrupted", f"{reason}; the samples received before are kept")
        for w in workers:
            w.done.wait(timeout)

"""What every procedure runner shares: its thread, its phase under a lock, stop, and the live snapshot.

The six-face/rate-table runner (:mod:`.engine`) and the thermal runner
(:mod:`.thermal_runner`) differ in the middle of their thread (the hooks of
:class:`.slot_runner.SlotRunner`, whose ``_run`` is the one outline), not in
how the engine starts, re-phases, stops and reads them.
"""

from __future__ import annotations

import threading


class RunnerControl:
    """The engine's interface of a runner; a subclass defines ``_run`` (the thread's body)."""

    def __init__(self, engine, procedure_id: int, phase):
        self.engine = engine
        self.pid = procedure_id
        self._plock = threading.Lock()
        self._phase = phase
        self._fresh = True
        self._stop = threading.Event()
        self._live: dict = {"detection": None, "device": None, "captured_s": None}
        self.thread = threading.Thread(target=self._run, name=f"procedure-{procedure_id}", daemon=True)

    def _run(self):  # pragma: no cover - every runner has its own
        raise NotImplementedError

    def start(self):
        self.thread.start()
        return self

    def set_phase(self, phase) -> None:
        with self._plock:
            self._phase = phase
            self._fresh = True

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout)

    def live(self) -> dict:
        with self._plock:
            return dict(self._live)

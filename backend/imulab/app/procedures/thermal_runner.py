"""The live side of a thermal procedure: drives the chamber, watches the soak, captures with temperatures.

One daemon thread per active thermal procedure (started by
:meth:`imulab.app.procedures.engine.ProcedureEngine.notify`, like the six-face
and rate-table runners; the database row stays the truth and every
transition goes through :mod:`.thermal_service`, which commits).

While positioning a step it sends the chamber to the step's setpoint (only
when the chamber is not already there, so a restarted server does not
restart a ramp), lets a simulated fixture turn the unit, and polls the
chamber and the IMU's temperature (0xD1). A soak step is ready when the
chamber's air is stable (:meth:`imulab.devices.chamber.Chamber.stable`), the
unit's own temperature rate is below the limit over the window
(:class:`imulab.devices.chamber.SoakMonitor`), and the unit is still and on
its face (:func:`.detect.status`); after ``max_soak_s`` it captures anyway
and the step's soak check fails. A ramp step is ready when the unit's
temperature has crossed the step's temperature. While capturing it keeps
every sample with its arrival time and, at the end, gives each sample the
temperature interpolated between the 0xD1 readings around it.

Chamber time: :meth:`Chamber.now` (a simulated chamber may run faster than
real time); the soak window and limits are in chamber seconds, so the
temperature is polled often enough to have several readings per window.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

from ...devices.chamber import SoakMonitor
from . import detect, thermal_service
from .runner_control import RunnerControl

log = logging.getLogger("imulab.procedures")

#: Blocks that arrived this soon after the fixture turned the unit may hold samples from before.
PLACE_SKIP_S = 0.06
STALL_S = 2.0
#: Readings of the unit's temperature wanted per soak window (the rate is a least-squares slope).
READINGS_PER_WINDOW = 8
MAX_TEMPERATURE_HZ = 10.0
#: Points of the temperature trace kept (older ones thinned to every other).
TRACE_POINTS = 400
#: Points of the trace a station sends with each live hint (a NOTIFY holds < 8000 bytes; ~30 bytes a point).
CHANNEL_TRACE_POINTS = 100


@dataclass(frozen=True)
class ThermalPhase:
    """What the thermal runner needs to know about its procedure's current state."""

    state: str
    step_index: int
    attempt: int
    step: dict
    prev_face: str | None
    settle_s: float
    rate_hz: float
    imu: str
    imu_serial: str | None
    chamber: str
    simulated: bool
    place: bool
    ramp_c_min: float
    soak_window_s: float
    soak_rate_c_min: float
    max_soak_s: float

    @property
    def key(self) -> tuple:
        return (self.state, self.step_index, self.attempt)

    @property
    def capture_n(self) -> int:
        return max(1, int(math.ceil(self.step["capture_s"] * self.rate_hz - 1e-9)))

    @property
    def settle_n(self) -> int:
        return max(3, int(math.ceil(self.settle_s * self.rate_hz - 1e-9)))


def thermal_phase(engine, proc, place: bool = False) -> ThermalPhase:
    th = proc.conditions["thermal"]
    i = proc.step_index
    return ThermalPhase(state=proc.state, step_index=i, attempt=proc.attempt, step=dict(proc.plan[i]),
                        prev_face=proc.plan[i - 1]["face"] if i > 0 else None, settle_s=proc.settle_s,
                        rate_hz=proc.rate_hz, imu=proc.imu_device, imu_serial=proc.imu_serial,
                        chamber=proc.chamber_device, simulated=proc.simulated, place=place,
                        ramp_c_min=float(th["ramp_c_min"]), soak_window_s=float(th["soak_window_s"]),
                        soak_rate_c_min=float(th["soak_rate_c_min"]), max_soak_s=float(th["max_soak_s"]))


def release(engine, proc) -> None:
    """The run ended (done or aborted): the chamber goes to the end temperature, so the unit can come out."""
    dm = engine.devices
    if dm is None or not proc.chamber_device:
        return
    end_c = float((proc.conditions.get("thermal") or {}).get("end_c", 25.0))
    try:
        dm.chamber(proc.chamber_device).set_setpoint(end_c, None)
    except Exception as e:  # the end of a procedure must not fail on a chamber that went away
        log.warning("procedure %s: sending chamber %s to %g C failed: %s", proc.id, proc.chamber_device, end_c, e)


class _Trace:
    """Setpoint, air and unit temperature against wall time, thinned to at most TRACE_POINTS."""

    def __init__(self):
        self.rows: list[tuple] = []
        self.dt = 1.0
        self._last = -math.inf

    def add(self, wall: float, setpoint, air, imu):
        if wall - self._last < self.dt:
            return
        self._last = wall
        self.rows.append((wall, setpoint, air, imu))
        if len(self.rows) > TRACE_POINTS:
            self.rows = self.rows[::2]
            self.dt *= 2.0

    def to_dict(self, points: int | None = None) -> dict:
        """The four series; with ``points``, every k-th row (and the last) so that at most ``points`` remain."""
        rows = self.rows
        if points is not None and len(rows) > points:
            k = math.ceil(len(rows) / (points - 1))
            rows = rows[-1::-k][::-1]
        cols = list(zip(*rows)) if rows else [(), (), (), ()]
        r = lambda v: None if v is None else round(float(v), 3)  # noqa: E731
        return {"t": [round(v, 1) for v in cols[0]], "setpoint_c": [r(v) for v in cols[1]],
                "air_c": [r(v) for v in cols[2]], "imu_c": [r(v) for v in cols[3]]}


class ThermalRunner(RunnerControl):
    """The live side of one thermal procedure (a daemon thread)."""

    def __init__(self, engine, procedure_id: int, phase: ThermalPhase):
        super().__init__(engine, procedure_id, phase)
        self._trace = _Trace()
        self._soak_info: dict = {}
        self._restore_hz: tuple | None = None

    # ------------------------------------------------------------ control: the engine's Runner interface
    def live(self) -> dict:
        out = super().live()
        out["trace"] = self._trace.to_dict()
        return out

    @property
    def key(self) -> tuple:
        """(state, step, attempt) this runner works on (the engine's Runner interface; a station compares it)."""
        with self._plock:
            return self._phase.key

    def _set_live(self, **kw):
        with self._plock:
            self._live.update(kw)
            self._live["updated_at"] = datetime.now(timezone.utc).isoformat()
            live = dict(self._live) if self.engine.on_live is not None else None
        if live is not None:  # a station publishes it to the API servers (app/station.py): one NOTIFY each
            live["trace"] = self._trace.to_dict(CHANNEL_TRACE_POINTS)
            self.engine.on_live(self.pid, live)

    # ------------------------------------------------------------ devices
    @property
    def dm(self):
        return self.engine.devices

    def _chamber(self, phase):
        return self.dm.chamber(phase.chamber)

    def _speed(self, chamber) -> float:
        return float(getattr(chamber, "speed", 1.0) or 1.0)

    def _subscribe(self, phase):
        dm = self.dm
        if dm is None:
            return None, "the device manager is not running"
        try:
            d = dm.get(phase.imu)
        except KeyError:
            return None, f"The IMU {phase.imu} is not connected. Connect it; the run waits."
        if phase.imu_serial and d.get("serial") and d["serial"] != phase.imu_serial:
            return None, (f"{phase.imu} is now unit {d['serial']}, but this run began with unit {phase.imu_serial}. "
                          "Connect that unit (or abort).")
        rate = d.get("rate_hz")
        if rate and abs(float(rate) - phase.rate_hz) > 1e-6 * phase.rate_hz:
            return None, (f"{phase.imu} samples at {float(rate):g} Hz; this run needs {phase.rate_hz:g} Hz. "
                          "Set the rate back.")
        try:
            self._chamber(phase)
        except KeyError:
            return None, f"The temperature chamber {phase.chamber} is not connected. Connect it; the run waits."
        try:
            return dm.subscribe_queue(phase.imu), None
        except KeyError as e:
            return None, str(e)

    def _temperature_rate(self, phase, chamber):
        """Poll the unit's temperature often enough for the soak window (in chamber time)."""
        try:
            stream = self.dm.stream(phase.imu)
        except KeyError:
            return
        want = READINGS_PER_WINDOW * self._speed(chamber) / phase.soak_window_s
        if self._restore_hz is None or self._restore_hz[0] is not stream:
            self._restore_hz = (stream, float(getattr(stream, "temperature_hz", 1.0)))
        base = self._restore_hz[1]
        stream.temperature_hz = float(min(MAX_TEMPERATURE_HZ, max(base, want, 1.0)))

    # ------------------------------------------------------------ thread
    def _run(self):
        sub = None
        last_block = time.monotonic()
        phase = None
        try:
            while not self._stop.is_set():
                with self._plock:
                    fresh, self._fresh = self._fresh, False
                    phase = self._phase
                if fresh:
                    self._enter(phase)
                if sub is None:
                    sub, problem = self._subscribe(phase)
                    if sub is None:
                        self._set_live(device=problem, detection=None)
                        self._stop.wait(1.0)
                        continue
                    self._set_live(device=None)
                    last_block = time.monotonic()
                try:
                    if not self._started:
                        self._start_step(phase)
                    self._tick(phase)
                except Exception as e:  # a chamber that does not answer must not end the run
                    log.warning("procedure %s: chamber or temperature poll failed: %s", self.pid, e)
                    self._set_live(device=f"The chamber or the unit's temperature could not be read "
                                          f"({getattr(e, 'message', e)}); the run waits and tries again.")
                    self._stop.wait(2.0)
                    continue
                try:
                    block = sub.queue.get(timeout=0.05)
                except queue.Empty:
                    idle = time.monotonic() - last_block
                    if idle > STALL_S:
                        self._set_live(device=f"No data from {phase.imu} for {idle:.0f} s. Check the cable; the "
                                              "run waits.")
                        try:
                            self.dm.get(phase.imu)
                        except KeyError:
                            sub.close()
                            sub = None
                    continue
                last_block = time.monotonic()
                if self._live.get("device"):
                    self._set_live(device=None)
                try:
                    self._on_block(phase, block)
                except Exception:
                    log.exception("procedure %s: processing a block failed", self.pid)
                    self._set_live(device="internal error while reading the IMU's data (see the server log)")
                    self._stop.wait(0.5)
        finally:
            if sub is not None:
                sub.close()
            if self._restore_hz is not None:
                self._restore_hz[0].temperature_hz = self._restore_hz[1]

    def _enter(self, phase: ThermalPhase):
        self._win_a = np.empty((0, 3))
        self._win_g = np.empty((0, 3))
        self._cap: list[np.ndarray] = []
        self._cap_mono: list[np.ndarray] = []
        self._cap_n = 0
        self._missing = 0
        self._started_at = None
        self._t0 = None
        self._skip_until = 0.0
        self._started = False
        self._next_tick = 0.0
        self._monitor = SoakMonitor(phase.soak_window_s, phase.soak_rate_c_min)
        self._last_reading = None
        self._pos_started = None   # chamber time when positioning began
        self._soak_started = None  # chamber time when the air reached the setpoint band
        self._imu_c = None
        if phase.state == "positioning":
            self._soak_info = {}
        self._set_live(captured_s=0.0 if phase.state == "capturing" else None, phase=phase.state,
                       detection=None, stage="capturing" if phase.state == "capturing" else None)

    def _start_step(self, phase: ThermalPhase):
        """Send the chamber where the step wants it (if it is not there), let the fixture turn the unit."""
        self._started = True
        chamber = self._chamber(phase)
        self._temperature_rate(phase, chamber)
        if phase.state != "positioning":
            return
        self._pos_started = chamber.now()
        target = float(phase.step["chamber_c"])
        if abs(float(chamber.setpoint_c()) - target) > 1e-6:
            chamber.set_setpoint(target, phase.ramp_c_min)
        face = phase.step.get("face")
        if phase.simulated and face and (phase.place or face != phase.prev_face):
            fixture = self.dm.fixture(phase.imu)
            if fixture is not None:
                fixture.set_face(face)
                self._skip_until = time.time() + PLACE_SKIP_S
                self._win_a, self._win_g = np.empty((0, 3)), np.empty((0, 3))

    def _tick(self, phase: ThermalPhase):
        """Chamber and unit temperatures; while positioning, decide whether the step may capture."""
        chamber = self._chamber(phase)
        speed = self._speed(chamber)
        now = time.monotonic()
        if now < self._next_tick:
            return
        period = min(2.0, max(0.02, chamber.criterion.window_s / speed / 20.0))
        self._next_tick = now + period
        cs = chamber.state()
        th_now = chamber.now()
        try:
            reading = self.dm.stream(phase.imu).temperature
        except KeyError:
            reading = None
        if reading is not None and reading.get("host_time") != self._last_reading:
            self._last_reading = reading.get("host_time")
            self._imu_c = float(reading["imu_c"])
            age = max(now - float(reading.get("host_time") or now), 0.0)
            self._monitor.add(th_now - age * speed, self._imu_c)
        self._trace.add(time.time(), cs.get("setpoint_c"), cs.get("air_c"), self._imu_c)
        step = phase.step
        band = chamber.criterion.band_c
        if self._soak_started is None and abs(float(cs["air_c"]) - float(step["chamber_c"])) <= band:
            self._soak_started = th_now
        rate = self._monitor.rate_c_min()
        soak = {"window_s": phase.soak_window_s, "limit_c_min": phase.soak_rate_c_min,
                "rate_c_min": None if rate is None else round(rate, 4),
                "elapsed_s": None if self._soak_started is None else th_now - self._soak_started,
                "positioning_s": None if self._pos_started is None else th_now - self._pos_started,
                "max_s": phase.max_soak_s, "soaked": self._monitor.soaked(), "air_stable": bool(cs.get("stable"))}
        live = {"chamber": {"setpoint_c": cs.get("setpoint_c"), "air_c": cs.get("air_c"),
                            "stable": bool(cs.get("stable"))},
                "imu_c": self._imu_c, "speed": speed, "soak": soak, "chamber_now_s": th_now}
        if phase.state != "positioning":
            self._set_live(**live, stage="capturing" if phase.state == "capturing" else "waiting")
            return
        full = self._win_a.shape[0] >= phase.settle_n
        det = detect.status("six-face", {"face": step["face"]}, self._win_a, self._win_g, self.engine.limits) \
            if self._win_a.shape[0] >= 3 else None
        still = bool(det is not None and det.ok and full)
        go, timeout = False, False
        if step.get("trigger_c") is not None:
            stage = "ramping"
            d = float(step.get("direction", 1.0))
            if self._imu_c is not None and (self._imu_c - float(step["trigger_c"])) * d >= 0:
                stage = "settling"
                go = still
        elif step.get("soak"):
            air_ok = bool(cs.get("stable"))
            stage = "soaking" if self._soak_started is not None else "ramping"
            timeout = self._pos_started is not None and th_now - self._pos_started > phase.max_soak_s
            if (air_ok and self._monitor.soaked()) or timeout:
                stage = "settling"
                go = still
        else:
            stage = "settling"
            go = still
        self._set_live(**live, stage=stage, detection=None if det is None else det.to_dict())
        if go:
            self._soak_info = {"soak_s": soak["positioning_s"], "soak_timeout": bool(timeout),
                               "unit_rate_c_min": soak["rate_c_min"], "air_c": cs.get("air_c"),
                               "air_stable": bool(cs.get("stable")), "imu_c": self._imu_c}
            thermal_service.positioned(self.engine.factory, self.engine, self.pid, phase.key, self._soak_info)

    def _on_block(self, phase: ThermalPhase, block):
        if self._skip_until and block.host_time and block.host_time < self._skip_until:
            return
        if phase.state == "capturing":
            self._capture(phase, block)
            return
        self._win_a = np.vstack([self._win_a, block.accel])[-phase.settle_n:]
        self._win_g = np.vstack([self._win_g, block.gyro])[-phase.settle_n:]

    def _capture(self, phase: ThermalPhase, block):
        if self._started_at is None:
            self._started_at = datetime.now(timezone.utc)
            self._t0 = float(block.t[0])
            self._missing += sum(gp.missing for gp in block.gaps if gp.index > 0)
        else:
            self._missing += block.missing
        # Each sample's arrival on the monotonic clock of the temperature readings:
        # the block's arrival, less the device time to its last sample.
        mono_end = (block.host_time or time.time()) - (time.time() - time.monotonic())
        mono = mono_end - (block.t[-1] - block.t)
        rows = np.column_stack([block.t - self._t0, block.accel, block.gyro])
        need = phase.capture_n - self._cap_n
        self._cap.append(rows[:need])
        self._cap_mono.append(mono[:need])
        self._cap_n += min(need, rows.shape[0])
        self._set_live(captured_s=self._cap_n / phase.rate_hz)
        if self._cap_n < phase.capture_n:
            return
        samples, mono = np.vstack(self._cap), np.concatenate(self._cap_mono)
        started, missing = self._started_at, int(self._missing)
        self._cap, self._cap_mono, self._cap_n, self._missing, self._started_at = [], [], 0, 0, None
        temps = self._temperatures(phase, mono)
        try:
            thermal_service.captured(self.engine.factory, self.engine, self.pid, phase.key,
                                     np.column_stack([samples, temps]), missing, started, dict(self._soak_info))
        except Exception as e:  # e.g. the database went away: capture this step again
            log.exception("procedure %s: storing the capture failed", self.pid)
            self._set_live(device=f"The capture could not be stored ({type(e).__name__}); capturing it again.")

    def _temperatures(self, phase: ThermalPhase, mono: np.ndarray) -> np.ndarray:
        """The unit's temperature at each sample: linear between the 0xD1 readings (held past the ends)."""
        try:
            hist = list(self.dm.stream(phase.imu).temperature_history)
        except KeyError:
            hist = []
        if not hist:
            return np.full(mono.shape[0], np.nan)
        ht, hc = np.array(hist, dtype=float).T
        return np.interp(mono, ht, hc)


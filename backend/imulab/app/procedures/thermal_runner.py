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
import time
from dataclasses import dataclass

import numpy as np

from ...devices.chamber import SoakMonitor
from . import detect, thermal_service
from .slot_runner import SlotRunner, StepPhase, slot_phases

log = logging.getLogger("imulab.procedures")

#: Blocks that arrived this soon after the fixture turned the unit may hold samples from before.
PLACE_SKIP_S = 0.06
#: Readings of the unit's temperature wanted per soak window (the rate is a least-squares slope).
READINGS_PER_WINDOW = 8
MAX_TEMPERATURE_HZ = 10.0
#: Points of the temperature trace kept (older ones thinned to every other).
TRACE_POINTS = 400
#: Points of the trace a station sends with each live hint (a NOTIFY holds < 8000 bytes; ~30 bytes a point).
CHANNEL_TRACE_POINTS = 100


@dataclass(frozen=True)
class ThermalPhase(StepPhase):
    """What the thermal runner needs to know about its procedure's current state."""

    prev_face: str | None
    chamber: str
    ramp_c_min: float
    soak_window_s: float
    soak_rate_c_min: float
    max_soak_s: float


def thermal_phase(engine, proc, place: bool = False) -> ThermalPhase:
    th = proc.conditions["thermal"]
    i = proc.step_index
    return ThermalPhase(state=proc.state, step_index=i, attempt=proc.attempt, step=dict(proc.plan[i]),
                        prev_face=proc.plan[i - 1]["face"] if i > 0 else None, settle_s=proc.settle_s,
                        rate_hz=proc.rate_hz, slots=slot_phases(proc),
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


class ThermalRunner(SlotRunner):
    """The live side of one thermal procedure (a daemon thread): every slot's unit in the one chamber.

    Per slot: its IMU's samples and temperatures (0xD1), its soak monitor; a
    step captures when the chamber's air is stable and every capturing slot's
    unit has soaked (or ``max_soak_s`` passed), or, on a ramp, every unit has
    crossed the step's temperature, and every one is still on its face.
    """

    what = "run"
    block_wait_s = 0.05  # the chamber and the temperatures are polled between blocks

    def __init__(self, engine, procedure_id: int, phase: ThermalPhase):
        super().__init__(engine, procedure_id, phase)
        self._trace = _Trace()
        self._soak_info: dict = {}
        self._restore_hz: dict[int, tuple] = {}

    # ------------------------------------------------------------ control: the engine's Runner interface
    def live(self) -> dict:
        out = super().live()
        out["trace"] = self._trace.to_dict()
        return out

    def _publishable(self) -> dict:
        # a station publishes it to the API servers (app/station.py): one NOTIFY each
        return {**self._live, "trace": self._trace.to_dict(CHANNEL_TRACE_POINTS)}

    # ------------------------------------------------------------ devices
    @property
    def dm(self):
        return self.engine.devices

    def _chamber(self, phase):
        return self.dm.chamber(phase.chamber)

    def _speed(self, chamber) -> float:
        return float(getattr(chamber, "speed", 1.0) or 1.0)

    def _other_problem(self, phase) -> str | None:
        try:
            self._chamber(phase)
        except KeyError:
            return f"The temperature chamber {phase.chamber} is not connected. Connect it; the run waits."
        return None

    def _temperature_rate(self, phase, chamber):
        """Poll every unit's temperature often enough for the soak window (in chamber time)."""
        want = READINGS_PER_WINDOW * self._speed(chamber) / phase.soak_window_s
        for sl in phase.slots:
            try:
                stream = self.dm.stream(sl.imu)
            except KeyError:
                continue
            old = self._restore_hz.get(sl.index)
            if old is None or old[0] is not stream:
                self._restore_hz[sl.index] = old = (stream, float(getattr(stream, "temperature_hz", 1.0)))
            stream.temperature_hz = float(min(MAX_TEMPERATURE_HZ, max(old[1], want, 1.0)))

    # ------------------------------------------------------------ the thread's middle (SlotRunner._run)
    def _prepare(self, phase: ThermalPhase) -> bool:
        try:
            if not self._started:
                self._start_step(phase)
            self._tick(phase)
        except Exception as e:  # a chamber that does not answer must not end the run
            log.warning("procedure %s: chamber or temperature poll failed: %s", self.pid, e)
            self._set_live(device=f"The chamber or the unit's temperature could not be read "
                                  f"({getattr(e, 'message', e)}); the run waits and tries again.")
            self._stop.wait(2.0)
            return False
        return True

    def _finish(self) -> None:
        for stream, hz in self._restore_hz.values():
            stream.temperature_hz = hz

    def _reset_feed(self, feed, phase: ThermalPhase):
        feed.monitor = SoakMonitor(phase.soak_window_s, phase.soak_rate_c_min)
        feed.last_reading = None
        feed.imu_c = None

    def _entered(self, phase: ThermalPhase):
        self._started = False
        self._next_tick = 0.0
        self._pos_started = None   # chamber time when positioning began
        self._soak_started = None  # chamber time when the air reached the setpoint band
        if phase.state == "positioning":
            self._soak_info = {}
        self._set_live(captured_s=0.0 if phase.state == "capturing" else None, phase=phase.state,
                       detection=None, stage="capturing" if phase.state == "capturing" else None)

    def _start_step(self, phase: ThermalPhase):
        """Send the chamber where the step wants it (if it is not there), let the fixture turn the units."""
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
        if face and (phase.place or face != phase.prev_face) and self.engine.turn(phase, face):
            for f in self._feeds.values():
                f.skip_until = time.time() + PLACE_SKIP_S
                f.win_a, f.win_g = np.empty((0, 3)), np.empty((0, 3))

    def _read_temperatures(self, phase, now: float, th_now: float, speed: float):
        """Each slot's latest 0xD1 reading into its soak monitor."""
        for sl in phase.slots:
            f = self._feeds[sl.index]
            try:
                reading = self.dm.stream(sl.imu).temperature
            except KeyError:
                reading = None
            if reading is not None and reading.get("host_time") != f.last_reading:
                f.last_reading = reading.get("host_time")
                f.imu_c = float(reading["imu_c"])
                age = max(now - float(reading.get("host_time") or now), 0.0)
                f.monitor.add(th_now - age * speed, f.imu_c)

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
        self._read_temperatures(phase, now, th_now, speed)
        feeds = [self._feeds[sl.index] for sl in phase.slots]
        first = feeds[0] if feeds else None
        self._trace.add(time.time(), cs.get("setpoint_c"), cs.get("air_c"), first.imu_c if first else None)
        step = phase.step
        band = chamber.criterion.band_c
        if self._soak_started is None and abs(float(cs["air_c"]) - float(step["chamber_c"])) <= band:
            self._soak_started = th_now
        watched = [self._feeds[sl.index] for sl in phase.capturing] or feeds
        rates = [f.monitor.rate_c_min() for f in watched]
        known = [abs(r) for r in rates if r is not None]
        rate = None if len(known) < len(rates) else (max(known) if known else None)
        soaked = all(f.monitor.soaked() for f in watched)
        soak = {"window_s": phase.soak_window_s, "limit_c_min": phase.soak_rate_c_min,
                "rate_c_min": None if rate is None else round(rate, 4),
                "elapsed_s": None if self._soak_started is None else th_now - self._soak_started,
                "positioning_s": None if self._pos_started is None else th_now - self._pos_started,
                "max_s": phase.max_soak_s, "soaked": soaked, "air_stable": bool(cs.get("stable"))}
        for f in feeds:
            r = f.monitor.rate_c_min()
            f.live.update(imu_c=f.imu_c, soak={"rate_c_min": None if r is None else round(r, 4),
                                               "soaked": f.monitor.soaked()})
        live = {"chamber": {"setpoint_c": cs.get("setpoint_c"), "air_c": cs.get("air_c"),
                            "stable": bool(cs.get("stable"))},
                "imu_c": first.imu_c if first else None, "speed": speed, "soak": soak, "chamber_now_s": th_now}
        if phase.state != "positioning":
            self._set_live(**live, stage="capturing" if phase.state == "capturing" else "waiting")
            return
        dets = [detect.status("six-face", {"face": step["face"]}, f.win_a, f.win_g, self.engine.limits)
                if f.win_a.shape[0] >= 3 else None for f in watched]
        for f, det in zip(watched, dets):
            f.live["detection"] = None if det is None else det.to_dict()
        still = all(det is not None and det.ok and f.win_a.shape[0] >= phase.settle_n for f, det in zip(watched, dets))
        go, timeout = False, False
        if step.get("trigger_c") is not None:
            stage = "ramping"
            d = float(step.get("direction", 1.0))
            if all(f.imu_c is not None and (f.imu_c - float(step["trigger_c"])) * d >= 0 for f in watched):
                stage = "settling"
                go = still
        elif step.get("soak"):
            air_ok = bool(cs.get("stable"))
            stage = "soaking" if self._soak_started is not None else "ramping"
            timeout = self._pos_started is not None and th_now - self._pos_started > phase.max_soak_s
            if (air_ok and soaked) or timeout:
                stage = "settling"
                go = still
        else:
            stage = "settling"
            go = still
        det0 = dets[0] if dets else None
        self._set_live(**live, stage=stage, detection=None if det0 is None else det0.to_dict())
        if go:
            self._soak_info = {"soak_s": soak["positioning_s"], "soak_timeout": bool(timeout),
                               "unit_rate_c_min": soak["rate_c_min"], "air_c": cs.get("air_c"),
                               "air_stable": bool(cs.get("stable")), "imu_c": first.imu_c if first else None}
            for f in watched:
                r = f.monitor.rate_c_min()
                f.soak_info = {**self._soak_info, "imu_c": f.imu_c,
                               "unit_rate_c_min": None if r is None else round(r, 4)}
            thermal_service.positioned(self.engine.factory, self.engine, self.pid, phase.key, self._soak_info)

    def _on_block(self, phase: ThermalPhase, feed, block):
        if feed.skip_until and block.host_time and block.host_time < feed.skip_until:
            return
        if phase.state == "capturing":
            if any(sl.index == feed.index for sl in phase.capturing):
                self._capture(phase, feed, block)
            return
        feed.window(block, phase.settle_n)

    def _capture(self, phase: ThermalPhase, feed, block):
        feed.take(block, phase.capture_n, with_mono=True)
        self._slot_live(feed, captured_s=feed.cap_n / phase.rate_hz)
        feeds = [self._feeds[sl.index] for sl in phase.capturing]
        if any(f.cap_n < phase.capture_n for f in feeds):
            return
        taken = {}
        for f, sl in zip(feeds, phase.capturing):
            mono = np.concatenate(f.cap_mono)
            f.cap_mono = []
            samples, missing, started = f.taken()
            info = dict(getattr(f, "soak_info", None) or self._soak_info)
            taken[f.index] = (np.column_stack([samples, self._temperatures(sl.imu, mono)]), missing, started, info)
        try:
            thermal_service.captured(self.engine.factory, self.engine, self.pid, phase.key, taken)
        except Exception as e:  # e.g. the database went away: capture this step again
            log.exception("procedure %s: storing the capture failed", self.pid)
            self._set_live(device=f"The capture could not be stored ({type(e).__name__}); capturing it again.")

    def _temperatures(self, imu: str, mono: np.ndarray) -> np.ndarray:
        """The unit's temperature at each sample: linear between the 0xD1 readings (held past the ends)."""
        try:
            hist = list(self.dm.stream(imu).temperature_history)
        except KeyError:
            hist = []
        if not hist:
            return np.full(mono.shape[0], np.nan)
        ht, hc = np.array(hist, dtype=float).T
        return np.interp(mono, ht, hc)

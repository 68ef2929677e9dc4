"""Temperature chambers: the small driver interface procedures use, an SCPI driver, a simulated chamber.

A thermal procedure needs three things from a chamber: go to a setpoint at a
ramp rate, report the air temperature, and say when it has settled. A real
chamber implements :class:`Chamber`; most speak SCPI-like text lines over a
serial port or TCP (:class:`ScpiChamber`, with the command strings in a
dialect table so a vendor's variant is a dict, not a new driver).
:class:`SimulatedChamber` drives the air around one or more
:class:`~imulab.devices.simulators.SimulatedGX3` or simulated flight
controllers (:class:`~imulab.devices.sim_fc.SimulatedFlightController`; their
case and sensor temperatures lag it, :mod:`~imulab.devices.thermal_sim`),
optionally faster than real time.

Stability (:class:`StabilityCriterion`): the air is within ``band_c`` of the
setpoint and its peak-to-peak over the last ``window_s`` is below
``ptp_c``; the unit's own soak is judged from its temperature readings by
:class:`SoakMonitor` (rate below ``max_rate_c_min`` over ``window_s``).
"""

from __future__ import annotations

import abc
import collections
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from .errors import DeviceError, DeviceTimeout
from . import serialio

__all__ = ["Chamber", "StabilityCriterion", "SoakMonitor", "ScpiChamber", "SimulatedChamber", "DIALECTS"]


@dataclass(frozen=True)
class StabilityCriterion:
    """Air settled: within ``band_c`` of the setpoint with peak-to-peak < ``ptp_c`` over ``window_s``."""

    band_c: float = 0.5
    ptp_c: float = 0.3
    window_s: float = 300.0


class SoakMonitor:
    """Is the unit soaked? Its temperature rate (least squares over ``window_s``) below ``max_rate_c_min``.

    Feed ``(t_s, temperature_c)`` with :meth:`add`; :meth:`soaked` needs a
    full window. Times are the caller's (thermal) seconds.
    """

    def __init__(self, window_s: float = 600.0, max_rate_c_min: float = 0.05):
        self.window_s = float(window_s)
        self.max_rate_c_min = float(max_rate_c_min)
        self._pts: collections.deque = collections.deque()

    def add(self, t_s: float, temperature_c: float):
        self._pts.append((float(t_s), float(temperature_c)))
        # keep the newest point at or before the window's start, so sparse readings still span it
        while len(self._pts) > 2 and self._pts[-1][0] - self._pts[1][0] >= self.window_s:
            self._pts.popleft()

    def reset(self):
        self._pts.clear()

    def rate_c_min(self) -> float | None:
        if len(self._pts) < 3:
            return None
        t, c = np.array(self._pts).T
        return float(np.polyfit(t - t.mean(), c, 1)[0] * 60.0)

    def soaked(self) -> bool:
        if len(self._pts) < 3 or self._pts[-1][0] - self._pts[0][0] < self.window_s:
            return False
        r = self.rate_c_min()
        return r is not None and abs(r) <= self.max_rate_c_min


class Chamber(abc.ABC):
    """What a thermal procedure needs from a temperature chamber."""

    kind = "chamber"
    model = "temperature chamber"
    simulated = False
    min_c, max_c = -70.0, 180.0
    max_ramp_c_min = 20.0

    def __init__(self, criterion: StabilityCriterion | None = None):
        self.criterion = criterion or StabilityCriterion()
        self._air: collections.deque = collections.deque()  # (t, air) for the stability window

    @abc.abstractmethod
    def set_setpoint(self, celsius: float, ramp_c_min: float | None = None) -> dict:
        """Go to ``celsius`` at ``ramp_c_min`` (None: as fast as the chamber can); returns :meth:`state`."""

    @abc.abstractmethod
    def air_c(self) -> float:
        """The chamber's air temperature now."""

    @abc.abstractmethod
    def setpoint_c(self) -> float:
        """The current setpoint."""

    def stop(self) -> dict:
        """Stop temperature control (the air drifts back to the room)."""
        return self.state()

    def now(self) -> float:
        """Seconds on the chamber's (thermal) clock."""
        return time.monotonic()

    def stable(self, setpoint_c: float | None = None) -> bool:
        """The stability criterion on the air, from readings gathered by :meth:`state` calls."""
        c = self.criterion
        sp = self.setpoint_c() if setpoint_c is None else setpoint_c
        if not self._air:
            return False
        t_last = self._air[-1][0]
        if t_last - self._air[0][0] < 0.95 * c.window_s:
            return False
        vals = np.array([a for _, a in self._air])
        return bool(abs(vals[-1] - sp) <= c.band_c and np.ptp(vals) <= c.ptp_c)

    def state(self) -> dict:
        air, sp, t = self.air_c(), self.setpoint_c(), self.now()
        self._air.append((t, air))
        while self._air and t - self._air[0][0] > self.criterion.window_s:
            self._air.popleft()
        return {"kind": self.kind, "model": self.model, "setpoint_c": sp, "air_c": air, "stable": self.stable(sp)}

    def close(self):
        pass

    def validate(self, celsius=None, ramp_c_min=None):
        if celsius is not None:
            c = float(celsius)
            if not np.isfinite(c) or not (self.min_c <= c <= self.max_c):
                raise InputError("setpoint_c", f"{celsius} C is outside this chamber's {self.min_c:g}..{self.max_c:g} C")
        if ramp_c_min is not None:
            r = float(ramp_c_min)
            if not np.isfinite(r) or not (0 < r <= self.max_ramp_c_min):
                raise InputError("ramp_c_min", f"{ramp_c_min} C/min is outside 0..{self.max_ramp_c_min:g} C/min")


#: Command strings per dialect: ``set``/``ramp`` formatted with the value; ``air``/``setpoint``
#: queries answered with one number; ``stop``. ``generic`` is the SCPI SOURce/MEASure form.
DIALECTS = {
    "generic": {"set": "SOUR:TEMP {value:.2f}", "ramp": "SOUR:TEMP:RAMP {value:.3f}",
                "air": "MEAS:TEMP?", "setpoint": "SOUR:TEMP?", "stop": "OUTP OFF", "start": "OUTP ON",
                "identify": "*IDN?"},
}


class ScpiChamber(Chamber):
    """A chamber speaking line-based SCPI over TCP (``tcp://host:port``) or a serial port.

    Parameters
    ----------
    address : str
        ``tcp://host:port`` or a serial device path / pyserial URL.
    dialect : str or dict
        Key of :data:`DIALECTS` or a dict with the same keys.
    baud : int
        Serial line speed (ignored for TCP).
    timeout : float
        Seconds to wait for a query's answer.
    terminator : str
        Line ending sent and expected (``"\\n"``; many chambers want ``"\\r\\n"``).
    """

    def __init__(self, address: str, *, dialect: str | dict = "generic", baud: int = 9600, timeout: float = 2.0,
                 terminator: str = "\n", criterion: StabilityCriterion | None = None):
        super().__init__(criterion)
        self.address = address
        self.dialect = DIALECTS[dialect] if isinstance(dialect, str) else dict(dialect)
        self.timeout = float(timeout)
        self.term = terminator
        self._lock = threading.Lock()
        self._buf = b""
        if address.startswith("tcp://"):
            host, _, port = address[6:].rpartition(":")
            self._sock = socket.create_connection((host, int(port)), timeout=self.timeout)
            self._ser = None
        else:
            self._ser = serialio.open_serial(address, baud, exclusive=True)
            self._sock = None
        self.model = self.query(self.dialect["identify"]) if self.dialect.get("identify") else "SCPI chamber"

    # -------------------------------------------------------------- transport
    def _send(self, line: str):
        data = (line + self.term).encode("ascii")
        if self._sock is not None:
            self._sock.sendall(data)
        else:
            self._ser.write(data)

    def _readline(self) -> str:
        end = time.monotonic() + self.timeout
        term = self.term.encode("ascii")[-1:]
        while term not in self._buf:
            if time.monotonic() > end:
                raise DeviceTimeout(self.address, f"{self.address}: the chamber did not answer within {self.timeout:g} s")
            if self._sock is not None:
                try:
                    chunk = self._sock.recv(256)
                except socket.timeout:
                    continue
                if not chunk:
                    raise DeviceError(self.address, f"{self.address}: the chamber closed the connection")
            else:
                chunk = self._ser.read(256)
            self._buf += chunk
        line, _, self._buf = self._buf.partition(term)
        return line.decode("ascii", "replace").strip()

    def write(self, line: str):
        with self._lock:
            self._send(line)

    def query(self, line: str) -> str:
        with self._lock:
            self._send(line)
            return self._readline()

    def _number(self, line: str) -> float:
        text = self.query(line)
        try:
            return float(text.split(",")[0])
        except ValueError:
            raise DeviceError(self.address, f"{self.address}: {line!r} answered {text!r}, not a number") from None

    # -------------------------------------------------------------- Chamber
    def set_setpoint(self, celsius: float, ramp_c_min: float | None = None) -> dict:
        self.validate(celsius, ramp_c_min)
        if ramp_c_min is not None and self.dialect.get("ramp"):
            self.write(self.dialect["ramp"].format(value=float(ramp_c_min)))
        self.write(self.dialect["set"].format(value=float(celsius)))
        if self.dialect.get("start"):
            self.write(self.dialect["start"])
        self._air.clear()
        return self.state()

    def air_c(self) -> float:
        return self._number(self.dialect["air"])

    def setpoint_c(self) -> float:
        return self._number(self.dialect["setpoint"])

    def stop(self) -> dict:
        if self.dialect.get("stop"):
            self.write(self.dialect["stop"])
        return self.state()

    def close(self):
        if self._sock is not None:
            self._sock.close()
        if self._ser is not None:
            self._ser.close()


class SimulatedChamber(Chamber):
    """A chamber whose air ramps linearly to the setpoint and holds it (with small noise).

    Parameters
    ----------
    imus : list of SimulatedGX3 or SimulatedFlightController
        Units inside (the ambient of their thermal lags becomes this chamber's air).
    speed : float
        Thermal seconds per real second (60: a 1 C/min ramp takes a second per degree).
    start_c : float
        Air temperature at power-up (the room).
    ramp_c_min : float
        Default ramp rate.
    """

    model = "simulated temperature chamber"
    simulated = True

    def __init__(self, imus=(), *, speed: float = 1.0, start_c: float = 25.0, ramp_c_min: float = 2.0,
                 noise_c: float = 0.02, criterion: StabilityCriterion | None = None, clock=time.monotonic,
                 seed: int = 0):
        super().__init__(criterion)
        self.speed = float(speed)
        self.clock = clock
        self._t0 = clock()
        self._from_c = float(start_c)
        self._from_t = 0.0  # thermal s
        self._sp = float(start_c)
        self._ramp = float(ramp_c_min)
        self._default_ramp = float(ramp_c_min)
        self.noise_c = float(noise_c)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self.imus = []
        for imu in imus:
            self.attach(imu)

    def attach(self, unit):
        """Put a simulated unit inside (a SimulatedGX3, or a simulated flight controller with its IMUs).

        Each of its :meth:`thermal_lags` gets this chamber's (noise-free) air and speed-up.
        """
        with unit._lock:
            for lag in unit.thermal_lags():
                lag.at(unit.clock())  # integrate the old air up to now
                lag.ambient = lambda t, _s=self: _s._air_at_clock(t)
                lag.speed = self.speed
        self.imus.append(unit)

    def holds(self, sim) -> bool:
        """Is the simulator ``sim`` inside (itself, or the vehicle ``sim.fc`` whose IMU instance it is)?"""
        return any(x is sim or x is getattr(sim, "fc", None) for x in self.imus)

    def now(self) -> float:
        return (self.clock() - self._t0) * self.speed

    def _air_at_thermal(self, t: float) -> float:
        with self._lock:
            f, t0, sp, r = self._from_c, self._from_t, self._sp, self._ramp
        dt = max(t - t0, 0.0)
        step = r / 60.0 * dt
        return sp if abs(sp - f) <= step else f + np.sign(sp - f) * step

    def _air_at_clock(self, t_clock: float) -> float:
        return self._air_at_thermal((t_clock - self._t0) * self.speed)

    def set_setpoint(self, celsius: float, ramp_c_min: float | None = None) -> dict:
        self.validate(celsius, ramp_c_min)
        now = self.now()
        for unit in self.imus:  # the air before the change is integrated with the old profile
            with unit._lock:
                for lag in unit.thermal_lags():
                    lag.at(unit.clock())
        cur = self._air_at_thermal(now)
        with self._lock:
            self._from_c, self._from_t = cur, now
            self._sp = float(celsius)
            self._ramp = float(ramp_c_min) if ramp_c_min is not None else self._default_ramp
        self._air.clear()
        return self.state()

    def air_c(self) -> float:
        return float(self._air_at_thermal(self.now()) + self._rng.normal(0.0, self.noise_c))

    def setpoint_c(self) -> float:
        return self._sp

    def state(self) -> dict:
        d = super().state()
        d["ramp_c_min"] = self._ramp
        d["speed"] = self.speed
        d["simulated"] = True
        return d

"""Rate tables: the small driver interface procedures use, and a simulated table.

A rate-table case (docs/conventions.md §5) puts the IMU at roll ``roll_deg`` and pitch
``pitch_deg`` on the table, which turns about the local vertical at ``rpm``,
``direction`` "ccw" (positive about up) or "cw". A real table's driver
implements :class:`RateTable`; :class:`SimulatedRateTable` acts on the pose of
a :class:`~imulab.devices.simulators.SimulatedGX3`, so the unit's data show
``+-Omega u`` (plus Earth rate when the simulator has a latitude).
"""

from __future__ import annotations

import abc
import threading

import numpy as np

from ..core.errors import InputError

__all__ = ["RateTable", "SimulatedRateTable"]


class RateTable(abc.ABC):
    """What a procedure needs from a rate table."""

    kind = "rate-table"
    model = "rate table"
    simulated = False

    @abc.abstractmethod
    def set_rate(self, rpm: float, direction: str = "ccw") -> dict:
        """Turn at ``rpm`` in ``direction`` ("cw" or "ccw"); returns :meth:`state`."""

    @abc.abstractmethod
    def set_tilt(self, roll_deg: float, pitch_deg: float) -> dict:
        """Tilt the unit on the table; returns :meth:`state`."""

    def stop(self) -> dict:
        return self.set_rate(0.0, "ccw")

    @abc.abstractmethod
    def state(self) -> dict:
        """``{"rpm", "direction", "roll_deg", "pitch_deg", "moving", ...}``."""

    def close(self):
        pass

    @staticmethod
    def validate(rpm=None, direction=None, roll_deg=None, pitch_deg=None, max_rpm=1000.0):
        if direction is not None and direction not in ("cw", "ccw"):
            raise InputError("direction", f"{direction!r} is not a direction; use 'cw' or 'ccw'")
        if rpm is not None and not (0.0 <= float(rpm) <= max_rpm):
            raise InputError("rpm", f"{rpm} rpm is outside 0..{max_rpm:g} rpm for this table")
        if roll_deg is not None and not (-180.0 <= float(roll_deg) <= 180.0):
            raise InputError("roll_deg", f"roll {roll_deg} deg is outside -180..180 deg")
        if pitch_deg is not None and not (-90.0 <= float(pitch_deg) <= 90.0):
            raise InputError("pitch_deg", f"pitch {pitch_deg} deg is outside -90..90 deg")


class SimulatedRateTable(RateTable):
    """A rate table carrying simulated GX3-25s (changes act at once, no spin-up).

    Parameters
    ----------
    imu : SimulatedGX3, list of them, or None
        The unit(s) on the table (a batch: every unit turns with it; :meth:`mount` more later).
    max_rpm : float
        Speed limit of the table.
    placement_error_deg : float
        Sigma of a random mounting error drawn at every :meth:`set_tilt`
        (0: the tilt stage is exact).
    """

    model = "simulated rate table"
    simulated = True

    def __init__(self, imu=None, *, max_rpm: float = 1000.0, placement_error_deg: float = 0.0):
        self.imus = [] if imu is None else list(imu) if isinstance(imu, (list, tuple)) else [imu]
        self.max_rpm = float(max_rpm)
        self.placement_error_deg = float(placement_error_deg)
        self._lock = threading.Lock()
        self._rpm = 0.0
        self._direction = "ccw"
        self._roll = 0.0
        self._pitch = 0.0
        self._placement = None

    @property
    def imu(self):
        """The first unit on the table (None when empty)."""
        return self.imus[0] if self.imus else None

    def mount(self, imu):
        """Put ``imu`` on the table too (it follows the table from the next command)."""
        if all(imu is not u for u in self.imus):
            self.imus.append(imu)

    def _apply(self):
        if not self.imus:
            raise InputError("table", "no unit is mounted on the simulated rate table; mount() one first")
        for k, u in enumerate(self.imus):
            u.pose.set_table(self._roll, self._pitch, self._rpm, self._direction,
                             placement=self._placement[k] if self._placement else None)

    def set_rate(self, rpm: float, direction: str = "ccw") -> dict:
        self.validate(rpm=rpm, direction=direction, max_rpm=self.max_rpm)
        with self._lock:
            self._rpm, self._direction = float(rpm), direction
            self._apply()
        return self.state()

    def set_tilt(self, roll_deg: float, pitch_deg: float) -> dict:
        self.validate(roll_deg=roll_deg, pitch_deg=pitch_deg)
        with self._lock:
            self._roll, self._pitch = float(roll_deg), float(pitch_deg)
            if self.placement_error_deg > 0 and self.imus:
                from ..core import sim as coresim  # lazy: scipy is slow to import

                # each unit sits in its own bracket: its own mounting error
                self._placement = [coresim._small_rotation(u._rng_place, np.deg2rad(self.placement_error_deg))
                                   for u in self.imus]
            self._apply()
        return self.state()

    def set_case(self, roll_deg: float, pitch_deg: float, rpm: float, direction: str) -> dict:
        """One rate-table case at once (tilt, then rate)."""
        self.validate(rpm=rpm, direction=direction, roll_deg=roll_deg, pitch_deg=pitch_deg, max_rpm=self.max_rpm)
        with self._lock:
            self._roll, self._pitch, self._rpm, self._direction = float(roll_deg), float(pitch_deg), float(rpm), direction
            self._apply()
        return self.state()

    def state(self) -> dict:
        with self._lock:
            mounted = bool(self.imus) and all(u.pose.state().get("mount") == "table" for u in self.imus)
            return {"rpm": self._rpm, "direction": self._direction, "roll_deg": self._roll,
                    "pitch_deg": self._pitch, "moving": self._rpm > 0, "settled": True,
                    "rate_rad_s": 2.0 * np.pi * self._rpm / 60.0, "unit_on_table": bool(mounted),
                    "units": len(self.imus)}

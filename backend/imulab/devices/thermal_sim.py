"""The thermal side of a simulated IMU: the air around it, the lags to its case and die, the bias it causes.

Shared by the simulated 3DM-GX3-25 (:class:`~imulab.devices.simulators.SimulatedGX3`)
and the IMU instances of a simulated flight controller
(:class:`~imulab.devices.sim_fc.SimulatedFlightController`). A
:class:`~imulab.devices.chamber.SimulatedChamber` sets each lag's
:attr:`ThermalLag.ambient` to its air and :attr:`ThermalLag.speed` to its
speed-up; the error model is :class:`imulab.core.sim.ThermalModel`.
"""

from __future__ import annotations

import math

import numpy as np

from ..core import sim as coresim

__all__ = ["ThermalLag", "apply_thermal"]


class ThermalLag:
    """Case and die temperatures of one unit following its air through two first-order lags.

    ``case' = (air - case) / tau_case_s`` and ``die' = (case - die) / tau_sensor_s``
    (the time constants of ``model``), stepped at most ``h_max`` s of clock time
    with the exact factor ``1 - exp(-h speed / tau)`` and the air sampled
    mid-step (the air changes slowly: ramps of a few C per minute).

    Parameters
    ----------
    model : ThermalModel
        Its ``tau_case_s`` and ``tau_sensor_s``.
    t0 : float
        Clock time of the start (power-up).
    start_c : float
        Air, case and die temperature at ``t0``.
    """

    h_max = 0.05

    def __init__(self, model: coresim.ThermalModel, t0: float, start_c: float = 25.0):
        self.model = model
        c0 = float(start_c)
        #: Air temperature around the unit, C, as a function of clock time.
        self.ambient = lambda t, _c=c0: _c
        #: Thermal seconds per clock second (a simulated chamber speeds its runs up).
        self.speed = 1.0
        self._t, self._case, self._die = [float(t0)], [c0], [c0]

    def at(self, t_clock) -> tuple[np.ndarray, np.ndarray]:
        """Case and die temperatures (C) at clock times ``t_clock`` (advancing the lags as needed)."""
        t = np.atleast_1d(np.asarray(t_clock, dtype=float))
        tm = self.model
        end = float(t.max())
        tt, cc, dd = self._t, self._case, self._die
        while tt[-1] < end:
            h = min(self.h_max, end - tt[-1])
            air = float(self.ambient(tt[-1] + h / 2))
            ks = h * self.speed
            case = cc[-1] + (air - cc[-1]) * (1.0 - math.exp(-ks / tm.tau_case_s))
            die = dd[-1] + (case - dd[-1]) * (1.0 - math.exp(-ks / tm.tau_sensor_s))
            tt.append(tt[-1] + h)
            cc.append(case)
            dd.append(die)
        if len(tt) > 20000:  # keep the last ~10 min of clock time
            del tt[:-10000], cc[:-10000], dd[:-10000]
        ta = np.asarray(tt)
        return np.interp(t, ta, np.asarray(cc)), np.interp(t, ta, np.asarray(dd))


def apply_thermal(model: coresim.ImuModel, thermal: coresim.ThermalModel, die_c, a, g, f, w):
    """Accel and gyro samples with the thermal errors at die temperatures ``die_c`` added.

    ``a + db_a(T) + s_a(T) (M_a f)`` and ``g + db_g(T) + s_g(T) (M_g w)``
    (:meth:`ThermalModel.offsets`, :meth:`ThermalModel.scale_change`); all (n, 3).
    """
    da, dg = thermal.offsets(die_c)
    sa, sg = thermal.scale_change(die_c)
    return a + da + sa * (f @ model.accel.matrix.T), g + dg + sg * (w @ model.gyro.matrix.T)

"""The fit's RK4 step, chosen from the data's sample time and the wire's time constants.

A step finer than the data needs costs time and buys nothing: the input is held
over each sample interval, so one RK4 step per sample resolves the input; the
wire's temperature relaxes with the thermal time constant
τ = ρ c V / (h(T_amb) A_s); RK4's local error is O((h/τ)⁵), and h = τ/20 keeps the
global error in T far below a sensor's noise. At high voltage the integration also
needs the stability / resolution bound of :func:`sma_casadi.stepsize.step_bound`
(the thermal eigenvalue at the hottest steady state, and σ±/2 per step of the
temperature change). The automatic step is the shortest of the three:

    max_step = min(sample time, τ/20, step_bound(params, largest voltage))

Accuracy check (documented in ``docs/identification.md`` and tested in
``tests/test_identification_report.py``): fitting the same logs with this step and
with half of it gives estimates that differ by a small fraction of their std.
"""

from __future__ import annotations

import math

import numpy as np

from sma_casadi.parameters import Parameters
from sma_casadi.stepsize import step_bound

__all__ = ["auto_max_step", "thermal_time_constant", "STEPS_PER_TIME_CONSTANT"]

#: RK4 steps per thermal time constant (at least).
STEPS_PER_TIME_CONSTANT = 20.0


def thermal_time_constant(params: Parameters) -> float:
    """τ = ρ c V / (h(T_amb) A_s) [s], the wire's thermal time constant at ambient.

    Parameters
    ----------
    params : Parameters
        The wire.

    Returns
    -------
    float
        ``inf`` when the wire loses no heat at ambient.

    Examples
    --------
    >>> from sma_casadi import preset
    >>> 0.1 < thermal_time_constant(preset("paper")) < 2.0
    True
    """
    if not float(params.convection(params.ambient_temperature)) * params.surface_area > 0:
        return math.inf
    return params.thermal_time_constant(params.ambient_temperature)


def auto_max_step(params: Parameters, times, voltages) -> float:
    """The automatic RK4 step of a fit (module docstring).

    Parameters
    ----------
    params : Parameters
        The start parameters (the bound is evaluated there).
    times : list of ndarray
        Sample times of every log [s].
    voltages : list of ndarray
        Voltage of every log [V].

    Returns
    -------
    float
        [s], > 0.
    """
    intervals = [np.diff(np.asarray(t, dtype=float)) for t in times]
    intervals = [d[d > 0] for d in intervals if len(d)]
    sample = min((float(np.median(d)) for d in intervals if len(d)), default=math.inf)
    vmax = max((float(np.max(np.abs(v))) for v in voltages if len(v)), default=0.0)
    step = min(sample, thermal_time_constant(params) / STEPS_PER_TIME_CONSTANT,
               step_bound(params, vmax))
    if not (math.isfinite(step) and step > 0):
        step = 1e-3
    return step

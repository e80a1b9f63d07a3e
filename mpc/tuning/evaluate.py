"""Exact re-simulation of gains: what the autotuner accepts results on.

The optimiser sees a smoothed controller and a coarse plant integration; every
candidate is re-simulated here with the exact controller on the default
simulation (1 ms RK4 steps), over every tuning scenario.
"""

from __future__ import annotations

import math

import numpy as np

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.parameters import Parameters

from .kinds import gains_from_vector, make_controller
from .scenarios import tuning_scenarios
from .settings import TuningSettings

__all__ = ["evaluate_gains", "exact_objective"]


def evaluate_gains(kind: str, gains, params: Parameters, settings: TuningSettings):
    """Exact re-simulation: the unsmoothed controller on the default simulation.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains
    params : Parameters
        The model (the scenarios' perturbed wires derive from it).
    settings : TuningSettings

    Returns
    -------
    (objective, max_temperature_C, runs)
        The objective as the optimiser defines it but with the exact controller,
        |e| instead of its smoothed form and 1 ms RK4 steps; the largest
        temperature over all scenarios; one :class:`ClosedLoopResult` per scenario.
    """
    limits = settings.limits(params)
    total, hottest, runs = 0.0, -np.inf, []
    for scenario in tuning_scenarios(params, settings):
        run = run_closed_loop(make_controller(kind, gains, limits), scenario.params,
                              scenario.reference,
                              ClosedLoopSettings(sample_time=settings.sample_time,
                                                 duration=scenario.duration))
        error = run.error
        cost = np.mean(error**2) if settings.objective == "ise" else np.mean(np.abs(error))
        total += float(cost + settings.effort_weight * np.mean((run.voltage / settings.vmax)**2))
        hottest = max(hottest, float(np.max(run.temperature)))
        runs.append(run)
    return total, hottest, runs


def exact_objective(kind: str, gain_vector, params: Parameters, settings: TuningSettings,
                    penalty: float = 10.0) -> float:
    """Exact objective plus ``penalty`` × (overshoot of tmax in °C)², for derivative-free search.

    Negative gains return +inf. This is the function the Nelder–Mead baseline of
    ``benchmarks/tune_speed.py`` minimises.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gain_vector : array_like
    params : Parameters
    settings : TuningSettings
    penalty : float
        Weight of the squared overshoot [objective unit / °C²].

    Returns
    -------
    float
        The objective of :func:`evaluate_gains` plus the penalty; ``inf`` for a
        negative gain.
    """
    if np.any(np.asarray(gain_vector) < 0):
        return math.inf
    value, hottest, _ = evaluate_gains(kind, gains_from_vector(kind, gain_vector), params,
                                       settings)
    return value + penalty * max(0.0, hottest - settings.tmax) ** 2

"""Settings of the whole-run optimal control, and those the full benchmark uses per period."""

from __future__ import annotations

from dataclasses import dataclass, field

from sma_casadi.model import ModelSettings
from sma_casadi.parameters import Parameters

from ..nmpc.guides import cooling_time_constant

__all__ = ["OracleSettings", "settings_for_period"]


@dataclass(frozen=True)
class OracleSettings:
    """How the whole-run optimal control is transcribed and solved.

    Parameters
    ----------
    window_intervals : int
        Most input blocks over the metrics window (the last period).
    lead_intervals : int
        Most input blocks before the window.
    max_iter : int
        Ipopt iteration limit.
    tolerance : float
        Ipopt tolerance.
    max_preview : int
        Unused (the harness now gives the whole run to ``prepare``); kept for
        compatibility.
    model : ModelSettings
        Numerical settings of the model *optimised*: its heating/cooling switch
        width ε is 0.5 °C/s here; the plant's own switch (0.01 °C/s) makes Ipopt
        crawl. The solution is played back, and its RMSE reported, on the exact plant.
    substeps : int or None
        RK4 steps per sample of the model *optimised* (None: the plant's, 10 at
        10 ms); fewer keep long runs tractable, the playback is on the exact plant.
    hessian : {"exact", "limited-memory"}
        Ipopt's Hessian (limited-memory is cheaper per iteration on long runs).
    lead_time : float or None
        Optimise only the last ``lead_time`` seconds before the window; before them
        the initial guess's input is replayed (None: optimise the whole run). The
        state at the window's start is what matters, and a few thermal time
        constants suffice to reach any state; restricting the search keeps the
        input feasible and the playback exact, at a fraction of the cost.
    mu_init : tuple of float
        Ipopt's initial barrier parameter: Ipopt runs once from the guess with each,
        and the best played-back result is kept if it beats the initial guess
        (Ipopt's default is 0.1). The guess is a good feasible run, and a small
        value keeps the first iterates near it; which value finds the better local
        optimum differs from run to run (docs/nmpc.md, "Oracle"), so all are tried
        (the time adds up).
    lead_weight : float
        Weight of the squared error over the optimised part before the window,
        relative to the window's (attempts are still kept, and compared with the
        guess, by the window's RMSE: the oracle is never worse than its guess on the
        benchmark's metric). 1 (the default): the oracle tracks the whole
        optimised run, as a controller does. 0: only the window counts, a strict
        bound on the benchmark's metric, but not what the wire allows while it
        tracks: it may arrive at the window's start from the other side of the
        hysteresis, on an inner branch no tracking controller reaches
        (docs/nmpc.md, "Oracle").
    verbose : bool
        Print Ipopt's iterations.
    """

    window_intervals: int = 2000
    lead_intervals: int = 400
    max_iter: int = 150
    tolerance: float = 1e-8
    max_preview: int = 40001
    model: ModelSettings = field(default_factory=lambda: ModelSettings(switch_smoothing=0.5))
    substeps: int | None = None
    hessian: str = "exact"
    lead_time: float | None = None
    mu_init: tuple = (1e-5, 1e-3)
    lead_weight: float = 1.0
    verbose: bool = False


def settings_for_period(period: float, params: Parameters,
                        lead_weight: float = 1.0) -> OracleSettings:
    """The settings the full benchmark uses for a sinusoid of this period.

    Ipopt optimises a model with 2 RK4 steps per sample (the playback is on the exact
    plant) over the window and max(one period, 5 cooling time constants) before it
    (enough to reach any state; the guess's input is replayed before them). Periods
    up to 10 s: exact Hessian on one block per sample, up to 600 iterations at
    periods ≤ 2 s, 300 above. Slower runs: coarser blocks and a limited-memory
    Hessian keep Ipopt to about a minute per attempt (docs/nmpc.md, "Oracle").

    Parameters
    ----------
    period : float
        [s].
    params : Parameters
        The plant (its cooling time constant sets the lead-in).
    lead_weight : float
        See :class:`OracleSettings` (0: the ``oracle_window`` of the full benchmark).

    Returns
    -------
    OracleSettings
    """
    lead = max(period, 5 * cooling_time_constant(params))
    if period > 10.0:
        return OracleSettings(max_iter=100, substeps=2, window_intervals=500,
                              lead_intervals=100, hessian="limited-memory", lead_time=lead,
                              lead_weight=lead_weight)
    return OracleSettings(max_iter=600 if period <= 2.0 else 300, substeps=2,
                          window_intervals=1000, lead_time=lead, lead_weight=lead_weight)

"""``fit``: multi-experiment, multi-start weighted least squares with exact Jacobians.

The one entry point; it wires the three stages together:

1. problem — :class:`~identification.problem.FitProblem` (logs, unknowns, residuals);
2. solve — :func:`~identification.single_shooting.solve_single_shooting` or
   :func:`~identification.multiple_shooting.solve_multiple_shooting`, each
   returning a :class:`~identification.solution.FitSolution`;
3. result — :meth:`FitResult.from_solution <identification.result.FitResult.from_solution>`
   (Fisher uncertainty, at-bound flags, FIT.json).
"""

from __future__ import annotations

import time as _time

from sma_casadi.data import load_logs
from sma_casadi.parameters import Parameters, preset

from .inputs import FitInputError, parse_names
from .multiple_shooting import solve_multiple_shooting
from .problem import FitProblem
from .result import FitResult
from .settings import FitSettings
from .single_shooting import solve, solve_single_shooting

__all__ = ["fit", "load_logs", "solve"]


def fit(logs, estimate, base: Parameters | None = None, settings: FitSettings | None = None,
        supply: float | None = None) -> FitResult:
    """Fit canonical parameters to one or many experiment logs.

    Parameters
    ----------
    logs : iterable of str, Path or ExperimentLog
        Experiments fitted together (same parameters, own initial state and offsets).
    estimate : str or list of str
        Canonical names to estimate (``"h0,h2,mu_plus"`` or a list); all others
        stay at their ``base`` value.
    base : Parameters, optional
        Fixed values and start of the estimated ones (default the ``paper`` preset).
    settings : FitSettings, optional
        Channels, noise, offsets, bounds, starts, tolerances (see :class:`FitSettings`).
    supply : float, optional
        PWM supply [V] for logs that give ``duty`` instead of ``voltage_V``.

    Returns
    -------
    FitResult
        Also when the solver fails (``status == "failed"`` and ``message`` says why).

    Raises
    ------
    InputError
        Bad logs, unknown names or channels, bounds excluding the start.
    """
    started = _time.perf_counter()
    settings = settings or FitSettings()
    base = base or preset("paper")
    estimate = parse_names(estimate)
    if settings.starts < 1:
        raise FitInputError(f"--starts must be at least 1, got {settings.starts}")
    problem = FitProblem(load_logs(logs, supply), estimate, base, settings)
    solver = solve_multiple_shooting if settings.multiple_shooting else solve_single_shooting
    solution = solver(problem, settings)
    return FitResult.from_solution(problem, solution, wall_time=_time.perf_counter() - started)

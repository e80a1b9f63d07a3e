"""``fit``: multi-experiment, multi-start weighted least squares with exact Jacobians."""

from __future__ import annotations

import math
import time as _time
from pathlib import Path

import numpy as np

from sma_casadi.data import ExperimentLog, read_log
from sma_casadi.frames import is_dataframe
from sma_casadi.parameters import Parameters, preset

from .lm import SolverResult, levenberg_marquardt
from .multistart import start_points
from .problem import FitInputError, FitProblem
from .result import FitResult
from .settings import FitSettings
from .uncertainty import fisher_uncertainty

__all__ = ["fit", "load_logs", "solve"]


def load_logs(logs, supply: float | None = None) -> list[ExperimentLog]:
    """Read logs given as paths (or pass :class:`ExperimentLog` objects through).

    Parameters
    ----------
    logs : iterable of str, Path, pandas.DataFrame or ExperimentLog
    supply : float, optional
        PWM supply voltage [V] for logs with a ``duty`` column.

    Returns
    -------
    list of ExperimentLog
    """
    if isinstance(logs, str | Path | ExperimentLog) or is_dataframe(logs):
        logs = [logs]
    out = []
    for log in logs:
        out.append(log if isinstance(log, ExperimentLog)
                   else read_log(log, supply=supply, require_measurement=True))
    return out


def _residual_function(problem: FitProblem, sigma: dict):
    weights = problem.weights(sigma)

    def fun(u, jacobian):
        if jacobian:
            r, jac = problem.raw_residuals(u, jacobian=True)
            return r * weights, jac * weights[:, None]
        return problem.raw_residuals(u) * weights

    return fun


def solve(problem: FitProblem, u0, sigma: dict, settings: FitSettings, fixed=None,
          label: str = "") -> SolverResult:
    """Run the bounded Levenberg–Marquardt on ``problem`` with channel noise ``sigma``.

    Parameters
    ----------
    problem : FitProblem
    u0 : ndarray
        Start unknowns.
    sigma : dict of str to float
        Noise per fitted channel (weights 1/σ).
    settings : FitSettings
    fixed : array_like of bool, optional
        Unknowns held at their start value (profile likelihood).
    label : str
        Prefix of progress messages.

    Returns
    -------
    SolverResult
    """
    def report(iteration, cost, lam):
        settings.report(f"{label}iteration {iteration:3d}  cost {cost:.6g}  lambda {lam:.2g}")

    return levenberg_marquardt(_residual_function(problem, sigma), u0, problem.lower,
                               problem.upper, fixed=fixed, max_iterations=settings.max_iterations,
                               ftol=settings.ftol, xtol=settings.xtol, gtol=settings.gtol,
                               valid=problem.is_valid, report=report)


def _estimated_sigma(problem: FitProblem, u, given: dict) -> dict:
    r = problem.raw_residuals(u)
    counts = problem.channel_counts()
    total = sum(counts.values())
    sigma = {}
    for c in problem.channels:
        if c in given:
            sigma[c] = float(given[c])
            continue
        res = np.concatenate([r[sl] for _, ch, sl in problem.layout if ch == c])
        dof = max(counts[c] - problem.n_unknowns * counts[c] / total, 1.0)
        scale = max((float(np.ptp(v)) for e in problem.experiments
                     for ch, (_, v) in e.measured.items() if ch == c), default=1.0)
        sigma[c] = max(math.sqrt(float(res @ res) / dof), 1e-9 * max(scale, 1e-3))
    return sigma


def fit(logs, estimate, base: Parameters | None = None, settings: FitSettings | None = None,
        supply: float | None = None) -> FitResult:
    """Fit canonical parameters to one or many experiment logs.

    Parameters
    ----------
    logs : iterable of str, Path, pandas.DataFrame or ExperimentLog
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
    from .problem import parse_names

    started = _time.perf_counter()
    settings = settings or FitSettings()
    base = base or preset("paper")
    estimate = parse_names(estimate)
    if settings.starts < 1:
        raise FitInputError(f"--starts must be at least 1, got {settings.starts}")
    problem = FitProblem(load_logs(logs, supply), estimate, base, settings)
    if settings.multiple_shooting:
        from .shooting import fit_multiple_shooting

        return fit_multiple_shooting(problem, settings, started)
    sigma0 = {c: float(settings.sigma.get(c, s)) for c, s in problem.data_noise().items()}
    starts = start_points(problem, settings.starts, settings.seed)
    runs: list[SolverResult] = []
    for k, u0 in enumerate(starts):
        label = f"start {k + 1}/{len(starts)}: " if len(starts) > 1 else ""
        if len(starts) > 1:
            settings.report(f"start {k + 1}/{len(starts)}")
        runs.append(solve(problem, u0, sigma0, settings, label=label))
    ok = [r for r in runs if r.status != "failed" and math.isfinite(r.cost)]
    if not ok:
        return FitResult.failed(problem, runs[0].message, starts=len(starts),
                                wall_time=_time.perf_counter() - started)
    best = min(ok, key=lambda r: r.cost)
    tol = settings.start_tolerance * max(1.0, abs(best.cost))
    reached = sum(1 for r in ok if r.cost <= best.cost + tol)
    start_costs = [r.cost if math.isfinite(r.cost) else None for r in runs]
    sigma = sigma0
    result = best
    iterations = best.iterations
    if any(c not in settings.sigma for c in problem.channels):
        for round_ in range(settings.sigma_rounds):
            new_sigma = _estimated_sigma(problem, result.u, settings.sigma)
            change = max(abs(new_sigma[c] / sigma[c] - 1.0) for c in problem.channels)
            sigma = new_sigma
            if change < 0.02 and round_ > 0:
                break
            settings.report("noise " + ", ".join(f"{c}={s:.3g}" for c, s in sigma.items())
                            + ": refitting")
            again = solve(problem, result.u, sigma, settings, label="reweighted: ")
            if again.status == "failed":
                break
            result = again
            iterations += again.iterations
            if change < 0.02:
                break
        # final weights and Jacobian consistent with the reported sigma
        r, jac = _residual_function(problem, sigma)(result.u, True)
        result = SolverResult(result.u, 0.5 * float(r @ r), result.iterations, result.status,
                              result.message, r, jac)
    u = result.u
    n_z = problem.n_z
    values = problem.scale * u[:n_z]
    width = problem.upper[:n_z] - problem.lower[:n_z]
    at_bound = [bool(u[j] - problem.lower[j] <= 1e-7 * width[j]
                     or problem.upper[j] - u[j] <= 1e-7 * width[j]) for j in range(n_z)]
    unc = fisher_uncertainty(result.jacobian, problem.estimate, problem.scale, values, at_bound,
                             problem.channels,
                             correlation_threshold=settings.correlation_threshold,
                             condition_threshold=settings.condition_threshold)
    return FitResult(problem=problem, u=u, status=result.status, message=result.message,
                     cost=result.cost, iterations=iterations, sigma=sigma, uncertainty=unc,
                     at_bound=at_bound, starts={"n": len(starts), "reached_best": reached,
                                                "costs": start_costs},
                     wall_time=_time.perf_counter() - started)

"""Single shooting: multi-start bounded Levenberg–Marquardt with noise re-weighting.

Each start (:func:`~identification.multistart.start_points`) is solved by the
bounded Levenberg–Marquardt (:mod:`identification.lm`) on the weighted
residuals over the whole logs; the best start is then re-weighted with the
noise estimated from its residuals (channels without a given σ) and re-solved,
until the noise changes by less than 2 %.
"""

from __future__ import annotations

import math

from sma_casadi.data import finite_or_none

from .lm import SolverResult, levenberg_marquardt
from .multistart import start_points
from .noise import estimated_sigma, initial_sigma, weighted_residuals
from .parallel_starts import run_starts
from .solution import FitSolution

__all__ = ["solve", "solve_single_shooting"]


def solve(problem, u0, sigma: dict, settings, fixed=None, label: str = "") -> SolverResult:
    """Run the bounded Levenberg–Marquardt on ``problem`` with channel noise ``sigma``.

    Parameters
    ----------
    problem : FitProblem
        The problem.
    u0 : ndarray
        Start unknowns.
    sigma : dict of str to float
        Noise per fitted channel (weights 1/σ).
    settings : FitSettings
        Iteration limit, tolerances and progress reporting.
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

    return levenberg_marquardt(weighted_residuals(problem, sigma), u0, problem.lower,
                               problem.upper, fixed=fixed, max_iterations=settings.max_iterations,
                               ftol=settings.ftol, xtol=settings.xtol, gtol=settings.gtol,
                               valid=problem.is_valid, report=report)


def solve_single_shooting(problem, settings) -> FitSolution:
    """Solve ``problem`` from ``settings.starts`` starts, then re-weight the best (module doc).

    Parameters
    ----------
    problem : FitProblem
        The problem.
    settings : FitSettings
        Starts, seed, noise, re-weighting rounds, tolerances.

    Returns
    -------
    FitSolution
        ``status == "failed"`` when no start gave a finite cost.
    """
    sigma0 = initial_sigma(problem, settings.sigma)
    starts = start_points(problem, settings.starts, settings.seed)
    runs: list[SolverResult] = []
    if settings.jobs > 1 and len(starts) > 1:
        runs = run_starts(problem, starts, sigma0, settings, solve)
    for k, u0 in enumerate(starts if not runs else []):
        label = f"start {k + 1}/{len(starts)}: " if len(starts) > 1 else ""
        if len(starts) > 1:
            settings.report(f"start {k + 1}/{len(starts)}")
        runs.append(solve(problem, u0, sigma0, settings, label=label))
    ok = [r for r in runs if r.status != "failed" and math.isfinite(r.cost)]
    start_runs = [{"start": k + 1, "cost": finite_or_none(r.cost),
                   "iterations": int(r.iterations), "status": r.status, "message": r.message}
                  for k, r in enumerate(runs)]
    if not ok:
        return FitSolution("failed", runs[0].message, None, math.nan, 0, {}, None,
                           starts=len(starts), reached_best=0, start_costs=[None] * len(starts),
                           start_runs=start_runs)
    best = min(ok, key=lambda r: r.cost)
    tol = settings.start_tolerance * max(1.0, abs(best.cost))
    reached = sum(1 for r in ok if r.cost <= best.cost + tol)
    start_costs = [finite_or_none(r.cost) for r in runs]
    sigma = sigma0
    result = best
    iterations = best.iterations
    cost, jacobian = best.cost, best.jacobian
    if jacobian.shape[0] == 0:          # a worker's start: re-evaluate at its optimum
        r, jacobian = weighted_residuals(problem, sigma0)(best.u, True)
        cost = 0.5 * float(r @ r)
    if any(c not in settings.sigma for c in problem.channels):
        for round_ in range(settings.sigma_rounds):
            new_sigma = estimated_sigma(problem, result.u, settings.sigma)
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
        r, jacobian = weighted_residuals(problem, sigma)(result.u, True)
        cost = 0.5 * float(r @ r)
    return FitSolution(result.status, result.message, result.u, cost, iterations, sigma,
                       jacobian, starts=len(starts), reached_best=reached,
                       start_costs=start_costs, start_runs=start_runs)

"""The starts of a multi-start fit on the executor seam (``FitSettings.jobs`` > 1).

Each start is one small picklable task: the logs, the estimated names, the base
parameters, the settings (without callables), the start vector and the noise. A
worker builds the :class:`~identification.problem.FitProblem` once per fit and
process (:func:`sma_casadi.parallel.worker_cache`, keyed by a token of the fit;
the compiled model functions are cached per process too) and runs the same
Levenberg–Marquardt from the same start as the serial loop, so the results are
the same bit for bit; only the wall time changes. It pays when a start takes
longer than a worker's start-up and compilation (about a second): long logs,
many starts, several free cores.
"""

from __future__ import annotations

import uuid
from dataclasses import replace

import numpy as np

from sma_casadi.parallel import make_executor, run_tasks, worker_cache

from .lm import SolverResult

__all__ = ["run_starts", "run_start"]


def run_start(task: dict) -> dict:
    """Solve one start (module-level: pickled by reference into a worker).

    Parameters
    ----------
    task : dict
        ``{"key", "token", "logs", "estimate", "base", "settings", "u0", "sigma", "solve"}``;
        ``solve`` is :func:`identification.single_shooting.solve` (a module-level
        function, pickled by reference).

    Returns
    -------
    dict
        ``{"u", "cost", "iterations", "status", "message"}`` (JSON-ready).
    """
    from .problem import FitProblem

    solve = task["solve"]
    settings = task["settings"]
    problem = worker_cache(("fit problem", task["token"]), lambda: FitProblem(
        task["logs"], task["estimate"], task["base"], settings))
    res = solve(problem, np.asarray(task["u0"], dtype=float), task["sigma"], settings)
    return {"u": np.asarray(res.u, dtype=float).tolist(), "cost": float(res.cost),
            "iterations": int(res.iterations), "status": res.status, "message": res.message}


def run_starts(problem, starts: list, sigma: dict, settings, solve) -> list[SolverResult]:
    """Solve every start on ``make_executor(settings.jobs)``; results in start order.

    Parameters
    ----------
    problem : FitProblem
        The problem (its logs, names, base and settings are sent to the workers).
    starts : list of ndarray
        Start vectors.
    sigma : dict of str to float
        Noise per channel of the weights.
    settings : FitSettings
        ``jobs`` worker processes; progress is reported per finished start.
    solve : callable
        :func:`identification.single_shooting.solve`.

    Returns
    -------
    list of SolverResult
        Residuals and Jacobian are not sent back: they are empty arrays (the
        caller re-evaluates the best start).
    """
    plain = replace(settings, progress=None, verbose=False, jobs=1, threads=1)
    token = uuid.uuid4().hex
    tasks = [{"key": f"start {k + 1}", "token": token, "logs": problem.logs,
              "estimate": list(problem.estimate), "base": problem.base, "settings": plain,
              "u0": np.asarray(u0, dtype=float).tolist(), "sigma": dict(sigma),
              "solve": solve}
             for k, u0 in enumerate(starts)]
    with make_executor(min(settings.jobs, len(tasks))) as executor:
        rows = run_tasks(tasks, run_start, executor, progress=settings.verbose,
                         desc="starts")
    return [SolverResult(np.asarray(r["u"], dtype=float), float(r["cost"]), r["iterations"],
                         r["status"], r["message"], np.zeros(0),
                         np.zeros((0, problem.n_unknowns))) for r in rows]

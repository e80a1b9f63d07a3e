"""The autotuner's driver: solve a tuning problem, verify, restart (:func:`tune_gains`).

Only the optimiser sees a smoothed controller (softplus saturations and
anti-windup, ``ControllerLimits.smoothing``) and a coarser plant integration
(``TuningSettings.substeps``). Each round's best iterates are re-simulated with
the exact controller on the default simulation (:mod:`mpc.tuning.evaluate`);
the result is accepted only if it respects tmax there and beats the start
there, otherwise :class:`~mpc.tuning.result.TuningFailed` is raised. Rounds
restart from the best verified gains while they still help, and re-solve with
a wider temperature margin if the exact run overshoots tmax.
"""

from __future__ import annotations

import time as _time
import weakref
from dataclasses import dataclass

import numpy as np

from sma_casadi.errors import InputError
from sma_casadi.parameters import Parameters
from sma_casadi.tuning_rules import default_gains

from .evaluate import evaluate_gains
from .ipopt import solve_ipopt
from .kinds import CONTROLLER_KINDS, gains_from_vector
from .lm import LevenbergMarquardt
from .problem import TuningProblem
from .result import TuningFailed, TuningResult
from .scaling import GainScaling
from .settings import TuningSettings

__all__ = ["best_feasible", "solve_problem", "tune_gains"]


def solve_problem(problem: TuningProblem, q0, max_iter: int, verbose: bool,
                  candidates: int = 3, mu_strategy: str | None = None):
    """Run the settings' solver (Levenberg–Marquardt or Ipopt) on a problem from ``q0``.

    Parameters
    ----------
    problem : TuningProblem
    q0 : array_like
        Start (decision variables).
    max_iter : int
    verbose : bool
        Print the solver's iterations.
    candidates : int
        How many distinct feasible iterates to return.
    mu_strategy : str, optional
        Overrides ``settings.mu_strategy`` (Ipopt only).

    Returns
    -------
    (list of (q, smoothed objective), status, iterations)
        Up to ``candidates`` distinct iterates that satisfy the smoothed
        temperature constraint, best first (the final one included).
    """
    if problem.settings.solver == "levenberg-marquardt":
        iterates, status, iterations = _levenberg_marquardt(problem).solve(
            q0, max_iter, problem.settings.stall_iterations,
            progress=print if verbose else None)
    else:
        iterates, status, iterations = solve_ipopt(problem, q0, max_iter, verbose, mu_strategy)
    return best_feasible(iterates, problem.temperature_bound, candidates), status, iterations


#: one Levenberg–Marquardt per problem (its Jacobian Functions are built once)
_LM_SOLVERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _levenberg_marquardt(problem: TuningProblem) -> LevenbergMarquardt:
    if problem not in _LM_SOLVERS:
        _LM_SOLVERS[problem] = LevenbergMarquardt(problem)
    return _LM_SOLVERS[problem]


def best_feasible(iterates, bound: float, candidates: int):
    """Up to ``candidates`` distinct (q, objective) with T ≤ bound, best first.

    Parameters
    ----------
    iterates : list of (ndarray, float, float)
        ``(q, objective, hottest)`` of a solver's iterates.
    bound : float
        Temperature bound [°C] (with a tolerance of 10⁻⁶).
    candidates : int
        At most this many, each at least 10⁻⁶ away from the others (max-norm).

    Returns
    -------
    list of (ndarray, float)
    """
    feasible = [(x, f) for x, f, g in iterates if np.isfinite(f) and g <= bound + 1e-6]
    feasible.sort(key=lambda item: item[1])
    chosen = []
    for x, f in feasible:
        if all(np.max(np.abs(x - y)) > 1e-6 for y, _ in chosen):
            chosen.append((x, f))
        if len(chosen) == candidates:
            break
    return chosen


def tune_gains(kind: str, params: Parameters, settings: TuningSettings | None = None,
               initial_gains=None, start: str | None = None, progress=print) -> TuningResult:
    """Tune PID or cascade gains on the model by trajectory optimisation.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    params : Parameters
        The model to tune on.
    settings : TuningSettings, optional
    initial_gains : PIDGains or CascadeGains, optional
        Start of the optimisation; default the SIMC rule of
        :func:`sma_casadi.tuning_rules.default_gains` (``start="simc"``).
    start : str, optional
        Name of the start in the result (default ``"simc"`` or ``"given"``).
    progress : callable or None
        Called with one line per phase.

    Returns
    -------
    TuningResult

    Raises
    ------
    InputError
        Unknown controller or infeasible settings (e.g. tmax below ambient).
    TuningFailed
        The solver failed, or the exact re-simulation of its gains violates tmax or
        does not beat the start (the problem is flat in places: no garbage is returned).
        A start whose exact run goes above tmax is not a bar to beat: any result
        below tmax is kept, even with a higher objective
        (:attr:`TuningResult.start_breaks_tmax`; the summary says so).
    """
    settings = (settings or TuningSettings()).validate(params)
    if kind not in CONTROLLER_KINDS:
        raise InputError(f"unknown controller {kind!r}: expected pid or cascade")
    say = progress or (lambda *_: None)
    name = settings.solver if settings.solver != "ipopt" else f"ipopt ({settings.hessian})"
    clock = _time.perf_counter()
    simc = default_gains(kind, params, settings.limits(params))
    if initial_gains is None:
        initial_gains, start = simc, start or "simc"
    else:
        start = start or "given"
    scaling = GainScaling.around(simc, settings.gain_range)
    q0 = scaling.variables(initial_gains.to_vector())
    initial_objective, initial_hottest, initial_runs = evaluate_gains(kind, initial_gains,
                                                                      params, settings)
    say(f"tune {kind} from {start}: exact objective {initial_objective:.5g}, "
        f"max T {initial_hottest:.1f} °C")
    margin = settings.temperature_margin
    q, best, total_iterations, problem = q0, None, 0, None
    rounds, idle = 0, 0
    # restarts alternate the barrier strategy: on this rugged landscape the two take
    # different paths, and a path that stalls for one often goes on for the other
    strategies = (settings.mu_strategy,
                  "adaptive" if settings.mu_strategy == "monotone" else "monotone")
    while rounds <= settings.restarts:
        if problem is None or problem.temperature_bound != settings.tmax - margin:
            problem = TuningProblem(kind, params, settings, scaling, margin)
            say(f"  {name} on {len(problem.scenarios)} scenario(s), "
                f"{sum(s.samples(settings.sample_time) for s in problem.scenarios)} samples, "
                f"{problem.constraint_expr.numel()} temperature constraints, T ≤ "
                f"{problem.temperature_bound:.2f} °C")
        candidates, status, iterations = solve_problem(problem, q, settings.max_iter,
                                                       settings.verbose,
                                                       mu_strategy=strategies[rounds % 2])
        total_iterations += iterations
        if not candidates:
            if best is not None:
                break
            raise TuningFailed(f"tuning {kind} from start {start!r}: {name} ({status}) found no "
                               "gains that respect the temperature constraint")
        verified = [_verify(kind, q_c, f_c, scaling, params, settings) for q_c, f_c in candidates]
        # best exact objective among those below tmax, else the coolest
        verified.sort(key=lambda v: (v.hottest > settings.tmax,
                                     v.objective if v.hottest <= settings.tmax else v.hottest))
        found = verified[0]
        say(f"  {name}: {status} after {iterations} iterations; best of {len(verified)} "
            f"verified iterate(s): exact objective {found.objective:.5g}, "
            f"max T {found.hottest:.2f} °C")
        if found.hottest > settings.tmax:
            if best is not None or margin > settings.temperature_margin + 10:
                break
            margin += found.hottest - settings.tmax + 0.1
            say(f"  exact run overshoots tmax: re-solving with margin {margin:.2f} °C")
            q = found.q
            continue
        rounds += 1
        if best is not None and not found.objective < best.objective * (1 - 1e-3):
            idle += 1
            # restarts that no longer help: with Ipopt the next one takes the other
            # barrier strategy; Levenberg–Marquardt would repeat this round exactly
            if idle == (2 if settings.solver == "ipopt" else 1):
                break
        else:
            best, status_best, idle = found, status, 0
        q = best.q
        if rounds <= settings.restarts:
            say(f"  restarting {name}" + (f" ({strategies[rounds % 2]} barrier)"
                                          if settings.solver == "ipopt" else "")
                + " from the best verified gains")
    if best is None:
        best, status_best = found, status
    q, smoothed, gains, objective, hottest, runs = (best.q, best.smoothed, best.gains,
                                                    best.objective, best.hottest, best.runs)
    status, iterations = status_best, total_iterations
    result = TuningResult(
        controller=kind, gains=gains, initial_gains=initial_gains, start=start,
        objective=objective, initial_objective=initial_objective, smoothed_objective=smoothed,
        max_temperature_C=hottest, initial_max_temperature_C=initial_hottest, status=status,
        iterations=iterations, wall_time_s=_time.perf_counter() - clock, tmax=settings.tmax,
        solver=name,
        scenarios=[s.label for s in problem.scenarios],
        references=[getattr(r, "label", str(r)) for r in settings.references],
        runs=runs, initial_runs=initial_runs)
    _check(result, settings)
    return result


@dataclass
class _Verified:
    q: np.ndarray
    smoothed: float
    gains: object
    objective: float
    hottest: float
    runs: list


def _verify(kind, q, smoothed, scaling, params, settings) -> _Verified:
    q = np.clip(q, *scaling.bounds())  # Ipopt may step 1e-8 outside (bound_relax_factor)
    gains = gains_from_vector(kind, scaling.gains(q))
    return _Verified(q, smoothed, gains, *evaluate_gains(kind, gains, params, settings))


def _check(result: TuningResult, settings: TuningSettings) -> None:
    # Ipopt's own status is informative only: what counts is the exact re-simulation
    where = (f"tuning {result.controller} from start {result.start!r} ({result.solver}: "
             f"{result.status})")
    if not np.isfinite(result.objective):
        raise TuningFailed(f"{where}: the exact re-simulation is not finite", result)
    if result.max_temperature_C > settings.tmax:
        raise TuningFailed(f"{where}: the exact controller reaches {result.max_temperature_C:.2f}"
                           f" °C > tmax {settings.tmax:g} °C", result)
    start_feasible = result.initial_max_temperature_C <= settings.tmax
    if start_feasible and not result.objective < result.initial_objective:
        raise TuningFailed(f"{where}: no improvement on the exact re-simulation "
                           f"({result.objective:.5g} vs {result.initial_objective:.5g} at the "
                           "start; the problem is flat here)", result)

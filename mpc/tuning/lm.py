"""Bounded Levenberg–Marquardt on the tuning residuals, with windowed sensitivities.

The tuning objective is a sum of squares ‖r(q)‖² over the unrolled closed loop
(:class:`mpc.tuning.problem.TuningProblem`), with three or six decision variables and
thousands of residuals: the Jacobian J = ∂r/∂q costs one forward-mode sweep per
gain, and JᵀJ is a Gauss–Newton Hessian that is free once J is known. Each
iteration solves the damped, box-constrained step

    min ‖J d + r‖² + λ ‖D d‖²   s.t.  lower ≤ q + d ≤ upper,   D² = diag(JᵀJ),

evaluates the trial point once (one plain simulation), and updates λ from the
ratio of actual to predicted reduction (Nielsen's rule).

Temperature. While the iterate violates ``T ≤ bound`` the residuals include
√ρ · max(0, T_k − bound) for every sample (a quadratic penalty that drives it to
feasibility; ρ grows fourfold after every rejected trial point, as a quadratic
penalty alone settles slightly outside); once it is feasible, trial points that
are not are rejected (the feasible set is never left again), so the penalty is
inactive from then on.

Chaos. With aggressive gains the saturated loop limit-cycles irregularly and
the exact sensitivities of a 20 s run grow like e^{t/τ} (|J| of 10²⁸ and more
at the best gains found): the local gradient says nothing about the landscape
at the scale of a step. Hence J is computed through *windows*: the run is cut
into segments of ``TuningSettings.sensitivity_window`` seconds, each started
from the true run's state (so the residuals are exactly the run's), and the
sensitivities do not carry across segment boundaries — a truncated, bounded
Jacobian that describes how the gains change the error over the next window.
It is biased where slow effects matter (it may even point uphill), so the
solver keeps both models and switches after every failed trial point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from sma_casadi.optim import bounded_lm_step, nielsen_damping

__all__ = ["LevenbergMarquardt", "bounded_gauss_newton_step"]


def bounded_gauss_newton_step(jacobian, residual, q, lower, upper, damping):
    """The damped Gauss–Newton step within box bounds (small active-set loop).

    The ``"active-set"`` variant of :func:`sma_casadi.optim.bounded_lm_step`.

    Parameters
    ----------
    jacobian : ndarray, shape (m, n)
    residual : ndarray, shape (m,)
    q : ndarray, shape (n,)
        Current point, within the bounds.
    lower, upper : ndarray, shape (n,)
    damping : float
        λ; the damping matrix is λ·(diag(JᵀJ) + ε).

    Returns
    -------
    (step, predicted_reduction)
        ``step`` keeps ``q + step`` within the bounds; the predicted reduction of
        ‖r‖² by the linear model.
    """
    result = bounded_lm_step(jacobian, residual, q, lower, upper, damping, variant="active-set")
    return result.step, result.predicted


@dataclass
class _Point:
    q: np.ndarray
    rows: np.ndarray  # objective rows, then the unweighted penalty rows
    objective: float  # without the penalty
    hottest: float
    ends: np.ndarray  # segment start states of the true run
    jacobians: dict = field(default_factory=dict)  # windowed (bool) -> J, computed lazily


class LevenbergMarquardt:
    """Bounded Levenberg–Marquardt over a :class:`mpc.tuning.problem.TuningProblem`.

    Parameters
    ----------
    problem : TuningProblem
        Gives the residuals (true and windowed runs), the temperatures, the
        bounds of the decision variables and the temperature bound.
    penalty : float
        Initial ρ of the infeasible phase, relative to the start's objective
        [per °C² per sample].
    """

    def __init__(self, problem, penalty: float = 1.0):
        self.problem, self.penalty = problem, float(penalty)
        bound = problem.temperature_bound
        q, starts = problem.q, problem.window_starts
        self._objective_rows = problem.residual_expr.numel()
        true_rows = ca.vertcat(problem.residual_expr,
                               ca.fmax(0, problem.temperature_expr - bound))
        window_rows = ca.vertcat(problem.window_residual_expr,
                                 ca.fmax(0, problem.window_temperature_expr - bound))
        self._evaluate = ca.Function(
            "tuning_residuals", [q], [true_rows, problem.objective_expr,
                                      ca.mmax(problem.temperature_expr),
                                      problem.segment_ends_expr])
        # ∂r/∂q with the segment starts held: forward mode, one direction per gain
        self._window_jacobian = ca.Function("tuning_window_jacobian", [q, starts],
                                            [ca.jacobian(window_rows, q)])
        self._exact_jacobian = ca.Function("tuning_jacobian", [q], [ca.jacobian(true_rows, q)])
        self.windowed = problem.window_starts.size2() > 0  # else both Jacobians are the same

    def point(self, q) -> _Point:
        """Residuals, objective, hottest temperature and segment starts at ``q``.

        Parameters
        ----------
        q : array_like
            Decision variables.

        Returns
        -------
        _Point
            ``q``, the rows (objective rows then the unweighted penalty rows), the objective
            without the penalty, the hottest temperature and the segment start states;
            its Jacobians are computed on demand by :meth:`jacobian`.
        """
        rows, objective, hottest, ends = self._evaluate(q)
        return _Point(np.asarray(q, dtype=float).copy(), np.asarray(rows).ravel(),
                      float(objective), float(hottest), np.asarray(ends))

    def jacobian(self, point: _Point, windowed: bool) -> np.ndarray:
        """Jacobian of the rows (penalty rows included, unweighted) at a point.

        Parameters
        ----------
        point : _Point
        windowed : bool
            Sensitivities truncated at the window boundaries, or exact.

        Returns
        -------
        ndarray
            (rows, variables), cached on the point per kind (windowed or exact).
        """
        key = bool(windowed and self.windowed)
        if key not in point.jacobians:
            point.jacobians[key] = np.asarray(self._window_jacobian(point.q, point.ends) if key
                                              else self._exact_jacobian(point.q))
        return point.jacobians[key]

    def solve(self, q0, max_iter: int, stall_iterations: int = 10, damping: float = 1e-3,
              progress=None):
        """Iterate from ``q0``.

        Parameters
        ----------
        q0 : array_like
            Start (decision variables, within the bounds).
        max_iter : int
            Trial points (each costs one simulation; accepted ones also a Jacobian).
        stall_iterations : int
            Stop after this many trials without a better feasible point.
        damping : float
            Initial λ.
        progress : callable, optional
            Called with one line per trial.

        Returns
        -------
        (iterates, status, iterations)
            Every accepted point as ``(q, objective, hottest)`` (the start first);
            status ``Converged``, ``Stalled`` or ``Maximum_Iterations_Exceeded``.
        """
        lower, upper = self.problem.scaling.bounds()
        bound = self.problem.temperature_bound
        current = self.point(np.clip(np.asarray(q0, dtype=float), lower, upper))
        rho = self.penalty * max(current.objective, 1e-6)
        weights = np.ones(current.rows.size)

        def weighted(point):
            weights[self._objective_rows:] = math.sqrt(rho)
            return point.rows * weights

        # Two linear models of the same residuals: exact sensitivities (right where the
        # loop is regular, useless where it is chaotic) and windowed ones (bounded, but
        # biased: they miss effects slower than a window). Each failed trial switches
        # model; λ grows only when both have failed at this λ.
        windowed, failures = False, 0
        iterates = [(current.q, current.objective, current.hottest)]
        best = current.objective if current.hottest <= bound else math.inf
        since_best, growth = 0, 2.0
        status = "Maximum_Iterations_Exceeded"
        iteration = 0
        for iteration in range(1, max_iter + 1):
            residual = weighted(current)
            jacobian = self.jacobian(current, windowed) * weights[:, None]
            lm_step = bounded_lm_step(jacobian, residual, current.q, lower, upper, damping,
                                      variant="active-set")
            step, predicted = lm_step.step, lm_step.predicted
            if not (np.all(np.isfinite(step)) and np.max(np.abs(step)) > 1e-9
                    and predicted > 0):
                if self.windowed and failures % 2 == 0:
                    windowed, failures = not windowed, failures + 1
                    continue
                status = "Converged"
                break
            trial = self.point(lm_step.point)
            feasible_kept = trial.hottest <= bound or current.hottest > bound
            trial_residual = weighted(trial)
            actual = float(residual @ residual - trial_residual @ trial_residual)
            ratio = actual / predicted
            if progress:
                progress(f"    LM {iteration:3d} ({'windowed' if windowed else 'exact'} J): "
                         f"objective {current.objective:.5g} -> {trial.objective:.5g}, "
                         f"max T {trial.hottest:.1f} °C, ratio {ratio:.2g}, λ {damping:.2g}")
            if np.isfinite(actual) and actual > 0 and feasible_kept:
                current, failures = trial, 0
                iterates.append((current.q, current.objective, current.hottest))
                damping = nielsen_damping(damping, ratio)
                growth = 2.0
            else:
                failures += 1
                if current.hottest > bound:
                    rho *= 4.0  # a quadratic penalty alone settles just outside
                if self.windowed:
                    windowed = not windowed
                if failures % 2 == 0 or not self.windowed:
                    damping *= growth
                    growth *= 2.0
            if current.hottest <= bound and current.objective < best * (1 - 1e-3):
                best, since_best = current.objective, 0
            elif math.isfinite(best):
                since_best += 1
            if since_best >= stall_iterations:
                status = "Stalled"
                break
            if damping > 1e12:
                status = "Converged"
                break
        return iterates, status, iteration

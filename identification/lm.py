"""A bounded Levenberg–Marquardt on an exact Jacobian (Gauss–Newton Hessian JᵀJ).

The step (:func:`sma_casadi.optim.bounded_lm_step`, ``"projected"``) solves
``(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr`` on the free unknowns (those not held at a
bound by a gradient pointing outwards) and is projected onto the bounds. λ
follows Nielsen's gain-ratio update (:func:`sma_casadi.optim.nielsen_damping`).
Trial points are evaluated without the Jacobian; it is computed only at
accepted points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sma_casadi.optim import bounded_lm_step, nielsen_damping

__all__ = ["SolverResult", "levenberg_marquardt"]


@dataclass
class SolverResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    u : ndarray
        Best unknowns found.
    cost : float
        ½‖r‖² at ``u``.
    iterations : int
        Accepted and rejected steps taken.
    status : str
        ``converged``, ``max_iterations`` or ``failed``.
    message : str
        Why it stopped.
    residuals, jacobian : ndarray
        r and J at ``u``.
    """

    u: np.ndarray
    cost: float
    iterations: int
    status: str
    message: str
    residuals: np.ndarray
    jacobian: np.ndarray


def _finite(r) -> bool:
    return r is not None and bool(np.all(np.isfinite(r)))


def levenberg_marquardt(fun: Callable, u0, lower, upper, *, fixed=None, max_iterations=100,
                        ftol=1e-10, xtol=1e-9, gtol=1e-9, valid: Callable | None = None,
                        report: Callable | None = None) -> SolverResult:
    """Minimise ½‖r(u)‖² subject to ``lower ≤ u ≤ upper``.

    Parameters
    ----------
    fun : callable
        ``fun(u, jacobian)`` returns ``r`` (``jacobian=False``) or ``(r, J)``.
    u0 : array_like
        Start (clipped into the bounds).
    lower, upper : array_like
        Bounds (``±inf`` allowed).
    fixed : array_like of bool, optional
        Unknowns held at their start value.
    max_iterations : int
        Steps (accepted or not) before stopping with ``max_iterations``.
    ftol, xtol, gtol : float
        Relative cost decrease, step length and projected-gradient tolerances.
    valid : callable, optional
        ``valid(u)`` False rejects a trial point (treated like a cost increase).
    report : callable, optional
        Called as ``report(iteration, cost, lam)`` after each accepted step.

    Returns
    -------
    SolverResult
    """
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    u = np.clip(np.asarray(u0, float), lower, upper)
    n = len(u)
    fixed = np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool)
    try:
        r, jac = fun(u, True)
    except RuntimeError as err:
        return SolverResult(u, float("nan"), 0, "failed",
                            f"model evaluation failed at the start: {str(err).splitlines()[0]}",
                            np.zeros(0), np.zeros((0, n)))
    if not (_finite(r) and _finite(jac)):
        return SolverResult(u, float("nan"), 0, "failed",
                            "the simulation or its Jacobian is not finite at the start "
                            "(unstable integration or invalid parameters)", r, jac)
    cost = 0.5 * float(r @ r)
    lam, nu = 1e-3, 2.0
    iteration = accepted = 0
    status, message = "max_iterations", f"stopped after {max_iterations} iterations"
    while iteration < max_iterations:
        grad = jac.T @ r
        at_lower = (u <= lower) & (grad > 0)
        at_upper = (u >= upper) & (grad < 0)
        free = ~(fixed | at_lower | at_upper)
        if not free.any() or np.max(np.abs(grad[free])) <= gtol * max(1.0, cost):
            status, message = "converged", "projected gradient below tolerance"
            break
        iteration += 1
        try:
            lm_step = bounded_lm_step(jac, r, u, lower, upper, lam, hold=~free,
                                      variant="projected")
        except np.linalg.LinAlgError:
            lam *= nu
            nu *= 2
            continue
        trial, step = lm_step.point, lm_step.step
        if np.linalg.norm(step) <= xtol * (np.linalg.norm(u) + xtol):
            status, message = "converged", "step below tolerance"
            break
        r_new = None
        if valid is None or valid(trial):
            try:
                r_new = fun(trial, False)
            except RuntimeError:
                r_new = None
        cost_new = 0.5 * float(r_new @ r_new) if _finite(r_new) else np.inf
        predicted = 0.5 * lm_step.predicted  # of ½‖r‖² (halving is exact)
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if cost_new < cost and rho > 0:
            decrease = cost - cost_new
            try:
                r_acc, jac_acc = fun(trial, True)
            except RuntimeError:
                r_acc = jac_acc = None
            if not (_finite(r_acc) and _finite(jac_acc)):
                lam *= nu
                nu *= 2
                continue
            u, r, jac, cost = trial, r_acc, jac_acc, 0.5 * float(r_acc @ r_acc)
            accepted += 1
            lam = nielsen_damping(lam, rho)
            nu = 2.0
            if report is not None:
                report(iteration, cost, lam)
            if decrease <= ftol * max(cost, 1e-300):
                status, message = "converged", "relative cost decrease below tolerance"
                break
        else:
            lam *= nu
            nu *= 2
            if lam > 1e16:
                status, message = "converged", "no further decrease possible (λ saturated)"
                break
    if status == "converged" and not accepted:
        # stopped without a single accepted step: say so, not only the test that fired
        message = f"{message} at the start (no step accepted)"
    return SolverResult(u, cost, iteration, status, message, r, jac)

"""Numerical kernels shared by identification and optimal control.

Both :mod:`identification` (least-squares fits) and :mod:`mpc` (PID autotuning,
NMPC) minimise sums of squares ‖r(x)‖². They share three kernels, kept here so
that each has one home (neither package imports the other):

- :func:`bounded_lm_step`: the damped, box-bounded Levenberg–Marquardt step
  (``identification.lm`` and ``mpc.tuning.lm`` each keep their own outer loop);
- :func:`nielsen_damping`: Nielsen's update of the damping after an accepted step;
- :func:`gauss_newton_hessian`: Ipopt's / ``sqpmethod``'s ``hess_lag`` option, the
  Gauss–Newton Hessian of the Lagrangian of a sum-of-squares objective.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["STEP_VARIANTS", "BoundedStep", "bounded_lm_step", "gauss_newton_hessian",
           "nielsen_damping"]

#: box-constraint strategies of :func:`bounded_lm_step`
STEP_VARIANTS = ("active-set", "projected")


@dataclass(frozen=True)
class BoundedStep:
    """A Levenberg–Marquardt step that stays within the bounds.

    Attributes
    ----------
    point : ndarray
        The trial point x + step, within the bounds.
    step : ndarray
        The step (zero where held).
    predicted : float
        Reduction of ‖r‖² predicted by the linear model r + J·step (0 when the
        model is unusable: the active-set variant's non-finite JᵀJ).
    """

    point: np.ndarray
    step: np.ndarray
    predicted: float


def bounded_lm_step(jacobian, residual, x, lower, upper, damping, *, hold=None,
                    variant: str = "active-set") -> BoundedStep:
    """The damped Gauss–Newton (Levenberg–Marquardt) step within box bounds.

    Solves ``(JᵀJ + λ D) d = −Jᵀr`` with Marquardt's scaling D ≈ diag(JᵀJ) and
    keeps ``lower ≤ x + d ≤ upper``. The two variants are the two callers' steps,
    kept bit-for-bit (they differ in the floor of D and in how bounds are met):

    ``"active-set"`` (PID autotuning)
        D = diag(JᵀJ) + 10⁻¹² · max diag(JᵀJ). The variables whose step leaves
        the box are put on the bound they cross and the others re-solved with
        them held, until no free variable leaves the box (at most n + 1 solves).
        A non-finite JᵀJ or Jᵀr (chaotic runs overflow) gives a zero step with
        ``predicted = 0``. Predicted reduction −(2 gᵀd + dᵀ JᵀJ d).
    ``"projected"`` (identification)
        Only the free variables (not ``hold``) are solved for, with JᵀJ of their
        columns and D = max(diag(JᵀJ), 10⁻¹² · max(1, max diag(JᵀJ))); the trial
        point is then clipped into the box. Predicted reduction
        2 · (−gᵀd − ½‖J d‖²).

    Parameters
    ----------
    jacobian : ndarray, shape (m, n)
        J = ∂r/∂x.
    residual : ndarray, shape (m,)
        r.
    x : ndarray, shape (n,)
        Current point, within the bounds.
    lower, upper : ndarray, shape (n,)
        Bounds (``±inf`` allowed).
    damping : float
        λ ≥ 0.
    hold : ndarray of bool, shape (n,), optional
        Variables kept at their current value (e.g. at a bound with the gradient
        pointing out of the box, or fixed by the user).
    variant : {"active-set", "projected"}
        See above.

    Returns
    -------
    BoundedStep

    Raises
    ------
    numpy.linalg.LinAlgError
        The damped system is singular (λ = 0 and a rank-deficient J): the caller
        raises λ.
    ValueError
        Unknown ``variant``.

    Examples
    --------
    Without damping and with wide bounds the step is the least-squares one:

    >>> J, r = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]]), np.array([1.0, -1.0, 0.5])
    >>> s = bounded_lm_step(J, r, np.zeros(2), -np.full(2, 9.0), np.full(2, 9.0), 0.0)
    >>> bool(np.allclose(s.step, np.linalg.lstsq(J, -r, rcond=None)[0]))
    True

    A tight box keeps the point inside:

    >>> s = bounded_lm_step(J, r, np.zeros(2), -np.full(2, 0.1), np.full(2, 0.1), 1e-3)
    >>> bool(np.all(np.abs(s.point) <= 0.1)), s.predicted > 0
    (True, True)
    """
    if variant == "active-set":
        return _active_set_step(jacobian, residual, x, lower, upper, damping, hold)
    if variant == "projected":
        return _projected_step(jacobian, residual, x, lower, upper, damping, hold)
    raise ValueError(f"variant {variant!r}: expected one of {', '.join(STEP_VARIANTS)}")


def _active_set_step(jacobian, residual, q, lower, upper, damping, hold) -> BoundedStep:
    with np.errstate(over="ignore", invalid="ignore"):  # chaotic runs: |J| up to 1e100+
        hessian = jacobian.T @ jacobian
        gradient = jacobian.T @ residual
    if not (np.all(np.isfinite(hessian)) and np.all(np.isfinite(gradient))):
        step = np.zeros_like(q)
        return BoundedStep(q + step, step, 0.0)  # no usable model: the caller switches models
    diagonal = np.diag(hessian)
    damped = hessian + damping * np.diag(diagonal + 1e-12 * max(float(diagonal.max()), 1e-300))
    n = q.size
    free = np.ones(n, dtype=bool) if hold is None else ~np.asarray(hold, dtype=bool)
    step = np.zeros(n)
    for _ in range(n + 1):
        if not free.any():
            break
        # variables that left the box sit on the bound they crossed; solve for the others
        fixed = ~free
        rhs = -(gradient[free] + damped[np.ix_(free, fixed)] @ step[fixed])
        step[free] = np.linalg.solve(damped[np.ix_(free, free)], rhs)
        below, above = (q + step < lower) & free, (q + step > upper) & free
        if not (below.any() or above.any()):
            break
        step[below], step[above] = (lower - q)[below], (upper - q)[above]
        free &= ~(below | above)
    step = np.clip(q + step, lower, upper) - q
    predicted = -(2.0 * gradient @ step + step @ hessian @ step)
    return BoundedStep(q + step, step, float(predicted))


def _projected_step(jacobian, residual, u, lower, upper, damping, hold) -> BoundedStep:
    grad = jacobian.T @ residual
    free = np.ones(u.size, dtype=bool) if hold is None else ~np.asarray(hold, dtype=bool)
    jf = jacobian[:, free]
    hess = jf.T @ jf
    diag = np.maximum(np.diag(hess), 1e-12 * max(1.0, np.max(np.diag(hess))))
    delta = np.linalg.solve(hess + damping * np.diag(diag), -grad[free])
    trial = u.copy()
    trial[free] += delta
    trial = np.clip(trial, lower, upper)
    step = trial - u
    # ½‖r‖²'s predicted reduction, doubled (exactly) for ‖r‖²
    predicted = -(grad @ step) - 0.5 * float(np.sum((jacobian @ step) ** 2))
    return BoundedStep(trial, step, 2.0 * float(predicted))


def nielsen_damping(damping: float, ratio: float) -> float:
    """Nielsen's damping update after an accepted step: λ · max(1/3, 1 − (2ρ − 1)³).

    Parameters
    ----------
    damping : float
        λ of the step just accepted.
    ratio : float
        ρ, actual over predicted reduction of the objective.

    Returns
    -------
    float
        The next λ (smaller after a good step, up to 3 times).

    Examples
    --------
    >>> nielsen_damping(1.0, 1.0), nielsen_damping(1.0, 0.5)
    (0.3333333333333333, 1.0)
    """
    return damping * max(1 / 3, 1 - (2 * ratio - 1) ** 3)


def gauss_newton_hessian(x, jacobian, *, parameters=None, n_constraints: int = 0,
                         weight: float = 1.0, regularisation: float = 0.0,
                         upper: bool = True) -> ca.Function:
    """The ``hess_lag`` Function of a Gauss–Newton method for ``f = w ‖r(x)‖² + …``.

    The Hessian of the Lagrangian is approximated by that of the sum of squares,
    2w · JᵀJ (plus δ·I), dropping the residuals' and the constraints' curvature
    (and any term of f linear in x): always positive semi-definite. It is
    evaluated as ``((λ_f · (JᵀJ + δ/(2w) · I)) · 2w`` — the order the NMPC, the
    autotuner and the multiple-shooting fit have always used (multiplying by 2
    is exact, so ``λ_f · (2 JᵀJ + δ I)`` gives the same bits).

    Parameters
    ----------
    x : casadi.SX or casadi.MX
        The decision vector (a symbol).
    jacobian : casadi.SX or casadi.MX
        J, usually ``ca.jacobian(r, x)``; any expression of x (and of
        ``parameters``) with x.numel() columns, e.g. truncated sensitivities.
    parameters : casadi.SX or casadi.MX, optional
        The NLP's parameter symbol ``p`` (default an empty one).
    n_constraints : int
        Size of the NLP's ``g`` (the ``lam_g`` input; unused by the formula).
    weight : float
        w of the objective (0.5 for ½‖r‖², 1/N for a mean).
    regularisation : float
        δ added to the diagonal of the Hessian (0: none).
    upper : bool
        Return the upper triangle only (what Ipopt reads), else the full matrix
        (``sqpmethod``).

    Returns
    -------
    casadi.Function
        ``nlp_hess_l: (x, p, lam_f, lam_g) -> hess_gamma_x_x``, the convention of
        CasADi's ``docs/examples/python/sysid.py``.

    Examples
    --------
    >>> x = ca.SX.sym("x", 2)
    >>> r = ca.vertcat(x[0] - 1, 10 * (x[1] - x[0] ** 2))
    >>> hess = gauss_newton_hessian(x, ca.jacobian(r, x), weight=0.5)
    >>> hess.name_in(), hess.name_out()
    (['x', 'p', 'lam_f', 'lam_g'], ['hess_gamma_x_x'])
    >>> np.asarray(ca.densify(hess([1, 1], [], 1.0, []))).tolist()  # triu of JᵀJ
    [[401.0, -200.0], [0.0, 100.0]]
    """
    kind = type(x)
    lam_f = kind.sym("lam_f")
    lam_g = kind.sym("lam_g", n_constraints)
    parameters = kind.sym("p", 0) if parameters is None else parameters
    scale = 2.0 * weight
    jtj = ca.mtimes(jacobian.T, jacobian)
    if upper:
        jtj = ca.triu(jtj)
    if regularisation:
        jtj = jtj + (regularisation / scale) * kind.eye(x.numel())
    hessian = lam_f * jtj
    if scale != 1.0:
        hessian = hessian * scale
    return ca.Function("nlp_hess_l", [x, parameters, lam_f, lam_g], [hessian],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])

"""The NMPC's ``nlpsol`` solvers: CasADi ``sqpmethod`` (qrqp, osqp), Ipopt and fatrop.

Alternatives to the real-time iteration (:mod:`mpc.nmpc.rti`), on the same
:class:`~mpc.nmpc.formulation.Formulation`: ``sqp-*`` with the Gauss–Newton Hessian
(:func:`gauss_newton_hessian`) and full steps, Ipopt with the exact Hessian (the
reference), fatrop with the OCP structure detected. :func:`codegen_function` is one
``sqpmethod`` sample as a self-contained CasADi Function for C.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from sma_casadi.compile import jit_options

from .errors import NMPCError
from .formulation import Formulation
from .warmstart import warm_primal_expression

__all__ = ["ACCEPTED_STATUS", "gauss_newton_hessian", "solver_options", "build_nlpsol",
           "codegen_function"]

#: Solver statuses whose result is used; anything else (QP failure, NaN, restoration
#: failure) falls back to the shifted previous plan. A real-time iteration stops at its
#: iteration limit by design.
ACCEPTED_STATUS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level",
                             "Maximum_Iterations_Exceeded", "SUCCESS"})


def gauss_newton_hessian(residuals, w, p, n_g: int, regularisation: float) -> ca.Function:
    """The Gauss–Newton Hessian of the Lagrangian as ``nlpsol``'s ``hess_lag``.

    λ_f (2 JᵀJ + δI) with J = ∂r/∂w: the linear penalty and the constraints
    contribute nothing, and it is always ≥ 0, so the QPs are convex and an
    active-set QP solver cannot stall on them.

    Parameters
    ----------
    residuals : casadi.SX
        r(w, p).
    w, p : casadi.SX
        Decision vector and parameters.
    n_g : int
        Number of constraints (λ_g's size, unused by the Hessian).
    regularisation : float
        δ.

    Returns
    -------
    casadi.Function
        ``nlp_hess_l(w, p, lam_f, lam_g) -> H``.
    """
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", n_g)
    jac = ca.jacobian(residuals, w)
    n_w = w.numel()
    hess = lam_f * (2 * ca.mtimes(jac.T, jac) + regularisation * ca.SX.eye(n_w))
    return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hess])


def solver_options(formulation: Formulation, solver: str | None = None) -> tuple[str, dict]:
    """The nlpsol plugin and options for ``settings.solver`` (or ``solver``).

    Parameters
    ----------
    formulation : Formulation
        The problem and its settings.
    solver : str, optional
        One of :data:`~mpc.nmpc.settings.SOLVERS`; default ``settings.solver``
        (``rti``: the ``sqp-qrqp`` options with one iteration).

    Returns
    -------
    (str, dict)
    """
    s, layout, symbols = formulation.settings, formulation.layout, formulation.symbols
    solver = solver or s.solver
    common = {"error_on_fail": False}
    if s.jit:
        common.update(jit_options() or {})
    if solver == "ipopt":
        return "ipopt", {**common, "print_time": False,
                         "ipopt": {"print_level": 0, "max_iter": max(s.max_iter, 50),
                                   "tol": s.tolerance, "sb": "yes",
                                   "warm_start_init_point": "yes", "mu_init": 1e-3}}
    if solver == "fatrop":
        return "fatrop", {**common, "print_time": False, "structure_detection": "auto",
                          "equality": [bool(e) for e in layout.lbg == layout.ubg],
                          "fatrop": {"print_level": 0, "max_iter": max(s.max_iter, 50),
                                     "tol": s.tolerance}}
    qpsol = "qrqp" if solver == "rti" else solver.split("-", 1)[1]
    max_iter = 1 if solver == "rti" else s.max_iter
    qp_options = ({"print_iter": False, "print_header": False, "print_info": False,
                   "error_on_fail": False} if qpsol == "qrqp" else
                  {"osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7},
                   "warm_start_primal": True, "warm_start_dual": True,
                   "error_on_fail": False})
    hessian = gauss_newton_hessian(symbols.residuals, symbols.w, symbols.p, layout.n_g,
                                   s.regularisation)
    # max_iter_ls = 0: full steps. A Gauss–Newton step from a shifted warm start
    # is the real-time iteration; a line search only adds trial points (and NaNs
    # from wild ones) without improving the closed loop.
    return "sqpmethod", {**common, "qpsol": qpsol, "qpsol_options": qp_options,
                         "hess_lag": hessian, "max_iter": max_iter,
                         "max_iter_ls": 0, "tol_pr": s.tolerance, "tol_du": s.tolerance,
                         "print_header": False, "print_iteration": False,
                         "print_status": False, "print_time": False}


def build_nlpsol(formulation: Formulation) -> ca.Function:
    """The ``nlpsol`` of ``settings.solver`` (not ``rti``) on the formulation's NLP.

    Parameters
    ----------
    formulation : Formulation
        The problem.

    Returns
    -------
    casadi.Function
        ``nlpsol("nmpc", ...)``.
    """
    plugin, options = solver_options(formulation)
    return ca.nlpsol("nmpc", plugin, formulation.symbols.nlp, options)


def codegen_function(formulation: Formulation, shift) -> ca.Function:
    """``nmpc_step(state[2], reference[H], warm[n]) -> (voltage, warm_next)`` for C.

    One NMPC sample as a CasADi ``Function`` built on ``sqpmethod`` with ``qrqp``,
    the Gauss–Newton Hessian and full steps, ``settings.max_iter`` SQP iterations
    (whatever ``settings.solver`` is; 1 = real-time iteration), so that
    ``Function.generate`` produces self-contained C: the same arithmetic as an
    ``sqp-qrqp`` solve followed by the shift.

    - ``state``: (T [°C], ξ); ξ is clipped to [0, 1] (ξ = 1 − position/stroke).
    - ``reference``: position reference [mm] at the H = N + 1 node times.
    - ``warm``: the previous call's ``warm_next`` (first call:
      :func:`~mpc.nmpc.warmstart.initial_warm_start`), ``[w, λ_x, λ_g, u_previous]``.
    - ``voltage``: to apply now [V], in [0, vmax].
    - ``warm_next``: the solution shifted by one sample (primal and dual).

    No fallback inside: a C caller that wants one keeps the previous
    ``warm_next`` and applies its first input when ``voltage`` is not finite.

    Parameters
    ----------
    formulation : Formulation
        The problem.
    shift : (ndarray, ndarray)
        The shift matrices (:func:`mpc.nmpc.warmstart.shift_matrices`).

    Returns
    -------
    casadi.Function

    Raises
    ------
    NMPCError
        For the offset-free NMPC (``settings.offset_free``): not generated yet.
    """
    s, layout = formulation.settings, formulation.layout
    if s.offset_free:
        raise NMPCError("the sqpmethod step for C has no disturbance input: build it with "
                        "NMPCSettings(offset_free=False)")
    n_w, n_g = layout.n_w, layout.n_g
    options = dict(solver_options(formulation, "rti" if s.solver == "rti" else "sqp-qrqp")[1])
    for key in ("jit", "compiler", "jit_options"):
        options.pop(key, None)
    solver = ca.nlpsol("nmpc_sqp", "sqpmethod", formulation.symbols.nlp, options)
    state = ca.MX.sym("state", 2)
    reference = ca.MX.sym("reference", s.horizon + 1)
    warm = ca.MX.sym("warm", layout.n_warm)
    clipped = ca.vertcat(state[0], ca.fmin(ca.fmax(state[1], 0), 1))
    w0 = warm_primal_expression(layout, clipped, warm[:n_w])
    if s.dual_warm_start:
        lam_x0 = warm[n_w:2 * n_w]
        lam_g0 = warm[2 * n_w:2 * n_w + n_g]
    else:
        lam_x0, lam_g0 = ca.DM.zeros(n_w), ca.DM.zeros(n_g)
    previous_u = warm[-1]
    fixed = np.zeros(n_w)
    fixed[:2] = 1
    select = ca.DM(np.diag(fixed))
    lbx = ca.mtimes(select, ca.vertcat(clipped, ca.DM.zeros(n_w - 2))) + \
        ca.DM(np.where(fixed > 0, 0.0, layout.lbx))
    ubx = ca.mtimes(select, ca.vertcat(clipped, ca.DM.zeros(n_w - 2))) + \
        ca.DM(np.where(fixed > 0, 0.0, layout.ubx))
    position_now = 1e3 * formulation.params.stroke * (1 - clipped[1])
    result = solver(x0=w0, lam_x0=lam_x0, lam_g0=lam_g0,
                    p=ca.vertcat(reference, previous_u, position_now), lbx=lbx, ubx=ubx,
                    lbg=layout.lbg, ubg=layout.ubg)
    u0 = ca.fmin(ca.fmax(result["x"][int(layout.power[0])], 0), 1)
    voltage = formulation.limits.vmax * ca.sqrt(u0)
    mw, mg = (ca.sparsify(ca.DM(m)) for m in shift)
    warm_next = ca.vertcat(ca.mtimes(mw, result["x"]), ca.mtimes(mw, result["lam_x"]),
                           ca.mtimes(mg, result["lam_g"]), u0)
    return ca.Function("nmpc_step", [state, reference, warm], [voltage, warm_next],
                       ["state", "reference", "warm"], ["voltage", "warm_next"])

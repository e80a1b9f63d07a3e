"""Real-time iteration (RTI) of the NMPC: one Gauss–Newton QP per sample, one CasADi call.

The NLP of :class:`mpc.nmpc.NMPC`, ``min ‖r(w, p)‖² + cᵀw s.t. lbg ≤ g(w, p) ≤ ubg,
lbx ≤ w ≤ ubx``, is linearised once per sample at the shifted previous solution
``w̄`` (with x_0 replaced by the measurement: initial-value embedding) and the step
``d`` solves the convex QP

    min ½ dᵀ(2JᵀJ + δI)d + (2Jᵀr + c)ᵀd
    s.t. lbg − g(w̄) ≤ (∂g/∂w) d ≤ ubg − g(w̄),  lbx − w̄ ≤ d ≤ ubx − w̄

(acados-style RTI: full step, no line search, no second function evaluation),
condensed onto the inputs and slacks (the defects determine the states) and solved
by a dense QP solver (``daqp`` by default). The condensed step equals the full-space
QP's (tested against qpOASES on the sparse QP). It is the QP of ``sqpmethod``'s
first iteration with the same Hessian, at half the function evaluations and
without the overhead of an ``nlpsol`` call from Python; ``qrqp`` on the sparse QP
reports convergence with its bounds violated, hence the condensing.

Everything — linearisation, QP, the shift of the solution by one sample and a
check of the QP's optimality conditions — is one CasADi ``Function``, so Python
pays one call per sample, and the Function can be code-generated or JIT-compiled.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["rti_step_function", "QP_RESIDUAL_TOLERANCE"]

#: A step whose QP optimality residual (relative to the gradient) exceeds this is a
#: failed solve (qrqp hit its iteration limit or a singular KKT system).
QP_RESIDUAL_TOLERANCE = 1e-5


#: Options per QP plugin (silent, no exceptions: failures are detected by the residual).
QP_OPTIONS = {
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "qpoases": {"printLevel": "none", "sparse": False},
    "daqp": {},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000,
                      "polish": True}, "warm_start_primal": True, "warm_start_dual": True},
    "hpipm": {},
    "proxqp": {},
}


def rti_step_function(problem, jit: bool = False, qp_solver: str = "daqp") -> ca.Function:
    """``rti_step(state, reference, warm) -> (voltage, warm_next, solution, qp_residual)``.

    Parameters
    ----------
    problem : mpc.nmpc.NMPC
        Provides the NLP symbols (``_nlp``, ``_residuals``, ``_linear_cost``), the
        bounds, the warm-start layout and ``shift_matrices``.
    jit : bool
        Compile the linearisation (the expensive part) with the system C compiler.
    qp_solver : str
        CasADi conic plugin (a key of :data:`QP_OPTIONS`).

    Returns
    -------
    casadi.Function
        ``solution`` is the unshifted ``[w, λ_x, λ_g, u_0]`` (for plans and the
        fallback); ``qp_residual`` is the relative KKT residual of the QP solution
        (NaN or large: failed, compare with :data:`QP_RESIDUAL_TOLERANCE`).
    """
    s = problem.settings
    nlp = problem._nlp
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    r = problem._residuals
    jac_r = ca.jacobian(r, w)
    hessian = 2 * ca.mtimes(jac_r.T, jac_r) + s.regularisation * ca.SX.eye(problem.n_w)
    gradient = 2 * ca.mtimes(jac_r.T, r) + ca.gradient(problem._linear_cost, w)
    jac_g = ca.jacobian(g, w)
    options = {"cse": True}
    if jit:
        options.update(jit=True, compiler="shell", jit_options={"flags": ["-O1"]})
    linearise = ca.Function("rti_linearise", [w, p], [hessian, gradient, jac_g, g],
                            ["w", "p"], ["H", "grad", "A", "g"], options)

    n_w, n_g = problem.n_w, problem.n_g
    # Condensing: the equality rows (defects) determine the dependent variables D
    # (states after x_0, collocation helpers) from the free ones F (inputs, slacks);
    # x_0 is pinned to the measurement. The QP is then dense and small (2N + 1
    # variables) and well conditioned, which the sparse QP in all of w was not.
    equality = np.flatnonzero(problem._lbg == problem._ubg)
    inequality = np.flatnonzero(problem._lbg != problem._ubg)
    free = np.sort(np.concatenate([problem._iu, problem._is]))
    dependent = np.setdiff1d(np.arange(2, n_w), free)
    if dependent.size != equality.size:
        raise ValueError("rti: the transcription's defects do not determine its states")
    n_f = free.size
    select_f = ca.DM(ca.Sparsity.triplet(n_w, n_f, free.tolist(), list(range(n_f))), 1.0)
    select_d = ca.DM(ca.Sparsity.triplet(n_w, dependent.size, dependent.tolist(),
                                         list(range(dependent.size))), 1.0)
    qp = ca.conic("rti_qp", qp_solver, {"h": ca.Sparsity.dense(n_f, n_f),
                                        "a": ca.Sparsity.dense(inequality.size, n_f)},
                  {**QP_OPTIONS.get(qp_solver, {}), "error_on_fail": False})
    problem._rti_parts = (linearise, qp)  # for diagnostics (benchmarks/nmpc_*.py)

    state = ca.MX.sym("state", 2)
    reference = ca.MX.sym("reference", s.horizon + 1)
    warm = ca.MX.sym("warm", problem.n_warm)
    clipped = ca.vertcat(state[0], ca.fmin(ca.fmax(state[1], 0), 1))
    w0 = problem.warm_primal_expression(clipped, warm[:n_w])
    warm_lam_x, warm_lam_g = warm[n_w:2 * n_w], warm[2 * n_w:2 * n_w + n_g]
    position_now = 1e3 * problem.params.stroke * (1 - clipped[1])
    parameters = ca.vertcat(reference, warm[-1], position_now)
    h, grad, a, g0 = linearise(w0, parameters)
    a_eq, a_in = a[equality.tolist(), :], a[inequality.tolist(), :]
    # M d_D + B d_F + g_E = 0  →  d = Z d_F + z0.
    m = a_eq[:, dependent.tolist()]
    sensitivity = -ca.solve(m, ca.horzcat(g0[equality.tolist()], a_eq[:, free.tolist()]), "qr")
    z = ca.mtimes(select_d, sensitivity[:, 1:]) + select_f
    z0 = ca.mtimes(select_d, sensitivity[:, 0])
    hz = ca.mtimes(h, z)
    lb_in = ca.DM(problem._lbg[inequality]) - g0[inequality.tolist()] - ca.mtimes(a_in, z0)
    ub_in = ca.DM(problem._ubg[inequality]) - g0[inequality.tolist()] - ca.mtimes(a_in, z0)
    w0_free = w0[free.tolist()]
    result = qp(h=ca.mtimes(z.T, hz), g=ca.mtimes(z.T, ca.mtimes(h, z0) + grad),
                a=ca.mtimes(a_in, z), lba=lb_in, uba=ub_in,
                lbx=ca.DM(problem._lbx[free]) - w0_free, ubx=ca.DM(problem._ubx[free]) - w0_free,
                x0=ca.MX.zeros(n_f),
                lam_x0=warm_lam_x[free.tolist()] if s.dual_warm_start else ca.MX.zeros(n_f),
                lam_a0=warm_lam_g[inequality.tolist()] if s.dual_warm_start
                else ca.MX.zeros(inequality.size))
    d_free, lam_free, lam_in = result["x"], result["lam_x"], result["lam_a"]
    d = ca.mtimes(z, d_free) + z0
    # Multipliers of the defects from stationarity in the dependent variables.
    lagrangian_gradient = ca.mtimes(h, d) + grad + ca.mtimes(a_in.T, lam_in)
    lam_eq = -ca.solve(m.T, lagrangian_gradient[dependent.tolist()], "qr")
    lam_x = ca.mtimes(select_f, lam_free)
    lam_g = ca.MX.zeros(n_g)
    lam_g[inequality.tolist()] = lam_in
    lam_g[equality.tolist()] = lam_eq
    # Optimality of the condensed QP solution (stationarity and feasibility), relative.
    stationarity = ca.mmax(ca.fabs(ca.mtimes(z.T, lagrangian_gradient) + lam_free))
    ad = ca.mtimes(a_in, z) @ d_free
    violation = ca.mmax(ca.vertcat(ca.fmax(lb_in - ad, 0), ca.fmax(ad - ub_in, 0)))
    qp_residual = (stationarity + violation) / (1 + ca.mmax(ca.fabs(grad)))
    w_new = w0 + d
    u0 = ca.fmin(ca.fmax(w_new[int(problem._iu[0])], 0), 1)
    voltage = problem.limits.vmax * ca.sqrt(u0)
    solution = ca.vertcat(w_new, lam_x, lam_g, u0)
    mw, mg = (ca.sparsify(ca.DM(mat)) for mat in problem.shift_matrices)
    warm_next = ca.vertcat(ca.mtimes(mw, w_new), ca.mtimes(mw, lam_x), ca.mtimes(mg, lam_g), u0)
    return ca.Function("rti_step", [state, reference, warm],
                       [voltage, warm_next, solution, qp_residual],
                       ["state", "reference", "warm"],
                       ["voltage", "warm_next", "solution", "qp_residual"])

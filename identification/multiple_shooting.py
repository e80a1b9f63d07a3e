"""Multiple shooting: the same least squares with shooting nodes, solved by Ipopt.

Each log is cut into segments of ``FitSettings.multiple_shooting`` seconds.
The state at every node after the first is a decision variable; each segment
is integrated with the same RK4 interval function (``mapaccum``) from its node,
and continuity (segment end = next node) is an equality constraint. Ipopt
solves it with the Gauss–Newton Hessian JᵀJ of the weighted residuals (as in
CasADi's ``sysid.py``), bounds on the scaled parameters and free offsets.
Segments decouple the integration, which helps when a poor start makes a long
single-shooting trajectory very nonlinear. At the solution the trajectory is
continuous, so the uncertainty is computed exactly as for single shooting.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from sma_casadi.data import finite_or_none
from sma_casadi.model import OUTPUT_NAMES
from sma_casadi.optim import gauss_newton_hessian

from .inputs import FitInputError
from .integration import model_functions
from .noise import estimated_sigma, initial_sigma, weighted_residuals
from .solution import FitSolution

__all__ = ["solve_multiple_shooting", "gauss_newton_hess_lag"]


def _build(problem, segment: float, sigma: dict):
    n_z = problem.n_z
    u = ca.MX.sym("u", problem.n_unknowns)
    z = u[:n_z]
    scale, base = problem.scale, problem.base_vector
    # CasADi differentiates these inside the NLP: the symbolic functions (the problem's
    # own are compiled libraries, which carry no derivatives)
    fun = model_functions(problem.est_index, problem.model_settings, False,
                          problem.fit_initial)
    nodes_all, residuals, constraints, node_guess = [], [], [], []
    offsets_index = {key: n_z + k for k, key in enumerate(problem.offset_keys)}
    u_ref = problem.start_vector()
    for i, (e, grid) in enumerate(zip(problem.experiments, problem.grids, strict=True)):
        if grid.mode != "fold":
            raise FitInputError(f"{e.name}: multiple shooting needs a sampling grid whose "
                                "intervals can share one RK4 step count; use single shooting")
        dt = np.diff(e.time)
        n = len(e.time)
        interval = grid.interval_function(fun["step"], "ms")
        cuts = [0]
        for k in range(1, n):
            if e.time[k] - e.time[cuts[-1]] >= segment - 1e-12 and k < n - 1:
                cuts.append(k)
        cuts.append(n - 1)
        t0, _ = problem.initial_temperature_used(i, u)
        xa0 = fun["initial"](z, scale, base, 0.0 if t0 is None else t0,
                             0.0 if t0 is None else 1.0)
        x_start = xa0[:2]
        # node guesses from a simulation at the start values
        sim = problem.outputs(u_ref, i)
        states = [x_start]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            acc = interval.mapaccum(b - a)
            traj = acc(x_start, e.voltage[None, a:b], z, scale, base, dt[None, a:b])
            states.append(traj)
            if b != cuts[-1]:
                node = ca.MX.sym(f"s_{i}_{b}", 2)
                nodes_all.append(node)
                node_guess.append([sim[0, b], sim[1, b]])
                constraints.append(traj[:, -1] - node)
                x_start = node
        x_samples = ca.horzcat(*states)
        y = fun["output"].map(n)(x_samples, e.voltage[None, :], z, scale, base)
        for c, (idx, values) in e.measured.items():
            row = OUTPUT_NAMES.index(c)
            pred = y[row, :].T[idx.tolist()]
            key = (e.name, c)
            if key in offsets_index:
                pred = pred + u[offsets_index[key]]
            residuals.append((pred - values) / sigma[c])
    w = ca.vertcat(u, *nodes_all)
    r = ca.vertcat(*residuals)
    g = ca.vertcat(*constraints) if constraints else ca.MX(0, 1)
    return w, r, g, np.asarray(node_guess, float).ravel(), len(nodes_all)


def gauss_newton_hess_lag(w, r, n_constraints: int) -> ca.Function:
    """Ipopt's ``hess_lag`` option: the Gauss–Newton Hessian λ_f JᵀJ of ½‖r‖².

    The constraints' curvature is left out, as in CasADi's ``sysid.py``.

    Parameters
    ----------
    w : casadi.MX
        Decision vector.
    r : casadi.MX
        Residual vector, a function of ``w``.
    n_constraints : int
        Number of constraints (size of the ``lam_g`` input).

    Returns
    -------
    casadi.Function
        ``(x, p, lam_f, lam_g) → hess_gamma_x_x`` (upper triangle), as ``nlpsol`` expects.
    """
    return gauss_newton_hessian(w, ca.jacobian(r, w), n_constraints=n_constraints, weight=0.5)


def solve_multiple_shooting(problem, settings) -> FitSolution:
    """Solve ``problem`` by multiple shooting with Ipopt (see module docstring).

    Parameters
    ----------
    problem : FitProblem
        The problem.
    settings : FitSettings
        ``multiple_shooting`` is the segment length [s]; ``starts > 1`` is not
        supported here (use single shooting for multi-start).

    Returns
    -------
    FitSolution
        ``status == "failed"`` when Ipopt fails.

    Raises
    ------
    FitInputError
        ``starts > 1``, or a log whose sampling grid cannot be cut into segments.
    """
    if settings.starts > 1:
        raise FitInputError("--starts > 1 is only available with single shooting")
    sigma = initial_sigma(problem, settings.sigma)
    u0 = problem.start_vector()
    total_iterations = 0
    status, message = "failed", "not run"
    u = u0
    for round_ in range(2 if len(settings.sigma) < len(problem.channels) else 1):
        w, r, g, node_guess, _ = _build(problem, settings.multiple_shooting, sigma)
        opts = {"hess_lag": gauss_newton_hess_lag(w, r, g.numel()), "print_time": False,
                "ipopt": {"print_level": 5 if settings.verbose else 0,
                          "max_iter": settings.max_iterations, "tol": 1e-8,
                          "sb": "yes"}}
        solver = ca.nlpsol("ms_fit", "ipopt", {"x": w, "f": 0.5 * ca.dot(r, r), "g": g}, opts)
        nn = w.numel() - problem.n_unknowns
        lbx = np.r_[problem.lower, np.full(nn, -np.inf)]
        ubx = np.r_[problem.upper, np.full(nn, np.inf)]
        x0 = np.r_[u, node_guess]
        try:
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        except RuntimeError as err:
            status, message = "failed", f"Ipopt: {str(err).splitlines()[0]}"
            break
        stats = solver.stats()
        total_iterations += int(stats.get("iter_count", 0))
        ret = stats.get("return_status", "")
        u = np.asarray(sol["x"]).ravel()[: problem.n_unknowns]
        stalled = ret == "Search_Direction_Becomes_Too_Small"
        if stats.get("success") or (stalled and np.all(np.isfinite(u))):
            # a search direction below machine precision at a feasible point is an optimum
            status, message = "converged", f"Ipopt: {ret}"
        elif ret == "Maximum_Iterations_Exceeded":
            status, message = "max_iterations", f"Ipopt: {ret}"
        else:
            status, message = "failed", f"Ipopt: {ret}"
            break
        if round_ == 0 and len(settings.sigma) < len(problem.channels):
            sigma = estimated_sigma(problem, u, settings.sigma)
    if status == "failed":
        return FitSolution("failed", message, None, math.nan, 0, {}, None, starts=1,
                           reached_best=0, start_costs=[None],
                           start_runs=[{"start": 1, "cost": None,
                                        "iterations": total_iterations, "status": "failed",
                                        "message": message}])
    # the weighted Jacobian of the continuous trajectory: the single-shooting one
    r_w, jac_w = weighted_residuals(problem, sigma)(u, True)
    cost = 0.5 * float(r_w @ r_w)
    cost = cost if math.isfinite(cost) else math.nan
    return FitSolution(status, message, u, cost, total_iterations, sigma, jac_w, starts=1,
                       reached_best=1, start_costs=[cost],
                       start_runs=[{"start": 1, "cost": finite_or_none(cost),
                                    "iterations": total_iterations, "status": status,
                                    "message": message}])

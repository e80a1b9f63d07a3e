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
import time as _time

import casadi as ca
import numpy as np

from sma_casadi.model import OUTPUT_NAMES

from .lm import SolverResult
from .problem import FitInputError
from .result import FitResult
from .uncertainty import fisher_uncertainty

__all__ = ["fit_multiple_shooting"]


def _build(problem, segment: float, sigma: dict):
    n_z = problem.n_z
    u = ca.MX.sym("u", problem.n_unknowns)
    z = u[:n_z]
    scale, base = problem.scale, problem.base_vector
    fun = problem.functions
    nodes_all, residuals, constraints, node_guess = [], [], [], []
    offsets_index = {key: n_z + k for k, key in enumerate(problem.offset_keys)}
    u_ref = problem.start_vector()
    for i, (e, grid) in enumerate(zip(problem.experiments, problem.grids, strict=True)):
        if grid.mode != "fold":
            raise FitInputError(f"{e.name}: multiple shooting needs a sampling grid whose "
                                "intervals can share one RK4 step count; use single shooting")
        dt = np.diff(e.time)
        n = len(e.time)
        step = fun["step"]
        args = [ca.MX.sym(step.name_in(j), step.size_in(j)) for j in range(step.n_in())]
        xs, vs, zs, ss, bs, hs = args
        fold = step.fold(grid.k)
        interval = ca.Function("interval", args, [fold(xs, ca.repmat(vs, 1, grid.k), zs, ss, bs,
                                                       ca.repmat(hs / grid.k, 1, grid.k))])
        cuts = [0]
        for k in range(1, n):
            if e.time[k] - e.time[cuts[-1]] >= segment - 1e-12 and k < n - 1:
                cuts.append(k)
        cuts.append(n - 1)
        t0 = e.initial_temperature
        if problem.fit_initial:
            t0_sym = u[n_z + len(problem.offset_keys) + i]
            xa0 = fun["initial"](z, scale, base, t0_sym, 1.0)
        else:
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


def fit_multiple_shooting(problem, settings, started: float) -> FitResult:
    """Fit ``problem`` by multiple shooting with Ipopt (see module docstring).

    Parameters
    ----------
    problem : FitProblem
    settings : FitSettings
        ``multiple_shooting`` is the segment length [s]; ``starts > 1`` is not
        supported here (use single shooting for multi-start).
    started : float
        ``time.perf_counter()`` at the start of the fit (for the wall time).

    Returns
    -------
    FitResult
    """
    if settings.starts > 1:
        raise FitInputError("--starts > 1 is only available with single shooting")
    sigma = {c: float(settings.sigma.get(c, s)) for c, s in problem.data_noise().items()}
    u0 = problem.start_vector()
    total_iterations = 0
    status, message = "failed", "not run"
    u = u0
    for round_ in range(2 if len(settings.sigma) < len(problem.channels) else 1):
        w, r, g, node_guess, _ = _build(problem, settings.multiple_shooting, sigma)
        jac = ca.jacobian(r, w)
        lam = ca.MX.sym("lam_f")
        hess = ca.Function("nlp_hess_l", [w, ca.MX.sym("p", 0), lam, ca.MX.sym("lam_g", g.numel())],
                           [ca.triu(lam * (jac.T @ jac))],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        opts = {"hess_lag": hess, "print_time": False,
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
            from .fit import _estimated_sigma

            sigma = _estimated_sigma(problem, u, settings.sigma)
    if status == "failed":
        return FitResult.failed(problem, message, 1, _time.perf_counter() - started)
    weights = problem.weights(sigma)
    r_raw, jac_raw = problem.raw_residuals(u, jacobian=True)
    r_w, jac_w = r_raw * weights, jac_raw * weights[:, None]
    result = SolverResult(u, 0.5 * float(r_w @ r_w), total_iterations, status, message, r_w,
                          jac_w)
    n_z = problem.n_z
    values = problem.scale * u[:n_z]
    width = problem.upper[:n_z] - problem.lower[:n_z]
    at_bound = [bool(u[j] - problem.lower[j] <= 1e-7 * width[j]
                     or problem.upper[j] - u[j] <= 1e-7 * width[j]) for j in range(n_z)]
    unc = fisher_uncertainty(jac_w, problem.estimate, problem.scale, values, at_bound,
                             problem.channels,
                             correlation_threshold=settings.correlation_threshold,
                             condition_threshold=settings.condition_threshold)
    cost = result.cost if math.isfinite(result.cost) else math.nan
    return FitResult(problem=problem, u=u, status=status, message=message, cost=cost,
                     iterations=total_iterations, sigma=sigma, uncertainty=unc,
                     at_bound=at_bound, starts={"n": 1, "reached_best": 1, "costs": [cost]},
                     wall_time=_time.perf_counter() - started)

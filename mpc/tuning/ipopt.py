"""The autotuner's Ipopt solver: exact gradients, a Gauss–Newton, L-BFGS or exact Hessian.

Ipopt runs on the :class:`~mpc.tuning.problem.TuningProblem` with the temperature
block maxima as constraints; an iteration callback records every iterate (the
tuner verifies the best ones, not only the last) and stops a round that no
longer improves.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

__all__ = ["IterateRecorder", "ipopt_solver", "solve_ipopt"]


class IterateRecorder(ca.Callback):
    """Ipopt iteration callback keeping every iterate's (x, f, max g).

    Single shooting through a saturated loop is flat in places and chaotic in
    others (limit cycles make the sensitivities explode), so Ipopt may wander off
    after a good iterate: the tuner verifies the best recorded iterates, not only
    the last one.

    Parameters
    ----------
    nx, ng : int
        Sizes of the decision vector and of the constraints.
    bound : float
        Temperature bound: iterates with max g ≤ bound count as feasible.
    stall_iterations : int
        Ask Ipopt to stop after this many iterations without a better feasible iterate.

    Attributes
    ----------
    iterates : list of (ndarray, float, float)
        (x, f, max g) of every iteration.
    """

    def __init__(self, nx: int, ng: int, bound: float, stall_iterations: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.bound, self.stall = nx, ng, bound, stall_iterations
        self.iterates = []
        self.best, self.since_best = math.inf, 0
        self.construct("tuning_iterates", {})

    def get_n_in(self):
        """Number of inputs: the nlpsol outputs.

        Returns
        -------
        int
        """
        return ca.nlpsol_n_out()

    def get_n_out(self):
        """Number of outputs: the stop flag.

        Returns
        -------
        int
            1.
        """
        return 1

    def get_name_in(self, i):
        """Name of input ``i``.

        Parameters
        ----------
        i : int

        Returns
        -------
        str
            The name of nlpsol output ``i``.
        """
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        """Name of output ``i``.

        Parameters
        ----------
        i : int

        Returns
        -------
        str
            ``"ret"``.
        """
        return "ret"

    def get_sparsity_in(self, i):
        """Sparsity of input ``i``.

        Parameters
        ----------
        i : int

        Returns
        -------
        casadi.Sparsity
            Dense for ``f`` (1 × 1), ``x``/``lam_x`` (nx × 1) and ``g``/``lam_g`` (ng × 1);
            empty for the other outputs.
        """
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx, 1)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng, 1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        """Record an iterate; return 1 to stop Ipopt.

        Parameters
        ----------
        arg : list
            The nlpsol outputs at this iteration.

        Returns
        -------
        list of int
            ``[1]`` once ``stall`` iterations have passed without a better feasible
            iterate (Ipopt stops), else ``[0]``.
        """
        g = np.asarray(arg[2]).ravel()
        f, hottest = float(arg[1]), float(np.max(g)) if g.size else -np.inf
        self.iterates.append((np.asarray(arg[0]).ravel().copy(), f, hottest))
        # stop Ipopt once it has wandered for a while without a better feasible iterate
        if hottest <= self.bound + 1e-6 and f < self.best * (1 - 1e-3):
            self.best, self.since_best = f, 0
        elif math.isfinite(self.best):  # infeasible starts may take long to become feasible
            self.since_best += 1
        return [1 if self.since_best >= self.stall else 0]


def ipopt_solver(problem, normaliser: float, max_iter: int, verbose: bool, recorder=None,
                 mu_strategy: str | None = None):
    """An Ipopt solver of a tuning problem's NLP.

    Parameters
    ----------
    problem : TuningProblem
    normaliser : float
        The objective is divided by it (the start's objective: Ipopt sees ≈ 1).
    max_iter : int
    verbose : bool
        Print Ipopt's iterations.
    recorder : casadi.Callback, optional
        Iteration callback.
    mu_strategy : str, optional
        Overrides ``settings.mu_strategy``.

    Returns
    -------
    casadi.Function
        The nlpsol.
    """
    settings = problem.settings
    options = {"iteration_callback": recorder} if recorder is not None else {}
    hessian = settings.hessian
    if hessian == "gauss-newton":
        options["hess_lag"] = problem.gauss_newton_hessian(normaliser)
        hessian = "exact"  # Ipopt calls hess_lag for its "exact" Hessian
    options |= {"ipopt.hessian_approximation": hessian,
                "ipopt.max_iter": int(max_iter), "ipopt.tol": 1e-6,
                "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5,
                "ipopt.print_level": 5 if verbose else 0, "print_time": False,
                "ipopt.sb": "yes", "ipopt.mu_strategy": mu_strategy or settings.mu_strategy,
                "ipopt.mu_init": settings.mu_init}
    nlp = {"x": problem.q, "f": problem.objective_expr / normaliser,
           "g": problem.constraint_expr}
    return ca.nlpsol("tune", "ipopt", nlp, options)


def solve_ipopt(problem, q0, max_iter: int, verbose: bool, mu_strategy: str | None = None):
    """Run Ipopt on a tuning problem from ``q0``.

    Parameters
    ----------
    problem : TuningProblem
    q0 : array_like
        Start (decision variables).
    max_iter : int
    verbose : bool
    mu_strategy : str, optional
        Overrides ``settings.mu_strategy``.

    Returns
    -------
    (iterates, status, iterations)
        Every recorded iterate and the final one as ``(q, objective, max g)`` (the
        objective un-normalised); Ipopt's status (``Stalled`` when the callback
        stopped it).
    """
    start_objective = float(problem.objective_function(q0))
    normaliser = start_objective if start_objective > 0 else 1.0
    recorder = IterateRecorder(problem.q.numel(), problem.constraint_expr.numel(),
                               problem.temperature_bound, problem.settings.stall_iterations)
    solver = ipopt_solver(problem, normaliser, max_iter, verbose, recorder, mu_strategy)
    lower, upper = problem.scaling.bounds()
    try:
        solution = solver(x0=q0, lbx=lower, ubx=upper, lbg=-np.inf,
                          ubg=problem.temperature_bound)
        final = [(np.asarray(solution["x"]).ravel(), float(solution["f"]),
                  float(np.max(np.asarray(solution["g"]))))]
    except RuntimeError:  # an evaluation error Ipopt could not recover from
        final = []
    stats = solver.stats()
    status = stats.get("return_status", "unknown")
    if status == "User_Requested_Stop":
        status = "Stalled"  # our callback: no better feasible iterate for a while
    iterates = [(x, f * normaliser, g) for x, f, g in recorder.iterates + final]
    return iterates, status, int(stats.get("iter_count", 0))

"""The NMPC problem with its solver: one solve from a measured state (no closed-loop state).

:class:`NMPC` builds the :class:`~mpc.nmpc.formulation.Formulation` on the grid of
its settings and the solver the settings ask for (the real-time iteration of
:mod:`mpc.nmpc.rti`, else an ``nlpsol`` of :mod:`mpc.nmpc.nlpsol`), and turns each
solve into an :class:`NMPCPlan`. The stepped controller is
:class:`mpc.nmpc.controller.NMPCController`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import Parameters

from .formulation import NMPCLayout, NMPCSymbols, build_formulation
from .grid import default_interval, node_grid
from .nlpsol import ACCEPTED_STATUS, build_nlpsol
from .nlpsol import codegen_function as sqp_codegen_function
from .nlpsol import solver_options as nlp_solver_options
from .rti import RTISolver, build_rti, step_succeeded
from .settings import NMPCSettings, check_settings
from .warmstart import fallback_function, warm_primal
from .warmstart import initial_warm_start as first_warm_start
from .warmstart import shift as shift_warm_start
from .warmstart import shift_matrices as build_shift_matrices
from .warmstart import warm_primal_expression as clipped_primal_expression

__all__ = ["NMPC", "NMPCPlan"]


@dataclass
class NMPCPlan:
    """One solve: the plan over the horizon and how the solve went.

    Attributes
    ----------
    voltage : float
        The voltage to apply now [V].
    temperature, martensite_fraction, position : ndarray
        Predicted node values over the horizon (N + 1).
    power_fraction : ndarray
        Planned u = (v / vmax)² per interval (N).
    success : bool
        False when the solve failed (the caller falls back).
    status : str
        Solver return status.
    iterations : int
        Solver iterations (1 for ``rti``).
    step_length : float
        ``rti``: the accepted step along the Gauss–Newton direction (0: the start
        was kept); 1 for the other solvers.
    warm_next : ndarray or None
        ``rti``: the solution already shifted by one sample (the next warm start).
    """

    voltage: float
    temperature: np.ndarray
    martensite_fraction: np.ndarray
    position: np.ndarray
    power_fraction: np.ndarray
    success: bool
    status: str
    iterations: int
    step_length: float = 1.0
    warm_next: np.ndarray | None = None


class NMPC:
    """The NMPC problem and its solver (no closed-loop state; see ``NMPCController``).

    Parameters
    ----------
    model_params : Parameters
        The prediction model (nominal; the plant may differ).
    limits : ControllerLimits
        Sample time, vmax, tmax.
    settings : NMPCSettings, optional

    Attributes
    ----------
    formulation : mpc.nmpc.formulation.Formulation
        The problem every solver consumes (``layout``, ``symbols``, ``grid``).
    n_w, n_g, n_warm : int
        Lengths of the NLP variables, the constraints and a warm start
        ``[w, λ_x, λ_g, u_previous]``.
    interval : float
        Length of the intervals after the first [s] (``settings.interval`` resolved).
    intervals : list of float
        The N interval lengths [s].
    node_times : ndarray
        The N + 1 node times from now [s] (where ``reference`` is given).
    node_samples : ndarray
        Node indices into the per-sample reference preview.
    steps_per_interval : int
        Controller samples per control interval.

    Raises
    ------
    NMPCError
        For settings the formulation cannot take (:func:`~mpc.nmpc.settings.check_settings`,
        an interval that is not a multiple of the sample time).
    """

    def __init__(self, model_params: Parameters, limits: ControllerLimits | None = None,
                 settings: NMPCSettings | None = None):
        self.params = model_params
        self.limits = limits or ControllerLimits()
        self.settings = settings or NMPCSettings()
        check_settings(self.settings)
        grid = node_grid(model_params, self.limits.sample_time, self.settings)
        self.formulation = build_formulation(model_params, self.limits, self.settings, grid)
        self.model = self.formulation.model
        self.interval = grid.interval
        self.steps_per_interval = grid.steps_per_interval
        self.intervals = list(grid.intervals)
        self.node_times = grid.node_times
        self.node_samples = grid.node_samples
        layout = self.layout
        self.n_w, self.n_g, self.n_warm = layout.n_w, layout.n_g, layout.n_warm

    default_interval = staticmethod(default_interval)

    @property
    def layout(self) -> NMPCLayout:
        """Sizes, indices and bounds of the NLP (``formulation.layout``)."""
        return self.formulation.layout

    @property
    def symbols(self) -> NMPCSymbols:
        """The NLP's CasADi symbols (``formulation.symbols``)."""
        return self.formulation.symbols

    # ------------------------------------------------------------------ solvers
    def solver_options(self, solver: str | None = None) -> tuple[str, dict]:
        """The nlpsol plugin and options (:func:`mpc.nmpc.nlpsol.solver_options`).

        Parameters
        ----------
        solver : str, optional
            One of :data:`~mpc.nmpc.settings.SOLVERS`; default ``settings.solver``.

        Returns
        -------
        (str, dict)
        """
        return nlp_solver_options(self.formulation, solver)

    @cached_property
    def solver(self) -> ca.Function:
        """The solver (built on first use): the RTI step Function for ``rti``, else an nlpsol."""
        if self.settings.solver == "rti":
            return self.step_function
        return build_nlpsol(self.formulation)

    @cached_property
    def rti(self) -> RTISolver:
        """The real-time iteration (:func:`mpc.nmpc.rti.build_rti`), built on first use."""
        return build_rti(self.formulation, self.shift_matrices)

    @property
    def step_function(self) -> ca.Function:
        """The real-time-iteration step (:attr:`mpc.nmpc.rti.RTISolver.step`)."""
        return self.rti.step

    @cached_property
    def fallback_step(self) -> ca.Function:
        """``nmpc_fallback(warm) -> (voltage, warm_next)`` after a failed solve
        (:func:`mpc.nmpc.warmstart.fallback_function`)."""
        return fallback_function(self.layout, self.shift_matrices, self.limits.vmax)

    def codegen_function(self) -> ca.Function:
        """``nmpc_step(state, reference, warm) -> (voltage, warm_next)`` on ``sqpmethod``
        for C (:func:`mpc.nmpc.nlpsol.codegen_function`).

        Returns
        -------
        casadi.Function
        """
        return sqp_codegen_function(self.formulation, self.shift_matrices)

    # ------------------------------------------------------------------ warm starts
    def model_state(self, temperature_C: float, position_mm: float) -> np.ndarray:
        """(T, ξ) from the sensors: ξ = 1 − position / stroke, clipped to [0, 1].

        Parameters
        ----------
        temperature_C, position_mm : float
            Measured temperature [°C] and position [mm].

        Returns
        -------
        ndarray
        """
        xi = 1.0 - position_mm / (1e3 * self.params.stroke)
        return np.array([float(temperature_C), min(max(xi, 0.0), 1.0)])

    def initial_warm_start(self, state) -> np.ndarray:
        """A warm start for the first solve (:func:`mpc.nmpc.warmstart.initial_warm_start`).

        Parameters
        ----------
        state : array_like
            (T [°C], ξ).

        Returns
        -------
        ndarray
            Length :attr:`n_warm`.
        """
        return first_warm_start(self.formulation, state)

    @cached_property
    def shift_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(M_w, M_g): a solution one sample later (:func:`mpc.nmpc.warmstart.shift_matrices`)."""
        return build_shift_matrices(self.layout, self.node_times, self.limits.sample_time)

    def shift(self, warm) -> np.ndarray:
        """Shift a warm-start vector by one sample (primal and dual).

        Parameters
        ----------
        warm : array_like
            ``[w, λ_x, λ_g, u_previous]`` (:meth:`initial_warm_start`).

        Returns
        -------
        ndarray
        """
        return shift_warm_start(self.layout, self.shift_matrices, warm)

    def warm_primal_expression(self, state, primal):
        """:func:`mpc.nmpc.warmstart.warm_primal_expression` of this layout.

        Parameters
        ----------
        state : casadi.MX
            (T, ξ), replaces x_0.
        primal : casadi.MX
            The primal part of a warm start (n_w).

        Returns
        -------
        casadi.MX
        """
        return clipped_primal_expression(self.layout, state, primal)

    def node_reference(self, preview) -> np.ndarray:
        """Reference at the N + 1 nodes from a per-sample preview (``NodeGrid.node_reference``).

        Parameters
        ----------
        preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples (index 0: now).

        Returns
        -------
        ndarray
            N + 1 node references [mm].
        """
        return self.formulation.grid.node_reference(preview)

    @property
    def preview_length(self) -> int:
        """Reference samples the controller needs: up to the last node, ``node_samples[-1] + 1``."""
        return self.formulation.grid.preview_length

    def parameters(self, state, reference, previous_u) -> np.ndarray:
        """The NLP parameter vector (:meth:`mpc.nmpc.formulation.Formulation.parameters`).

        Parameters
        ----------
        state : array_like
            (T [°C], ξ).
        reference : array_like
            Node references [mm] (N + 1).
        previous_u : float
            The input applied at the previous sample.

        Returns
        -------
        ndarray
        """
        return self.formulation.parameters(state, reference, previous_u)

    # ------------------------------------------------------------------ solving
    def solve(self, state, reference, warm) -> tuple[NMPCPlan, np.ndarray]:
        """Solve once from ``state`` with the node reference and a warm start.

        Parameters
        ----------
        state : array_like
            (T [°C], ξ); offset-free (``settings.offset_free``): (T, ξ, d_a [°C]),
            the heat-balance disturbance held over the horizon.
        reference : array_like
            Position reference [mm] at the N + 1 nodes (node 0 is now); the
            offset-free controller passes the reference minus its d_y.
        warm : array_like
            Warm start (see :meth:`initial_warm_start`).

        Returns
        -------
        plan : NMPCPlan
        solution : ndarray
            The unshifted solution as a warm-start vector (u_previous = the applied u).
        """
        state = np.asarray(state, dtype=float).ravel()
        warm = np.asarray(warm, dtype=float)
        if self.settings.solver == "rti":
            return self._solve_rti(state, reference, warm)
        return self._solve_nlp(state, reference, warm)

    def _plan(self, w, u, **how) -> NMPCPlan:
        layout = self.layout
        return NMPCPlan(voltage=float(self.limits.vmax * math.sqrt(u[0])),
                        temperature=w[layout.temperature],
                        martensite_fraction=w[layout.martensite],
                        position=1e3 * self.params.stroke * (1 - w[layout.martensite]),
                        power_fraction=u, **how)

    def _solve_nlp(self, state, reference, warm):
        layout, s = self.layout, self.settings
        w0 = warm_primal(layout, state[:2], warm)
        if s.dual_warm_start:
            lam_x0, lam_g0 = np.split(warm[self.n_w:-1], [self.n_w])
        else:
            lam_x0, lam_g0 = np.zeros(self.n_w), np.zeros(self.n_g)
        lbx, ubx = layout.lbx.copy(), layout.ubx.copy()
        lbx[:2] = ubx[:2] = state[:2]
        result = self.solver(x0=w0, lam_x0=lam_x0, lam_g0=lam_g0,
                             p=self.parameters(state, reference, warm[-1]),
                             lbx=lbx, ubx=ubx, lbg=layout.lbg, ubg=layout.ubg)
        stats = self.solver.stats()
        w = np.asarray(result["x"]).ravel()
        g = np.asarray(result["g"]).ravel()
        infeasibility = float(np.max(np.maximum(layout.lbg - g, 0)
                                     + np.maximum(g - layout.ubg, 0),
                                     initial=0.0)) if np.all(np.isfinite(g)) else np.inf
        status = str(stats.get("return_status", ""))
        success = bool(np.all(np.isfinite(w)) and status in ACCEPTED_STATUS
                       and infeasibility <= s.fallback_infeasibility)
        solution = np.concatenate([w, np.asarray(result["lam_x"]).ravel(),
                                   np.asarray(result["lam_g"]).ravel(), [0.0]])
        u = np.clip((w if success else w0)[layout.power], 0.0, 1.0)
        solution[-1] = u[0]
        return self._plan(w, u, success=success, status=status,
                          iterations=int(stats.get("iter_count", -1))), solution

    def _solve_rti(self, state, reference, warm):
        # The step on preallocated buffers (RTIStepBuffer: no DM conversions), unless
        # ``solver`` was replaced.
        solver = self.solver
        call = self.rti.evaluate if solver is self.rti.step else solver
        _, warm_next, solution, residual, step_length = call(
            state, np.asarray(reference, float), warm)
        solution = np.asarray(solution, dtype=float).ravel()
        warm_next = np.asarray(warm_next, dtype=float).ravel()
        residual = float(residual)
        w = solution[:self.n_w]
        success = step_succeeded(solution, residual)
        # np.minimum(np.maximum(...)) is np.clip's arithmetic without its overhead
        u = np.minimum(np.maximum((w if success else warm)[self.layout.power], 0.0), 1.0)
        solution[-1] = u[0]
        status = "QP_Solved" if success else f"QP_Failed (residual {residual:.2g})"
        return self._plan(w, u, success=success, status=status, iterations=1,
                          step_length=float(step_length), warm_next=warm_next), solution

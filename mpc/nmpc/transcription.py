"""Transcriptions of an optimal control problem into NLP variables and constraints.

A transcription turns continuous dynamics ``xdot = f(x, u)`` over a horizon of
``N`` intervals into per-stage decision variables and equality constraints. It
is a pluggable object (rockit's idea): the NMPC asks for a
:class:`Discretisation` and does not care how the interval was integrated.

Both transcriptions here keep the stage-wise layout ``[x_k, u_k, z_k]`` (``z_k``
are helper variables, e.g. collocation states), so that the shifted warm start is
a block shift and structure-exploiting solvers (``fatrop``) see the OCP structure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from sma_casadi.stepsize import step_count

__all__ = ["Discretisation", "Transcription", "MultipleShooting", "DirectCollocation"]


@dataclass(frozen=True, eq=False)
class Discretisation:
    """Per-stage symbols and defect constraints of a transcribed horizon.

    Attributes
    ----------
    states : list of casadi.SX
        ``N + 1`` node states ``x_0 … x_N`` (each ``n_x × 1``).
    controls : list of casadi.SX
        ``N`` piecewise-constant inputs ``u_0 … u_{N-1}``.
    helpers : list of casadi.SX
        ``N`` per-interval helper variables (empty ``0 × 1`` for shooting).
    defects : list of casadi.SX
        ``N`` equality constraints (= 0), stage ``k`` linking ``x_k, u_k, z_k, x_{k+1}``.
    helper_guess : callable
        ``helper_guess(x_k, u_k) -> ndarray``: a consistent initial value of ``z_k``.
    flows : list of (casadi.Function, float) or None
        Shooting transcriptions: per interval ``k`` an integrator and the interval
        length ``h_k``, ``x_{k+1} = integrator(x_k, u_k, h_k)`` (the real-time
        iteration simulates and linearises with them; intervals with the same number
        of steps share one integrator).
        None where the interval is not an explicit map (collocation).
    """

    states: list
    controls: list
    helpers: list
    defects: list
    helper_guess: object = field(repr=False, default=None)
    flows: list | None = field(repr=False, default=None)


@runtime_checkable
class Transcription(Protocol):
    """What the NMPC needs of a transcription: ``discretise`` (see :class:`MultipleShooting`).

    A typing protocol (``isinstance`` works on it), implemented by
    :class:`MultipleShooting` and :class:`DirectCollocation`; not instantiated itself.

    Other Parameters
    ----------------
    *args, **kwargs
        None (a protocol has no constructor of its own).
    """

    def discretise(self, dynamics: ca.Function, n_x: int, n_u: int,
                   intervals) -> Discretisation:
        """Transcribe ``xdot = dynamics(x, u)`` over the given control intervals.

        Parameters
        ----------
        dynamics : casadi.Function
            ``(x, u) -> xdot``.
        n_x, n_u : int
            Sizes of the state and of the input.
        intervals : sequence of float
            Length of each of the N control intervals [s].

        Returns
        -------
        Discretisation
        """
        ...


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple shooting: each interval integrated by fixed-step RK4.

    Parameters
    ----------
    max_step : float
        Longest RK4 step [s]; an interval of length t takes ``ceil(t / max_step)``
        steps. The default resolves the first interval (10 ms) in 2 steps: at full
        power the ``paper`` wire heats by 8 °C per sample, across a transformation
        only σ = 3 °C wide, and the input applied now is the one that must be right.
        The defect is ``x_{k+1} − Φ(x_k, u_k)``.
    max_substeps : int or None
        Cap on the RK4 steps per interval (None: no cap). Long intervals of a slow
        (thick) wire are then integrated with longer steps: the thermal dynamics
        are affine in the power and slow there, and the cost of the linearisation
        grows with the number of steps (6 rather than 8: measured in docs/nmpc.md).
    """

    max_step: float = 0.005
    max_substeps: int | None = 6

    def discretise(self, dynamics: ca.Function, n_x: int, n_u: int,
                   intervals) -> Discretisation:
        """Transcribe ``xdot = dynamics(x, u)`` over the given control intervals.

        Parameters
        ----------
        dynamics : casadi.Function
            ``(x, u) -> xdot``.
        n_x, n_u : int
            Sizes of the state and of the input.
        intervals : sequence of float
            Length of each of the N control intervals [s] (they may differ).

        Returns
        -------
        Discretisation
        """
        x = ca.SX.sym("x", n_x)
        u = ca.SX.sym("u", n_u)
        h = ca.SX.sym("h")
        integrators = {}

        def integrator(steps):
            # One Function per step count, the interval length an input: a graded
            # grid of many lengths then needs only a few (compiled) integrators.
            if steps not in integrators:
                dt = h / steps
                xk = x
                for _ in range(steps):
                    k1 = dynamics(xk, u)
                    k2 = dynamics(xk + dt / 2 * k1, u)
                    k3 = dynamics(xk + dt / 2 * k2, u)
                    k4 = dynamics(xk + dt * k3, u)
                    xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                integrators[steps] = ca.Function(f"interval_flow_{steps}", [x, u, h], [xk])
            return integrators[steps]

        flows = []
        for length in (float(t) for t in intervals):
            steps = step_count(length, self.max_step)
            if self.max_substeps:
                steps = min(steps, self.max_substeps)
            flows.append((integrator(steps), length))
        horizon = len(intervals)
        states = [ca.SX.sym(f"x_{k}", n_x) for k in range(horizon + 1)]
        controls = [ca.SX.sym(f"u_{k}", n_u) for k in range(horizon)]
        helpers = [ca.SX(0, 1) for _ in range(horizon)]
        defects = [states[k + 1] - flows[k][0](states[k], controls[k], flows[k][1])
                   for k in range(horizon)]
        return Discretisation(states, controls, helpers, defects,
                              helper_guess=lambda xk, uk: np.zeros(0), flows=flows)


@dataclass(frozen=True)
class DirectCollocation:
    """Direct collocation on Legendre or Radau points, one element per interval.

    Parameters
    ----------
    degree : int
        Number of collocation points per interval; the helpers ``z_k`` are the
        ``degree`` collocation states of interval ``k``.
    scheme : {"legendre", "radau"}
        The collocation points (``casadi.collocation_points``); ``radau`` is do-mpc's.
    """

    degree: int = 3
    scheme: str = "legendre"

    def discretise(self, dynamics: ca.Function, n_x: int, n_u: int,
                   intervals) -> Discretisation:
        """Transcribe ``xdot = dynamics(x, u)`` with one collocation element per interval.

        Parameters
        ----------
        dynamics : casadi.Function
            ``(x, u) -> xdot``.
        n_x, n_u : int
            Sizes of the state and of the input.
        intervals : sequence of float
            Length of each of the N control intervals [s].

        Returns
        -------
        Discretisation
            No ``flows`` (collocation is not an explicit map): the real-time
            iteration refuses it.
        """
        horizon = len(intervals)
        d = self.degree
        tau = np.append(0.0, ca.collocation_points(d, self.scheme))
        # Lagrange basis: C[j, r] = dℓ_j/dτ at τ_r, D[j] = ℓ_j(1).
        C = np.zeros((d + 1, d + 1))
        D = np.zeros(d + 1)
        for j in range(d + 1):
            basis = np.poly1d([1.0])
            for r in range(d + 1):
                if r != j:
                    basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
            D[j] = basis(1.0)
            slope = np.polyder(basis)
            C[j] = [slope(t) for t in tau]
        states = [ca.SX.sym(f"x_{k}", n_x) for k in range(horizon + 1)]
        controls = [ca.SX.sym(f"u_{k}", n_u) for k in range(horizon)]
        helpers, defects = [], []
        for k in range(horizon):
            z = ca.SX.sym(f"z_{k}", n_x * d)
            points = [states[k]] + [z[i * n_x:(i + 1) * n_x] for i in range(d)]
            residuals = []
            for r in range(1, d + 1):
                slope = sum(C[j, r] * points[j] for j in range(d + 1))
                residuals.append(slope - intervals[k] * dynamics(points[r], controls[k]))
            end = sum(D[j] * points[j] for j in range(d + 1))
            helpers.append(z)
            defects.append(ca.vertcat(*residuals, states[k + 1] - end))
        return Discretisation(states, controls, helpers, defects,
                              helper_guess=lambda xk, uk: np.tile(np.asarray(xk, float), d))

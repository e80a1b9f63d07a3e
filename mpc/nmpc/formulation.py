"""The NMPC's optimal control problem as an NLP: the contract between it and its solvers.

:func:`build_formulation` transcribes the problem of :mod:`mpc.nmpc` (module
docstring) and returns a frozen :class:`Formulation`: the variable and constraint
:class:`NMPCLayout` (sizes, indices, bounds) and the :class:`NMPCSymbols` (decision
vector, parameters, cost, constraints, residuals, integrators). The solvers
(:mod:`mpc.nmpc.rti`, :mod:`mpc.nmpc.nlpsol`), the warm starts
(:mod:`mpc.nmpc.warmstart`) and code generation read only these.

Layout of w, stage by stage: ``[T_k, ξ_k, u_k, s_k, z_k]`` for k < N (z_k the
transcription's helpers), then ``[T_N, ξ_N, s_N]``; of g: ``[T_k − s_k, defects_k]``,
then ``T_N − s_N``. The NLP parameters are ``[reference (N + 1), u_previous,
position_now]``, then the ambient offset d_a of the offset-free NMPC
(``settings.offset_free``), which the integrators take as a second input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.model import SMAModel
from sma_casadi.parameters import Parameters

from .grid import NodeGrid
from .guides import POWER_FLOOR, curve_temperatures, guide_switches, voltage_of_power
from .settings import NMPCSettings
from .transcription import Discretisation

__all__ = ["NMPCLayout", "NMPCSymbols", "Formulation", "build_formulation", "ambient_unit_vector"]


def _read_only(values, dtype) -> np.ndarray:
    array = np.array(values, dtype=dtype)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class NMPCLayout:
    """Sizes, indices and bounds of the NLP's variables w and constraints g (read-only).

    Attributes
    ----------
    horizon : int
        N.
    n_w, n_g : int
        Lengths of w and g.
    stage_w, stage_g : int
        Variables and constraints of one stage k < N.
    power, slack, temperature, martensite : ndarray
        Indices into w of u_k (N), s_k (N + 1), T_k and ξ_k (N + 1 each).
    lbx, ubx : ndarray
        Bounds of w: u in [0, 1], s ≥ 0, the rest free (x_0 is fixed per solve).
    lbg, ubg : ndarray
        Bounds of g: ``T_k − s_k ≤ tmax − margin``, defects = 0.
    """

    horizon: int
    n_w: int
    n_g: int
    stage_w: int
    stage_g: int
    power: np.ndarray
    slack: np.ndarray
    temperature: np.ndarray
    martensite: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray

    @property
    def n_warm(self) -> int:
        """Length of a warm-start vector ``[w, λ_x, λ_g, u_previous]``."""
        return 2 * self.n_w + self.n_g + 1

    @property
    def inequality(self) -> np.ndarray:
        """Indices into g of the inequalities (the temperature limits)."""
        return np.flatnonzero(self.lbg != self.ubg)


@dataclass(frozen=True, eq=False)
class NMPCSymbols:
    """The NLP's CasADi symbols: ``min ‖r(w, p)‖² + c(w)`` s.t. ``lbg ≤ g(w, p) ≤ ubg``.

    Attributes
    ----------
    w : casadi.SX
        Decision vector (:class:`NMPCLayout`).
    p : casadi.SX
        Parameters ``[reference (N + 1), u_previous, position_now]`` (then
        ``ambient_offset`` when offset-free).
    f : casadi.SX
        Cost ``sumsqr(residuals) + linear_cost``.
    g : casadi.SX
        Constraints.
    residuals : casadi.SX
        r(w, p), the least-squares part of the cost.
    linear_cost : casadi.SX
        c(w), the exact L1 penalty ρ Σ s_k on the temperature slacks.
    discretisation : mpc.nmpc.transcription.Discretisation
        The transcription's stages; its ``flows`` (shooting) are the integrators
        ``x_{k+1} = flow(x_k, u_k, h_k)``.
    branch_flows : list of (casadi.Function, float) or None
        The same integrators with the hysteresis switch fixed by an input weight
        (1: heating branch, 0: cooling), ``flow(x, [u, weight], h)``; None without
        shooting flows.
    """

    w: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    residuals: ca.SX
    linear_cost: ca.SX
    discretisation: object
    branch_flows: list | None

    @property
    def nlp(self) -> dict:
        """The ``nlpsol`` problem ``{"x", "p", "f", "g"}``."""
        return {"x": self.w, "p": self.p, "f": self.f, "g": self.g}


@dataclass(frozen=True, eq=False)
class Formulation:
    """The NMPC problem, built once: what every solver of it consumes.

    Attributes
    ----------
    params : Parameters
        The prediction model's parameters.
    limits : ControllerLimits
        Sample time, vmax, tmax.
    settings : NMPCSettings
    grid : NodeGrid
    model : SMAModel
        The prediction model (``settings.model``).
    layout : NMPCLayout
    symbols : NMPCSymbols
    """

    params: Parameters
    limits: ControllerLimits
    settings: NMPCSettings
    grid: NodeGrid
    model: SMAModel
    layout: NMPCLayout
    symbols: NMPCSymbols

    @property
    def temperature_limit(self) -> float:
        """The prediction's limit tmax − margin [°C]."""
        return self.limits.tmax - self.settings.temperature_margin

    def parameters(self, state, reference, previous_u) -> np.ndarray:
        """The NLP parameter vector ``[reference (N + 1), u_previous, position_now]``
        (then ``ambient_offset`` when ``settings.offset_free``).

        Parameters
        ----------
        state : array_like
            (T [°C], ξ), then the ambient offset d_a [°C] when ``settings.offset_free``.
        reference : array_like
            Node references [mm] (N + 1).
        previous_u : float
            The input applied at the previous sample.

        Returns
        -------
        ndarray
        """
        position = 1e3 * self.params.stroke * (1 - float(state[1]))
        disturbance = [float(state[2])] if self.settings.offset_free else []
        return np.concatenate([np.asarray(reference, float).ravel(),
                               [previous_u, position], disturbance])


def ambient_unit_vector() -> np.ndarray:
    """The unit vector of the ambient temperature in θ (:meth:`Parameters.names` order).

    Returns
    -------
    ndarray
    """
    unit = np.zeros(len(Parameters.names()))
    unit[Parameters.names().index("ambient_temperature")] = 1.0
    return unit


def _fix_disturbance(disc, offset):
    """A discretisation whose controls ``(u_k, d_k)`` keep only u_k, d_k replaced by ``offset``.

    The flows keep both inputs (``flow(x, [u, d], h)``): the real-time iteration
    passes the estimated disturbance to them.
    """
    controls = [c[0] for c in disc.controls]
    symbols = ca.vertcat(*[c[1] for c in disc.controls])
    fixed = ca.repmat(offset, symbols.numel(), 1)
    defects = [ca.substitute(defect, symbols, fixed) for defect in disc.defects]
    return Discretisation(disc.states, controls, disc.helpers, defects,
                          helper_guess=disc.helper_guess, flows=disc.flows)


def build_formulation(params: Parameters, limits: ControllerLimits, settings: NMPCSettings,
                      grid: NodeGrid) -> Formulation:
    """Transcribe the NMPC problem on ``grid``.

    Parameters
    ----------
    params : Parameters
        The prediction model.
    limits : ControllerLimits
        vmax, tmax (the sample time is the grid's).
    settings : NMPCSettings
        Weights, margin, transcription, prediction model settings.
    grid : NodeGrid
        The interval lengths.

    Returns
    -------
    Formulation
    """
    s, p = settings, params
    model = SMAModel(s.model)
    theta = ca.DM(p.to_vector())
    vmax, n = limits.vmax, s.horizon
    intervals = list(grid.intervals)
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    voltage = voltage_of_power(u, vmax, POWER_FLOOR)
    # Offset-free: the heat balance's disturbance d_a (an offset of the ambient
    # temperature, entering through θ so that the hysteresis sees the same Ṫ) is a
    # second input of the integrators, held fixed over the horizon (an NLP parameter).
    offset = ca.SX.sym("ambient_offset")
    inputs = ca.vertcat(u, offset) if s.offset_free else u
    if s.offset_free:
        theta = theta + ca.DM(ambient_unit_vector()) * offset
    dynamics = ca.Function("sma_power_dynamics", [x, inputs],
                           [model.dynamics(x, voltage, theta)])
    disc = s.transcription.discretise(dynamics, 2, inputs.numel(), intervals)
    if s.offset_free:
        disc = _fix_disturbance(disc, offset)
    branch_flows = None
    if disc.flows is not None:
        weight = ca.SX.sym("heating_weight")
        branch_dynamics = ca.Function("sma_power_dynamics_branch",
                                      [x, ca.vertcat(inputs, weight)],
                                      [model.rate(x, voltage, theta, weight)])
        branch_flows = s.transcription.discretise(branch_dynamics, 2, inputs.numel() + 1,
                                                  intervals).flows
    slacks = [ca.SX.sym(f"s_{k}") for k in range(n + 1)]
    reference = ca.SX.sym("reference", n + 1)
    previous_u = ca.SX.sym("u_previous")
    position_now = ca.SX.sym("position_now")
    stroke_mm = 1e3 * p.stroke
    tlimit = limits.tmax - s.temperature_margin

    heat_guide, cool_guide = curve_temperatures(reference, p, tlimit)
    heat_on, cool_on = guide_switches(reference, position_now, s.guide_deadband, s.guide_rule)

    residuals, linear = [], 0
    blocks_w, blocks_g, lbg, ubg = [], [], [], []
    for k in range(n + 1):
        xk = disc.states[k]
        path = xk[0] - slacks[k]
        if k < n:
            blocks_w.append(ca.vertcat(xk, disc.controls[k], slacks[k], disc.helpers[k]))
            blocks_g.append(ca.vertcat(path, disc.defects[k]))
            lbg += [-ca.inf] + [0.0] * disc.defects[k].numel()
            ubg += [tlimit] + [0.0] * disc.defects[k].numel()
        else:
            blocks_w.append(ca.vertcat(xk, slacks[k]))
            blocks_g.append(path)
            lbg.append(-ca.inf)
            ubg.append(tlimit)
        linear += s.temperature_penalty * slacks[k]
        residuals.append(math.sqrt(s.slack_weight) * slacks[k])
        if k >= 1:
            # Node k stands for its interval: weights ∝ its length (an integral cost).
            scale = intervals[k - 1] / grid.interval
            position = stroke_mm * (1 - xk[1])
            residuals.append(math.sqrt(scale * s.position_weight) * (position - reference[k]))
            guide = math.sqrt(scale * s.guide_weight)
            residuals.append(guide * heat_on[k] * ca.fmax(heat_guide[k] - xk[0], 0))
            residuals.append(guide * cool_on[k] * ca.fmax(xk[0] - cool_guide[k], 0))
        if k < n:
            before = previous_u if k == 0 else disc.controls[k - 1]
            residuals.append(math.sqrt(s.rate_weight) * (disc.controls[k] - before))
    w = ca.vertcat(*blocks_w)
    g = ca.vertcat(*blocks_g)
    r = ca.vertcat(*residuals)
    n_w, n_g = w.numel(), g.numel()
    stage_w = blocks_w[0].numel()
    power = [k * stage_w + 2 for k in range(n)]
    slack = [k * stage_w + 3 for k in range(n)] + [n * stage_w + 2]
    temperature = np.array([k * stage_w for k in range(n + 1)])
    # Bounds: u in [0, 1], slack ≥ 0, x_0 fixed at solve time.
    lbx = np.full(n_w, -np.inf)
    ubx = np.full(n_w, np.inf)
    lbx[power], ubx[power] = 0.0, 1.0
    lbx[slack] = 0.0
    layout = NMPCLayout(
        horizon=n, n_w=n_w, n_g=n_g, stage_w=stage_w, stage_g=blocks_g[0].numel(),
        power=_read_only(power, int), slack=_read_only(slack, int),
        temperature=_read_only(temperature, int), martensite=_read_only(temperature + 1, int),
        lbx=_read_only(lbx, float), ubx=_read_only(ubx, float),
        lbg=_read_only(lbg, float), ubg=_read_only(ubg, float))
    p_sym = ca.vertcat(reference, previous_u, position_now, offset if s.offset_free else ca.SX())
    symbols = NMPCSymbols(w=w, p=p_sym,
                          f=ca.sumsqr(r) + linear, g=g, residuals=r, linear_cost=linear,
                          discretisation=disc, branch_flows=branch_flows)
    return Formulation(params=params, limits=limits, settings=settings, grid=grid,
                       model=model, layout=layout, symbols=symbols)

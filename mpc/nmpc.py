"""Nonlinear MPC of an SMA wire on the symbolic model (real-time iteration by default).

The optimal control problem over a horizon of ``N`` intervals, solved every sample:

    min  Σ_j ℓ_j [w_p (p_j − r_j)² + w_g (heat_j·max(T_H(r_j) − T_j, 0)²
                                          + cool_j·max(T_j − T_C(r_j), 0)²)]
         + w_Δ Σ_j (u_j − u_{j−1})² + Σ_j (ρ s_j + w_s s_j²)
    s.t. x_{j+1} = Φ(x_j, u_j)               (the pluggable transcription, RK4 multiple shooting)
         0 ≤ u_j ≤ 1,  T_j − s_j ≤ tmax − margin,  s_j ≥ 0,  x_0 = measured state

Formulation choices (see docs/nmpc.md):

- **Input u = (v / vmax)²**, the normalised electrical power. The heat input is v²/R,
  so with v itself as the decision variable every gradient vanishes at v = 0; in
  u the thermal dynamics are affine, and 0 ≤ u ≤ 1 is exactly 0 ≤ v ≤ vmax.
- **Temperature guides** ``T_H(r)``, ``T_C(r)``: the temperatures at which the major
  heating and cooling curves give the reference. Far from the transformation the
  hysteresis is flat (dξ/dT ≈ 1e-50 at ambient, ≈ 1e-13 at the top of a reversal,
  26 °C above the cooling curve), so the position cost alone has zero gradient and
  a gradient-based NMPC stays where it is. Where the reference rises (``heat_j``:
  above the node before it; node 1 compares with the measured position) T is
  pulled up to T_H(r_j), where it falls (``cool_j``) down to T_C(r_j)
  (:func:`guide_switches`); one-sided, and consistent with the position cost
  (on each branch the wire is at r exactly at that temperature), so the weight can
  stay small without biasing the tracking.
- **Soft temperature limit with an exact (L1) penalty** ρ s: ρ exceeds any
  multiplier the hard constraint would have, so the soft problem has the same
  solution whenever the hard one is feasible, and stays solvable when it is not.
- **Real-time iteration** (the default ``rti``, :mod:`mpc.rti`): one Gauss–Newton
  step per sample, linearised at a *simulation* of the shifted plan (consistent
  with the dynamics) with one-sided Jacobians of the hysteresis branch each
  interval moves along, condensed onto the inputs and solved by ``daqp``, then a
  line search on the nonlinear cost (the plan's predicted cost never rises). The
  shifted plan competes with copies of it that coast (power off) over part of
  the horizon: holding at the top of a reversal is a local minimum.
- **Shifted warm start** of primal and dual variables (stage blocks moved one
  sample, interpolated on the non-uniform grid, the last one repeated).

The model state is (T, ξ) with T measured and ξ = 1 − position / stroke (clipped
to [0, 1]) from the position sensor: the position is a direct measurement of ξ,
so no observer is needed on the nominal benchmark.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.model import ModelSettings, SMAModel
from sma_casadi.parameters import Parameters

from . import rti
from .transcription import MultipleShooting

__all__ = ["NMPCSettings", "NMPC", "NMPCPlan", "NMPCController", "bench_factory",
           "SOLVERS", "cooling_time_constant", "curve_temperatures", "graded_multiples",
           "guide_switches", "voltage_of_power"]

#: Solver presets (``settings.solver`` picks one).
SOLVERS = ("rti", "sqp-qrqp", "sqp-osqp", "ipopt", "fatrop")
#: Solver statuses whose result is used; anything else (QP failure, NaN, restoration
#: failure) falls back to the shifted previous plan. A real-time iteration stops at its
#: iteration limit by design.
ACCEPTED_STATUS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level",
                             "Maximum_Iterations_Exceeded", "SUCCESS"})
_POWER_FLOOR = 1e-6  # v = vmax √(u + floor): d(v²)/du ≠ 0 at u = 0, never NaN
#: Sane box for the warm-start states [°C]: a wild QP step must not poison the next
#: linearisation (exp/erf overflow); the measured x_0 is never clipped in T.
_T_WARM_BOX = (-50.0, 300.0)


def voltage_of_power(power_fraction, vmax: float, floor: float):
    """v = vmax √(u + floor) for the normalised power u ≥ 0 (and vmax √floor below 0).

    ``if_else``, not ``fmax(u, 0)``: CasADi differentiates ``fmax`` at the tie u = 0
    as ½, and the plan sits at u = 0 wherever it coasts. With half the slope there,
    every Gauss–Newton step that restarts the heating after a coast doubled the power
    it asked for, raised the cost, and the line search kept the start (at the top of
    the 0.5 Hz sine on ``paper`` the plan then stayed at the shifted one for several
    samples and the wire came down late).

    Parameters
    ----------
    power_fraction : casadi.SX or casadi.MX
        u = (v / vmax)².
    vmax : float
        [V].
    floor : float
        Keeps d(v²)/du finite and the square root real at u = 0.

    Returns
    -------
    casadi.SX or casadi.MX
        [V].
    """
    return vmax * ca.sqrt(ca.if_else(power_fraction >= 0, power_fraction, 0) + floor)


def graded_multiples(horizon: int, total: int) -> list[int]:
    """Interval lengths in samples, growing geometrically from 1, summing to about ``total``.

    Parameters
    ----------
    horizon : int
        Number of intervals N.
    total : int
        Horizon length in samples.

    Returns
    -------
    list of int
        Non-decreasing, the first is 1; the sum is within a few samples of ``total``.
    """
    if total <= horizon:
        return [1] * horizon
    low, high = 1.0, 2.0
    while sum(high ** j for j in range(horizon)) < total:
        high *= 2
    for _ in range(60):
        ratio = 0.5 * (low + high)
        short = sum(ratio ** j for j in range(horizon)) < total
        low, high = (ratio, high) if short else (low, ratio)
    multiples, previous = [], 1
    for j in range(horizon):
        previous = max(previous, int(round(low ** j)))
        multiples.append(previous)
    return multiples


def curve_temperatures(position_mm, params: Parameters, tlimit: float):
    """Temperatures at which the major heating and cooling curves give a position.

    The inverse of the erf curves with the logistic approximation
    Φ(z) ≈ 1/(1 + e^{−1.702 z}) of the Gaussian cdf: C has no ``erfinv``, and the
    guides and the feedforward start need no precision (|ΔΦ| < 0.01).

    Parameters
    ----------
    position_mm : casadi.SX or casadi.MX
        Position [mm] (clipped to 2–98 % of the stroke).
    params : Parameters
    tlimit : float
        Cap on the heating-curve temperature [°C].

    Returns
    -------
    (heating, cooling)
        [°C], same shape as ``position_mm``.
    """
    fraction = ca.fmin(ca.fmax(position_mm / (1e3 * params.stroke), 0.02), 0.98)
    logit = ca.log(fraction / (1 - fraction)) / 1.702
    return (ca.fmin(params.mu_plus + params.sigma_plus * logit, tlimit),
            params.mu_minus + params.sigma_minus * logit)


def guide_switches(reference, position_now, deadband: float, rule: str = "direction"):
    """Which temperature guide is on at each node: (heat, cool), 1 or 0 per node.

    ``direction``: node 1 compares its reference with the measured position (beyond
    ``deadband``, the noise of the sensor); every later node with the reference at
    the node before it, and keeps the previous node's switches where the two are
    equal (a held reference after a step keeps the step's guide). The wire follows
    the reference along the branch of the reference's own direction, so after a
    reversal within the horizon the guide changes side with it. ``measured`` (the
    first version, kept for comparison): every node compares with the measured
    position. Across a reversal that pulls the wrong way: descending towards the
    bottom of a sine, the nodes after it are still below the measured position, so
    the cooling guide held their temperature down where the wire has to be heated,
    and the plan's reheat came late (median RMSE at 1 Hz on ``paper``,
    ``experiments/nmpc_robustness.py``: 0.351 mm with ``measured``, 0.182 mm with
    ``direction``; docs/nmpc.md).

    Parameters
    ----------
    reference : casadi.SX or casadi.DM
        Node references, a column of N + 1 ≥ 2 [mm]; node 0 is now (its switches
        are those of node 1).
    position_now : casadi.SX or float
        Measured position [mm].
    deadband : float
        [mm]: ``direction`` at node 1, ``measured`` at every node.
    rule : {"direction", "measured"}
        The rule (see above).

    Returns
    -------
    heat, cool : casadi.SX or casadi.DM
        Columns like ``reference``: 1 where the heating (cooling) guide is on.
    """
    n = reference.numel() - 1
    if n < 1 or reference.size2() != 1:
        raise ValueError("guide_switches: reference must be a column of at least 2 nodes")
    if rule not in ("direction", "measured"):
        raise ValueError(f"guide_rule must be 'direction' or 'measured', not {rule!r}")
    measured = (ca.if_else(reference > position_now + deadband, 1.0, 0.0),
                ca.if_else(reference < position_now - deadband, 1.0, 0.0))
    if rule == "measured":
        return measured
    heat, cool = [measured[0][1]], [measured[1][1]]  # node 1 is measured either way
    for k in range(2, n + 1):
        rising, falling = reference[k] > reference[k - 1], reference[k] < reference[k - 1]
        heat.append(ca.if_else(rising, 1.0, ca.if_else(falling, 0.0, heat[-1])))
        cool.append(ca.if_else(falling, 1.0, ca.if_else(rising, 0.0, cool[-1])))
    return ca.vertcat(heat[0], *heat), ca.vertcat(cool[0], *cool)


def cooling_time_constant(params: Parameters) -> float:
    """Thermal time constant ρ c V / (h(T) A) of the wire [s], h at mid-transformation.

    Parameters
    ----------
    params : Parameters

    Returns
    -------
    float
        About 0.37 s for the ``paper`` wire, 3.8 s for ``flexinol_381um``.
    """
    return params.thermal_time_constant(0.5 * (params.mu_plus + params.mu_minus))


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the NMPC (formulation, horizon, solver).

    Parameters
    ----------
    horizon : int
        Number of control intervals N.
    interval : float or None
        Length [s] of the control intervals after the first one (the prediction's
        sample time), an integer multiple of the controller's sample time Ts; the
        first interval is always Ts, so the input applied now is held exactly as
        the model assumes. None: chosen from the model so that the horizon spans
        ``preview_time_constants`` cooling time constants (:func:`cooling_time_constant`):
        50 ms on the ``paper`` wire (0.96 s), 0.5 s on ``flexinol_381um`` (9.5 s).
        A reversal of the hysteresis needs a cooling of ~26 °C (``paper``) before
        the wire moves; a horizon shorter than that cannot see it coming.
    preview_time_constants : float
        Horizon length in cooling time constants when ``interval`` is None.
    grid : {"graded", "uniform"}
        ``uniform``: Ts, then N − 1 intervals of ``interval``. ``graded``: the same
        horizon length, the intervals growing geometrically from Ts
        (:func:`graded_multiples`): fine where the input applied soon is decided,
        coarse at the end, which only needs to see the slow cooling. On the thick
        wire a uniform 0.5 s grid samples a 2 Hz reference at one phase only.
    transcription : object
        A transcription (:class:`~mpc.transcription.MultipleShooting`,
        :class:`~mpc.transcription.DirectCollocation`) with ``discretise(...)``.
    solver : str
        One of :data:`SOLVERS`: ``rti`` (the default: one Gauss–Newton step per
        sample with the ``qp_solver`` QP and a line search, all in one CasADi
        Function, :mod:`mpc.rti`; code-generated by ``sma-casadi codegen``),
        ``sqp-qrqp`` (CasADi ``sqpmethod`` with ``qrqp``, Gauss–Newton Hessian, full
        steps, ``max_iter`` iterations), ``sqp-osqp``, ``ipopt`` (exact Hessian, the
        reference) or ``fatrop``. ``rti`` needs a shooting transcription.
    qp_solver : str
        The QP solver of ``rti`` (a CasADi conic plugin, see :data:`mpc.rti.QP_OPTIONS`).
        ``daqp`` by measurement (``benchmarks/nmpc_solvers.py``): ``qrqp`` reports
        convergence on these QPs with bounds violated (|pr| ≈ 3), ``qpoases`` gives
        the same steps slightly slower, ``osqp`` is much slower.
    max_iter : int
        Iteration limit per sample of the ``sqp-*`` solvers (1: the same QP as
        ``rti``; also what :meth:`NMPC.codegen_function` uses); Ipopt and fatrop
        get at least 50.
    dual_warm_start : bool
        Pass the shifted multipliers to the solver (``qrqp`` takes its initial active
        set from them). False: zero multipliers every sample.
    tolerance : float
        Primal/dual stopping tolerance of the solver.
    position_weight : float
        w_p [1/mm²] on the predicted position error.
    rate_weight : float
        w_Δ on the change of normalised power u between intervals (and from the
        previously applied input).
    guide_weight : float
        w_g [1/°C²] on the one-sided distance to the heating (cooling) curve
        temperature of the reference; breaks the flat dead zones of the hysteresis.
    guide_deadband : float
        The guides are on only where the reference differs from the measured
        position by more than this [mm] (``direction``: at node 1, whose switches
        later nodes inherit while the reference holds; ``measured``: every node).
    guide_rule : {"direction", "measured"}
        Which guide is on at each node (:func:`guide_switches`): ``direction`` of
        the reference (the default), or the side of the measured position (the
        first version, for comparison).
    temperature_penalty : float
        ρ [1/°C], the exact L1 penalty on the temperature slack.
    slack_weight : float
        w_s [1/°C²], a small quadratic term on the slack (unique minimiser).
    temperature_margin : float
        The prediction keeps T ≤ tmax − margin [°C], for the discretisation error
        of the prediction and for temperatures between nodes.
    switch_smoothing : float
        Width ε [°C/s] of the heating/cooling switch in the prediction model
        (the plant's is 0.01). On slow references the wire cools at ~1 °C/s, and a
        wide switch mixes the flat heating branch into the predicted cooling: the
        plan cooled too far and the wire ran 0.1–0.3 mm below the descending
        reference. ``paper``, 0.005 / 0.01 / 0.02 / 0.05 Hz: RMSE 0.155 / 0.154 /
        0.148 / 0.080 mm with 0.5 (the earlier default; ``experiments/full_benchmark.py``
        at commit fa31dfc, with the direction guides and the power-derivative fix),
        0.039 / 0.108 / 0.054 / 0.012 with 0.2 (session 2, commit 8b8618b, had
        0.024 / 0.104 / 0.039 / 0.074 with the old guides); at 0.5 and 1 Hz the
        median RMSE of ``experiments/nmpc_robustness.py`` is the same within
        0.001 mm. The real-time iteration's
        Jacobians are one-sided (``branch_jacobians``), so a sharp switch does not
        make its QPs harder.
    regularisation : float
        Added to the diagonal of the Gauss–Newton Hessian (a Levenberg–Marquardt
        damping of the step); keeps the QP strictly convex in every variable.
    fallback_infeasibility : float
        A solve whose result violates the constraints by more than this [°C or
        fraction] is a failure (then the shifted previous plan is applied). A
        real-time iteration is not converged at every sample (the iterate is
        refined over the next samples), so this only catches broken solves.
    jit : bool
        Compile the whole NLP functions of the ``nlpsol`` solvers (``sqp-*``, ``ipopt``,
        ``fatrop``) with the system C compiler: faster steps, but a build of tens of
        seconds. ``rti`` compiles only its stage functions (``compile_stages``).
    compile_stages : bool
        ``rti``: compile the stage integrators, their Jacobians, the residuals and the
        merit with the system C compiler (a few seconds once per process and model;
        interpreted when no compiler is found).
    branch_jacobians : bool
        ``rti``: linearise each interval on the hysteresis branch it moves along
        (:func:`mpc.rti._stage_functions`); False: the smoothed switch's Jacobian,
        which at a hold averages the branches (kept for comparison).
    line_search : bool
        ``rti``: backtrack along the Gauss–Newton direction on the nonlinear cost
        (``step_lengths``); False takes the full step.
    step_lengths : tuple of float
        ``rti``: the steps along the Gauss–Newton direction tried together by the
        line search (then 0: keep the start). Far from the linearisation point (a
        reversal late in the horizon) the full step can raise the cost where a
        short one lowers it. ``experiments/nmpc_robustness.py`` on ``paper``, worst
        of 18 runs at 0.2 Hz: 0.004 mm with 0.1 added to (1, ½, ¼), 0.014 mm
        without; the same at 0.5 and 1 Hz (docs/nmpc.md).
    coast_fractions : tuple of float
        ``rti`` with the line search: the shifted plan competes (on the nonlinear
        cost) with copies of it whose power is off over these fractions of the
        horizon, and the best is linearised. Holding at the top of a reversal is
        a local minimum (the wire moves only after ~26 °C of cooling), which no
        small step leaves.
    feedforward_start : bool
        ``rti`` with the line search: the quasi-static feedforward (the steady-state
        power at the major-curve temperature of each node's reference, heating curve
        where the reference rises) and its coasted copies also compete as starts.
        Since the power-derivative fix (:func:`voltage_of_power`) it matters little
        on ``paper``: median RMSE of ``experiments/nmpc_robustness.py`` 0.003 mm with
        it, 0.006 without at 0.2 Hz, the same at 0.5 and 1 Hz (before the fix it
        halved the error at 1 Hz; docs/nmpc.md).
    """

    horizon: int = 20
    interval: float | None = None
    preview_time_constants: float = 2.5
    grid: str = "uniform"
    transcription: object = field(default_factory=MultipleShooting)
    solver: str = "rti"
    qp_solver: str = "daqp"
    max_iter: int = 1
    dual_warm_start: bool = True
    tolerance: float = 1e-6
    position_weight: float = 1.0
    rate_weight: float = 1e-3
    guide_weight: float = 1e-4
    guide_deadband: float = 0.05
    guide_rule: str = "direction"
    step_lengths: tuple = (1.0, 0.5, 0.25, 0.1)
    temperature_penalty: float = 1e3
    slack_weight: float = 1.0
    temperature_margin: float = 0.5
    switch_smoothing: float = 0.2
    regularisation: float = 1e-8
    fallback_infeasibility: float = 50.0
    jit: bool = False
    compile_stages: bool = True
    branch_jacobians: bool = True
    line_search: bool = True
    coast_fractions: tuple = (0.25,)
    feedforward_start: bool = True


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
    """The NMPC problem and its solver (no closed-loop state; see :class:`NMPCController`).

    Parameters
    ----------
    model_params : Parameters
        The prediction model (nominal; the plant may differ).
    limits : ControllerLimits
        Sample time, vmax, tmax.
    settings : NMPCSettings, optional

    Attributes
    ----------
    n_warm : int
        Length of the warm-start vector ``[w, λ_x, λ_g, u_previous]``.
    interval : float
        Length of the intervals after the first [s] (``settings.interval`` resolved).
    intervals : list of float
        The N interval lengths [s].
    node_times : ndarray
        The N + 1 node times from now [s] (where ``reference`` is given).
    steps_per_interval : int
        Controller samples per control interval.
    """

    def __init__(self, model_params: Parameters, limits: ControllerLimits | None = None,
                 settings: NMPCSettings | None = None):
        self.params = model_params
        self.limits = limits or ControllerLimits()
        self.settings = settings or NMPCSettings()
        s = self.settings
        if s.solver not in SOLVERS:
            raise ValueError(f"unknown NMPC solver {s.solver!r}; available: {', '.join(SOLVERS)}")
        ts = self.limits.sample_time
        interval = s.interval or self.default_interval(model_params, ts, s)
        ratio = interval / ts
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"interval {interval} s is not a multiple of the sample time "
                             f"{ts} s")
        self.interval = interval
        self.steps_per_interval = int(round(ratio))
        if s.line_search and s.solver == "rti" and not (
                s.step_lengths and all(0 < a <= 1 for a in s.step_lengths)):
            raise ValueError(f"step_lengths must be a non-empty tuple of steps in (0, 1], "
                             f"not {s.step_lengths!r}")
        if s.grid not in ("uniform", "graded"):
            raise ValueError(f"grid must be 'uniform' or 'graded', not {s.grid!r}")
        multiples = ([1] + [self.steps_per_interval] * (s.horizon - 1) if s.grid == "uniform"
                     else graded_multiples(s.horizon, 1 + self.steps_per_interval
                                           * (s.horizon - 1)))
        #: Interval lengths [s]: Ts, then N − 1 of ``interval`` (uniform) or growing.
        self.intervals = [ts * m for m in multiples]
        self.node_times = np.concatenate([[0.0], np.cumsum(self.intervals)])
        #: Node indices into the per-sample reference preview.
        self.node_samples = np.concatenate([[0], np.cumsum(multiples)]).astype(int)
        self.model = SMAModel(ModelSettings(switch_smoothing=s.switch_smoothing))
        self._build_nlp()

    @staticmethod
    def default_interval(params: Parameters, sample_time: float,
                         settings: NMPCSettings) -> float:
        """The interval for ``settings.interval = None``: a multiple of Ts such that the
        horizon spans ``preview_time_constants`` cooling time constants.

        Parameters
        ----------
        params : Parameters
        sample_time : float
            Ts [s].
        settings : NMPCSettings

        Returns
        -------
        float
            [s]
        """
        span = settings.preview_time_constants * cooling_time_constant(params)
        per_interval = (span - sample_time) / max(settings.horizon - 1, 1)
        return sample_time * max(1, round(per_interval / sample_time))

    # ------------------------------------------------------------------ problem
    def _build_nlp(self) -> None:
        s, p = self.settings, self.params
        theta = ca.DM(p.to_vector())
        vmax, n = self.limits.vmax, s.horizon
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u")
        voltage = voltage_of_power(u, vmax, _POWER_FLOOR)
        dynamics = ca.Function("sma_power_dynamics", [x, u],
                               [self.model.dynamics(x, voltage, theta)])
        disc = s.transcription.discretise(dynamics, 2, 1, self.intervals)
        self._disc = disc
        # The same integrators with the hysteresis switch fixed at an input weight
        # (1: heating branch, 0: cooling): the real-time iteration takes its
        # one-sided Jacobians from them (mpc/rti.py).
        self._branch_flows = None
        if disc.flows is not None:
            weight = ca.SX.sym("heating_weight")
            branch_dynamics = ca.Function("sma_power_dynamics_branch",
                                          [x, ca.vertcat(u, weight)],
                                          [self.model.rate(x, voltage, theta, weight)])
            self._branch_flows = s.transcription.discretise(branch_dynamics, 2, 2,
                                                            self.intervals).flows
        slacks = [ca.SX.sym(f"s_{k}") for k in range(n + 1)]
        reference = ca.SX.sym("reference", n + 1)
        previous_u = ca.SX.sym("u_previous")
        position_now = ca.SX.sym("position_now")
        stroke_mm = 1e3 * p.stroke
        tlimit = self.limits.tmax - s.temperature_margin

        heat_guide, cool_guide = curve_temperatures(reference, p, tlimit)
        heat_on, cool_on = guide_switches(reference, position_now, s.guide_deadband,
                                          s.guide_rule)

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
                scale = self.intervals[k - 1] / self.interval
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
        self._residuals, self._linear_cost = r, linear
        f = ca.sumsqr(r) + linear
        nlp_p = ca.vertcat(reference, previous_u, position_now)
        self.n_w, self.n_g = w.numel(), g.numel()
        self._stage_w = blocks_w[0].numel()
        self._stage_g = blocks_g[0].numel()
        self.n_warm = 2 * self.n_w + self.n_g + 1
        self._lbg = np.array(lbg, dtype=float)
        self._ubg = np.array(ubg, dtype=float)
        # Bounds: u in [0, 1], slack ≥ 0, x_0 fixed at solve time.
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        self._iu = np.array([k * self._stage_w + 2 for k in range(n)])
        self._is = np.array([k * self._stage_w + 3 for k in range(n)] + [n * self._stage_w + 2])
        self._iT = np.array([k * self._stage_w for k in range(n + 1)])
        self._ixi = self._iT + 1
        lbx[self._iu], ubx[self._iu] = 0.0, 1.0
        lbx[self._is] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._nlp = {"x": w, "p": nlp_p, "f": f, "g": g}
        # Gauss–Newton Hessian of the Lagrangian: 2 JᵀJ of the residuals (the
        # linear penalty and the constraints contribute nothing), always ≥ 0 so
        # the QPs are convex and the active-set QP solver cannot stall on them.
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", self.n_g)
        jac = ca.jacobian(r, w)
        hess = lam_f * (2 * ca.mtimes(jac.T, jac) + s.regularisation * ca.SX.eye(self.n_w))
        self._gauss_newton = ca.Function("nlp_hess_l", [w, nlp_p, lam_f, lam_g], [hess])

    def solver_options(self, solver: str | None = None) -> tuple[str, dict]:
        """The nlpsol plugin and options for ``settings.solver`` (or ``solver``).

        Parameters
        ----------
        solver : str, optional
            One of :data:`SOLVERS`; default ``settings.solver``.

        Returns
        -------
        (str, dict)
        """
        s = self.settings
        solver = solver or s.solver
        common = {"error_on_fail": False}
        if s.jit:
            common.update(jit=True, compiler="shell", jit_options={"flags": ["-O2"]})
        if solver == "ipopt":
            return "ipopt", {**common, "print_time": False,
                             "ipopt": {"print_level": 0, "max_iter": max(s.max_iter, 50),
                                       "tol": s.tolerance, "sb": "yes",
                                       "warm_start_init_point": "yes", "mu_init": 1e-3}}
        if solver == "fatrop":
            return "fatrop", {**common, "print_time": False, "structure_detection": "auto",
                              "equality": [bool(e) for e in self._lbg == self._ubg],
                              "fatrop": {"print_level": 0, "max_iter": max(s.max_iter, 50),
                                         "tol": s.tolerance}}
        qpsol = "qrqp" if solver == "rti" else solver.split("-", 1)[1]
        max_iter = 1 if solver == "rti" else s.max_iter
        qp_options = ({"print_iter": False, "print_header": False, "print_info": False,
                       "error_on_fail": False} if qpsol == "qrqp" else
                      {"osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7},
                       "warm_start_primal": True, "warm_start_dual": True,
                       "error_on_fail": False})
        # max_iter_ls = 0: full steps. A Gauss–Newton step from a shifted warm start
        # is the real-time iteration; a line search only adds trial points (and NaNs
        # from wild ones) without improving the closed loop.
        return "sqpmethod", {**common, "qpsol": qpsol, "qpsol_options": qp_options,
                             "hess_lag": self._gauss_newton, "max_iter": max_iter,
                             "max_iter_ls": 0, "tol_pr": s.tolerance, "tol_du": s.tolerance,
                             "print_header": False, "print_iteration": False,
                             "print_status": False, "print_time": False}

    @cached_property
    def solver(self) -> ca.Function:
        """The solver (built on first use): the RTI step Function for ``rti``, else an nlpsol."""
        if self.settings.solver == "rti":
            return self.step_function
        plugin, options = self.solver_options()
        return ca.nlpsol("nmpc", plugin, self._nlp, options)

    @cached_property
    def step_function(self) -> ca.Function:
        """The real-time-iteration step (:func:`mpc.rti.rti_step_function`)."""
        return rti.rti_step_function(self)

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
        """A warm-start vector for the first solve from ``state = (T, ξ)``.

        The primal guess holds the state with u = 0 (a consistent, feasible plan);
        the duals are zero. The dead zone is handled by the formulation (power
        input and temperature guide), not by this guess.

        Parameters
        ----------
        state : array_like
            (T [°C], ξ).

        Returns
        -------
        ndarray
            ``[w (n_w), λ_x (n_w), λ_g (n_g), u_previous]``, length :attr:`n_warm`.
        """
        state = np.asarray(state, dtype=float).ravel()
        w = np.zeros(self.n_w)
        n = self.settings.horizon
        helper = np.asarray(self._disc.helper_guess(state, 0.0), dtype=float)
        for k in range(n):
            base = k * self._stage_w
            w[base:base + 2] = state
            w[base + 4:base + self._stage_w] = helper
        w[n * self._stage_w:n * self._stage_w + 2] = state
        return np.concatenate([w, np.zeros(self.n_w + self.n_g), [0.0]])

    @cached_property
    def shift_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear maps (M_w, M_g) moving a solution one sample Ts later in time.

        New node j sits at old time ``node_times[j] + Ts``: states, slacks and their
        multipliers are interpolated between the old nodes around it; inputs,
        helpers and defect multipliers come from the old interval containing it.
        On a uniform grid this is the classic block shift (last block repeated).
        """
        n, sw, sg = self.settings.horizon, self._stage_w, self._stage_g
        old = self.node_times
        new = np.minimum(old + self.limits.sample_time, old[-1])
        mw = np.zeros((self.n_w, self.n_w))
        mg = np.zeros((self.n_g, self.n_g))

        def node_weights(t):
            i = min(int(np.searchsorted(old, t, side="right")) - 1, n - 1)
            a = (t - old[i]) / (old[i + 1] - old[i])
            return [(i, 1.0 - a), (i + 1, a)]

        def node_offset(k):
            return k * sw

        for j in range(n + 1):
            for i, weight in node_weights(new[j]):
                for r in (0, 1):  # T, ξ
                    mw[node_offset(j) + r, node_offset(i) + r] += weight
                slack_new = j * sw + 3 if j < n else n * sw + 2
                slack_old = i * sw + 3 if i < n else n * sw + 2
                mw[slack_new, slack_old] += weight
                mg[j * sg, i * sg] += weight  # path constraint of the node
            if j < n:
                source = min(int(np.searchsorted(old, new[j], side="right")) - 1, n - 1)
                mw[j * sw + 2, source * sw + 2] = 1.0  # input
                for r in range(4, sw):  # helpers
                    mw[j * sw + r, source * sw + r] = 1.0
                for r in range(1, sg):  # defects
                    mg[j * sg + r, source * sg + r] = 1.0
        return mw, mg

    def shift(self, warm) -> np.ndarray:
        """Shift a warm-start vector by one sample (primal and dual, see :attr:`shift_matrices`).

        Parameters
        ----------
        warm : array_like
            ``[w, λ_x, λ_g, u_previous]`` (:meth:`initial_warm_start`).

        Returns
        -------
        ndarray
        """
        warm = np.asarray(warm, dtype=float)
        mw, mg = self.shift_matrices
        w, lam_x, lam_g = np.split(warm[:-1], [self.n_w, 2 * self.n_w])
        return np.concatenate([mw @ w, mw @ lam_x, mg @ lam_g, warm[-1:]])

    def node_reference(self, preview) -> np.ndarray:
        """Reference at the N + 1 nodes from a per-sample preview.

        Node k stands for the interval around it (its cost is weighted by the
        interval's length), so it gets the mean of the reference over the samples
        within half an interval of it, not the single sample at it: a coarse grid
        would otherwise alias a fast reference (on the thick wire's 0.5 s grid a
        2 Hz sine is seen at one phase, as a constant far from its middle).

        Parameters
        ----------
        preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples (index 0: now).

        Returns
        -------
        ndarray
            N + 1 node references [mm].
        """
        preview = np.asarray(preview, dtype=float).ravel()
        last = preview.size - 1
        half = self._node_half_widths
        low = np.clip(self.node_samples - half, 0, last)
        high = np.clip(self.node_samples + half, 0, last)
        total = np.concatenate([[0.0], np.cumsum(preview)])
        return (total[high + 1] - total[low]) / (high - low + 1)

    @cached_property
    def _node_half_widths(self) -> np.ndarray:
        steps = np.diff(self.node_samples)
        return np.concatenate([[0], steps // 2]).astype(int)

    @property
    def preview_length(self) -> int:
        """Reference samples the controller needs: up to the last node, ``node_samples[-1] + 1``."""
        return int(self.node_samples[-1]) + 1

    # ------------------------------------------------------------------ solving
    def _bounds(self, state):
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:2] = ubx[:2] = state
        return lbx, ubx

    def _warm_primal(self, state, warm):
        """The primal warm start with x_0 = state and the node states kept sane."""
        w0 = np.array(warm[:self.n_w], dtype=float)
        w0[self._iT] = np.clip(w0[self._iT], *_T_WARM_BOX)
        w0[self._ixi] = np.clip(w0[self._ixi], 0.0, 1.0)
        w0[:2] = state
        return w0

    def warm_primal_expression(self, state, primal):
        """:meth:`_warm_primal` on CasADi symbols (``state`` already clipped).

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
        low = np.full(self.n_w, -1e300)
        high = np.full(self.n_w, 1e300)
        low[self._iT], high[self._iT] = _T_WARM_BOX
        low[self._ixi], high[self._ixi] = 0.0, 1.0
        w0 = ca.fmin(ca.fmax(primal, ca.DM(low)), ca.DM(high))
        return ca.vertcat(state, w0[2:])

    def parameters(self, state, reference, previous_u) -> np.ndarray:
        """The NLP parameter vector ``[reference (N + 1), u_previous, position_now]``.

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
        position = 1e3 * self.params.stroke * (1 - float(state[1]))
        return np.concatenate([np.asarray(reference, float).ravel(), [previous_u, position]])

    def solve(self, state, reference, warm) -> tuple[NMPCPlan, np.ndarray]:
        """Solve once from ``state`` with the node reference and a warm start.

        Parameters
        ----------
        state : array_like
            (T [°C], ξ).
        reference : array_like
            Position reference [mm] at the N + 1 nodes (node 0 is now).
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
        w0 = self._warm_primal(state, warm)
        if self.settings.dual_warm_start:
            lam_x0, lam_g0 = np.split(warm[self.n_w:-1], [self.n_w])
        else:
            lam_x0, lam_g0 = np.zeros(self.n_w), np.zeros(self.n_g)
        lbx, ubx = self._bounds(state)
        result = self.solver(x0=w0, lam_x0=lam_x0, lam_g0=lam_g0,
                             p=self.parameters(state, reference, warm[-1]),
                             lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        stats = self.solver.stats()
        w = np.asarray(result["x"]).ravel()
        g = np.asarray(result["g"]).ravel()
        infeasibility = float(np.max(np.maximum(self._lbg - g, 0) + np.maximum(g - self._ubg, 0),
                                     initial=0.0)) if np.all(np.isfinite(g)) else np.inf
        status = str(stats.get("return_status", ""))
        success = bool(np.all(np.isfinite(w)) and status in ACCEPTED_STATUS
                       and infeasibility <= self.settings.fallback_infeasibility)
        solution = np.concatenate([w, np.asarray(result["lam_x"]).ravel(),
                                   np.asarray(result["lam_g"]).ravel(), [0.0]])
        u = np.clip(w[self._iu], 0.0, 1.0) if success else np.clip(w0[self._iu], 0.0, 1.0)
        solution[-1] = u[0]
        plan = NMPCPlan(voltage=float(self.limits.vmax * math.sqrt(u[0])),
                        temperature=w[self._iT], martensite_fraction=w[self._ixi],
                        position=1e3 * self.params.stroke * (1 - w[self._ixi]),
                        power_fraction=u, success=success, status=status,
                        iterations=int(stats.get("iter_count", -1)))
        return plan, solution

    def _solve_rti(self, state, reference, warm):
        _, warm_next, solution, residual, step_length = self.solver(
            state, np.asarray(reference, float), warm)
        solution = np.asarray(solution).ravel()
        warm_next = np.asarray(warm_next).ravel()
        residual = float(residual)
        w = solution[:self.n_w]
        success = bool(np.all(np.isfinite(solution)) and residual <= rti.QP_RESIDUAL_TOLERANCE)
        u = np.clip(w[self._iu], 0.0, 1.0) if success else \
            np.clip(warm[self._iu], 0.0, 1.0)
        solution[-1] = u[0]
        plan = NMPCPlan(voltage=float(self.limits.vmax * math.sqrt(u[0])),
                        temperature=w[self._iT], martensite_fraction=w[self._ixi],
                        position=1e3 * self.params.stroke * (1 - w[self._ixi]),
                        power_fraction=u, success=success,
                        status="QP_Solved" if success else f"QP_Failed (residual {residual:.2g})",
                        iterations=1, step_length=float(step_length), warm_next=warm_next)
        return plan, solution

    # ------------------------------------------------------------------ code generation
    def codegen_function(self) -> ca.Function:
        """``nmpc_step(state[2], reference[H], warm[n]) -> (voltage, warm_next)`` for C.

        One NMPC sample as a CasADi ``Function`` built on ``sqpmethod`` with
        ``qrqp``, the Gauss–Newton Hessian and full steps, ``settings.max_iter`` SQP
        iterations (whatever ``settings.solver`` is; 1 = real-time iteration), so
        that ``Function.generate`` produces self-contained C. It is the same
        arithmetic as :meth:`solve` followed by :meth:`shift`.

        - ``state``: (T [°C], ξ); ξ is clipped to [0, 1] (ξ = 1 − position/stroke).
        - ``reference``: position reference [mm] at the H = N + 1 node times
          :attr:`node_times` from now (t, t + Ts, t + Ts + interval, …).
        - ``warm``: the previous call's ``warm_next`` (first call:
          :meth:`initial_warm_start`), ``[w, λ_x, λ_g, u_previous]``.
        - ``voltage``: to apply now [V], in [0, vmax].
        - ``warm_next``: the solution shifted by one sample (primal and dual).

        No fallback inside: a C caller that wants one keeps the previous
        ``warm_next`` and applies its first input when ``voltage`` is not finite.
        """
        s = self.settings
        options = dict(self.solver_options("rti" if s.solver == "rti" else "sqp-qrqp")[1])
        for key in ("jit", "compiler", "jit_options"):
            options.pop(key, None)
        solver = ca.nlpsol("nmpc_sqp", "sqpmethod", self._nlp, options)
        state = ca.MX.sym("state", 2)
        reference = ca.MX.sym("reference", s.horizon + 1)
        warm = ca.MX.sym("warm", self.n_warm)
        clipped = ca.vertcat(state[0], ca.fmin(ca.fmax(state[1], 0), 1))
        w0 = self.warm_primal_expression(clipped, warm[:self.n_w])
        if s.dual_warm_start:
            lam_x0 = warm[self.n_w:2 * self.n_w]
            lam_g0 = warm[2 * self.n_w:2 * self.n_w + self.n_g]
        else:
            lam_x0, lam_g0 = ca.DM.zeros(self.n_w), ca.DM.zeros(self.n_g)
        previous_u = warm[-1]
        fixed = np.zeros(self.n_w)
        fixed[:2] = 1
        select = ca.DM(np.diag(fixed))
        lbx = ca.mtimes(select, ca.vertcat(clipped, ca.DM.zeros(self.n_w - 2))) + \
            ca.DM(np.where(fixed > 0, 0.0, self._lbx))
        ubx = ca.mtimes(select, ca.vertcat(clipped, ca.DM.zeros(self.n_w - 2))) + \
            ca.DM(np.where(fixed > 0, 0.0, self._ubx))
        position_now = 1e3 * self.params.stroke * (1 - clipped[1])
        result = solver(x0=w0, lam_x0=lam_x0, lam_g0=lam_g0,
                        p=ca.vertcat(reference, previous_u, position_now), lbx=lbx, ubx=ubx,
                        lbg=self._lbg, ubg=self._ubg)
        u0 = ca.fmin(ca.fmax(result["x"][int(self._iu[0])], 0), 1)
        voltage = self.limits.vmax * ca.sqrt(u0)
        mw, mg = (ca.sparsify(ca.DM(m)) for m in self.shift_matrices)
        warm_next = ca.vertcat(ca.mtimes(mw, result["x"]), ca.mtimes(mw, result["lam_x"]),
                               ca.mtimes(mg, result["lam_g"]), u0)
        return ca.Function("nmpc_step", [state, reference, warm], [voltage, warm_next],
                           ["state", "reference", "warm"], ["voltage", "warm_next"])


class NMPCController:
    """The NMPC as a Python-stepped controller for :func:`sma_casadi.closedloop.run_closed_loop`.

    Parameters
    ----------
    model_params : Parameters
        The prediction model.
    limits : ControllerLimits
    settings : NMPCSettings, optional
    name : str
    keep_plans : bool
        Keep every solve's :class:`NMPCPlan` in :attr:`plans`.

    Attributes
    ----------
    failures : int
        Samples whose solve failed; the shifted previous plan was applied.
    plans : list of NMPCPlan
        Every solve of the current run (when ``keep_plans``).
    build_time : float
        Wall time to build the problem and its solver [s].
    cold_solve_time : float
        Wall time of the first solve of the run [s].
    """

    def __init__(self, model_params: Parameters, limits: ControllerLimits | None = None,
                 settings: NMPCSettings | None = None, name: str = "nmpc",
                 keep_plans: bool = False):
        start = _time.perf_counter()
        self.problem = NMPC(model_params, limits, settings)
        self.problem.solver  # noqa: B018  (build now, so that build time is not a solve)
        self.problem.shift_matrices  # noqa: B018
        self.build_time = _time.perf_counter() - start
        self.name = name
        self.keep_plans = keep_plans
        self.reset()

    @property
    def preview_length(self) -> int:
        """Reference samples needed per step (the horizon at the sample rate, plus now)."""
        return self.problem.preview_length

    def reset(self, sample=None, time: float = 0.0) -> None:
        """Start a run: cold warm start from the first measurement (if given).

        Parameters
        ----------
        sample : dict, optional
            The first measurement (``position_mm``, ``temperature_C``).
        time : float
            Start time [s] (unused).
        """
        self.failures = 0
        self.plans = []
        self.cold_solve_time = float("nan")
        self._warm = None
        self._samples = 0
        if sample is not None:
            state = self.problem.model_state(sample["temperature_C"], sample["position_mm"])
            self._warm = self.problem.initial_warm_start(state)

    def step(self, time: float, sample, reference_preview) -> float:
        """Voltage for this sample from the measured position and temperature.

        Parameters
        ----------
        time : float
            Sample time [s] (unused: the reference preview carries the timing).
        sample : dict
            ``position_mm`` and ``temperature_C`` measured now.
        reference_preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples.

        Returns
        -------
        float
            Voltage [V] in [0, vmax].
        """
        problem = self.problem
        state = problem.model_state(sample["temperature_C"], sample["position_mm"])
        if self._warm is None:
            self._warm = problem.initial_warm_start(state)
        start = _time.perf_counter()
        plan, solution = problem.solve(state, problem.node_reference(reference_preview),
                                       self._warm)
        if self._samples == 0:
            self.cold_solve_time = _time.perf_counter() - start
        self._samples += 1
        if self.keep_plans:
            self.plans.append(plan)
        if not plan.success:
            # Fallback: the previous plan, shifted, is still a good open-loop guess.
            self.failures += 1
            voltage = float(problem.limits.vmax * math.sqrt(
                np.clip(self._warm[problem._iu[0]], 0.0, 1.0)))
            self._warm = problem.shift(self._warm)
            self._warm[-1] = (voltage / problem.limits.vmax) ** 2
            return voltage
        # The RTI step has shifted its solution already (the same shift_matrices).
        self._warm = plan.warm_next if plan.warm_next is not None else problem.shift(solution)
        return plan.voltage


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """Bench registry entry (``nmpc``): the NMPC with default settings.

    Parameters
    ----------
    name : str
        Controller name in the benchmark.
    model_params : Parameters
        The prediction model.
    limits : ControllerLimits
    gains : None
        Unused (the registry's common signature).
    """
    return NMPCController(model_params, limits, NMPCSettings(), name=name)

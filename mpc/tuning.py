"""PID and cascade-PID autotuning by trajectory optimisation (single shooting).

The closed loop — the controller's CasADi step function and the plant's RK4
step, the very functions :func:`sma_casadi.closedloop.run_closed_loop` simulates
with — is unrolled with ``mapaccum`` over each tuning scenario, with the gains
as the only decision variables and θ fixed numerically. The objective, tracking
error plus a small effort term, is a sum of squares ‖r(q)‖² of residuals over
the run, minimised under ``T ≤ tmax`` along the whole trajectory by

- bounded Levenberg–Marquardt on r with the Gauss–Newton Hessian JᵀJ
  (:mod:`mpc.tuning_lm`, the default), or
- Ipopt with exact gradients and a Gauss–Newton (``hess_lag``), limited-memory
  or exact Hessian (``TuningSettings.solver`` / ``hessian``).

Only the optimiser sees a smoothed controller (softplus saturations and
anti-windup, ``ControllerLimits.smoothing``) and a coarser plant integration
(``TuningSettings.substeps``). The result is then re-simulated with the exact
controller on the default simulation, and accepted only if it respects tmax
there and beats the start there; otherwise :class:`TuningFailed` is raised.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from sma_casadi.closedloop import ClosedLoopSettings, closed_loop_function, run_closed_loop
from sma_casadi.controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDController,
    PIDGains,
)
from sma_casadi.errors import InputError
from sma_casadi.model import SMAModel
from sma_casadi.parameters import Parameters
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_gains

__all__ = ["TuningSettings", "TuningScenario", "TuningResult", "TuningFailed", "tune_gains",
           "tuning_scenarios", "robust_variants", "evaluate_gains", "exact_objective",
           "make_controller", "GainScaling", "TuningProblem", "CONTROLLER_KINDS", "HESSIANS",
           "SOLVERS"]

CONTROLLER_KINDS = ("pid", "cascade")
#: Ipopt Hessians of :attr:`TuningSettings.hessian`
HESSIANS = ("gauss-newton", "limited-memory", "exact")
#: optimisers of :attr:`TuningSettings.solver`
SOLVERS = ("levenberg-marquardt", "ipopt")


@dataclass(frozen=True)
class TuningSettings:
    """What the tuner optimises and how.

    Parameters
    ----------
    references : tuple
        Tuning references (:class:`~sma_casadi.reference.Sine`, ``Step``); the
        objective sums them. Default: the design's sinusoid at 0.2 Hz.
    duration : float or None
        Length of each scenario [s]; None: each reference's default (two periods, ≥ 20 s).
    sample_time : float
        Controller period Ts [s].
    vmax, tmax : float
        Supply [V] and temperature limit [°C] (a path constraint of the optimisation).
    objective : {"ise", "iae"}
        Mean squared error [mm²] or mean absolute error [mm] over each whole run
        (the IAE is smoothed as √(e² + δ²) − δ for the optimiser only).
    effort_weight : float
        Weight of the effort term, mean (v / vmax)², added to each scenario's error.
    robust : float
        Relative perturbation p (e.g. 0.1 for ±10 %): 0 tunes on the model only;
        > 0 also on the four corners h0·(1 ± p), μ±·(1 ± p) (see :func:`robust_variants`).
    substeps : int
        Plant RK4 steps per sample inside the optimisation (the verification uses
        the simulator's default, 1 ms steps).
    smoothing : float
        Softplus width of the saturations and anti-windup for the optimiser [V, °C].
    iae_smoothing : float
        δ of the smoothed absolute value [mm].
    temperature_margin : float
        The optimiser keeps T ≤ tmax − margin [°C], so that the exact controller,
        which the smoothing and the coarse integration only approximate, stays below tmax.
    max_constraints : int
        Temperature constraints per scenario: longer runs are split into blocks
        whose log-sum-exp (a smooth upper bound of the block's maximum) is constrained.
    gain_range : float
        Gains stay within [g/R, g·R] of the SIMC rule's g (kd within [0, R·kp·Td]).
    max_iter : int
        Iterations per round (Ipopt iterations, or Levenberg–Marquardt trial points).
    solver : {"levenberg-marquardt", "ipopt"}
        ``"levenberg-marquardt"`` (default, :mod:`mpc.tuning_lm`): bounded LM on the
        residuals with the Gauss–Newton Hessian JᵀJ, tmax by a quadratic penalty
        while infeasible and by rejecting infeasible trial points after.
        ``"ipopt"``: interior point with the Hessian below and tmax as block
        constraints. Measured (``benchmarks/tune_speed.py``): LM needs the fewest
        simulations by far; see ``docs/tuning.md``.
    hessian : {"gauss-newton", "limited-memory", "exact"}
        Ipopt's Hessian (LM always uses Gauss–Newton): JᵀJ of the windowed residual
        Jacobian passed as ``hess_lag`` (constraint curvature dropped); L-BFGS; or the
        exact Hessian of the Lagrangian by forward-over-reverse AD.
    sensitivity_window : float or None
        Length [s] of the segments across which the Jacobian of the Gauss–Newton
        Hessian does not carry sensitivities (the residuals are the true run's).
        On this chaotic landscape the exact sensitivities of a whole run explode
        (|J| ≈ 10²⁸); windows keep them bounded. None: the whole run (exact J).
    mu_init, mu_strategy : float, str
        Ipopt's initial barrier parameter and its update. The start is feasible and
        far from tmax, and a large barrier on the many inactive temperature
        constraints would outweigh the (normalised, ≈ 1) objective: Ipopt would trade
        tracking for distance to tmax. Hence a small initial barrier.
    stall_iterations : int
        Stop a round after this many iterations without a better feasible iterate.
    restarts : int
        Restarts of the solver from the best verified gains (fresh quasi-Newton memory
        or damping),
        while they still lower the exact objective. If the exact controller
        overshoots tmax, the problem is re-solved with the margin widened by the overshoot.
    verbose : bool
        Print the solver's iterations.
    """

    references: tuple = (Sine(0.2),)
    duration: float | None = None
    sample_time: float = 0.01
    vmax: float = 10.0
    tmax: float = 90.0
    objective: str = "ise"
    effort_weight: float = 0.01
    robust: float = 0.0
    substeps: int = 1
    smoothing: float = 0.05
    iae_smoothing: float = 0.01
    temperature_margin: float = 0.3
    max_constraints: int = 1000
    gain_range: float = 20.0
    max_iter: int = 60
    restarts: int = 3
    solver: str = "levenberg-marquardt"
    hessian: str = "gauss-newton"
    sensitivity_window: float | None = 1.0
    mu_init: float = 1e-3
    mu_strategy: str = "adaptive"
    stall_iterations: int = 10
    verbose: bool = True

    def limits(self, params: Parameters, smoothing: float = 0.0) -> ControllerLimits:
        """The controller limits on this model.

        Parameters
        ----------
        params : Parameters
            Gives the ambient temperature (the cascade's lower temperature reference).
        smoothing : float
            0 for the exact controller, > 0 for the optimiser's smoothed one.
        """
        return ControllerLimits(sample_time=self.sample_time, vmax=self.vmax, tmax=self.tmax,
                                ambient_temperature=params.ambient_temperature,
                                smoothing=smoothing)

    def validate(self, params: Parameters) -> TuningSettings:
        """Raise :class:`InputError` for settings that cannot be tuned; return self.

        Parameters
        ----------
        params : Parameters
            The model (tmax must exceed its ambient temperature).
        """
        if not self.references:
            raise InputError("tuning needs at least one reference")
        if not self.tmax > params.ambient_temperature + self.temperature_margin:
            raise InputError(f"tmax {self.tmax:g} °C is infeasible: it must exceed the ambient "
                             f"temperature ({params.ambient_temperature:g} °C) by more than the "
                             f"margin ({self.temperature_margin:g} °C)")
        if not self.vmax > 0:
            raise InputError(f"vmax {self.vmax:g}: must be positive")
        if self.solver not in SOLVERS:
            raise InputError(f"solver {self.solver!r}: expected one of {', '.join(SOLVERS)}")
        if self.sensitivity_window is not None and not self.sensitivity_window > 0:
            raise InputError(f"sensitivity window {self.sensitivity_window:g}: must be > 0")
        if self.hessian not in HESSIANS:
            raise InputError(f"hessian {self.hessian!r}: expected one of {', '.join(HESSIANS)}")
        if self.objective not in ("ise", "iae"):
            raise InputError(f"objective {self.objective!r}: expected ise or iae")
        if not 0 <= self.robust < 1:
            raise InputError(f"robust {self.robust:g}: expected a fraction in [0, 1)")
        if not (self.sample_time > 0 and (self.duration is None or self.duration > 0)):
            raise InputError("sample time and duration must be positive")
        if self.substeps < 1 or self.max_iter < 1 or self.gain_range <= 1:
            raise InputError("substeps and max_iter must be ≥ 1, gain_range > 1")
        return self


@dataclass(frozen=True)
class TuningScenario:
    """One closed-loop run of the objective: a reference on one plant variant.

    Attributes
    ----------
    reference : Sine or Step
    params : Parameters
    label : str
        E.g. ``sine:0.2`` or ``sine:0.2 h0-10% mu-10%``.
    duration : float
        [s]
    """

    reference: object
    params: Parameters
    label: str
    duration: float

    def samples(self, sample_time: float) -> int:
        """Number of controller samples.

        Parameters
        ----------
        sample_time : float
            [s]
        """
        return int(round(self.duration / sample_time))


def robust_variants(params: Parameters, fraction: float) -> list[tuple[str, Parameters]]:
    """The model and, if ``fraction > 0``, four perturbed wires.

    Parameters
    ----------
    params : Parameters
        The model.
    fraction : float
        Relative perturbation p (0.1 for ±10 %).

    The corners perturb the convection h0 by ±fraction and both transformation
    centres μ+ and μ− by ±fraction (relative, in °C), i.e. a wire that cools
    better or worse and transforms earlier or later than the model.

    Returns
    -------
    list of (label, Parameters)
    """
    variants = [("nominal", params)]
    if fraction <= 0:
        return variants
    pct = f"{100 * fraction:g}%"
    for sh in (-1, 1):
        for sm in (-1, 1):
            label = f"h0{'+' if sh > 0 else '-'}{pct} mu{'+' if sm > 0 else '-'}{pct}"
            variants.append((label, params.replace(h0=params.h0 * (1 + sh * fraction),
                                                   mu_plus=params.mu_plus * (1 + sm * fraction),
                                                   mu_minus=params.mu_minus * (1 + sm * fraction))))
    return variants


def tuning_scenarios(params: Parameters, settings: TuningSettings) -> list[TuningScenario]:
    """Every (reference, plant variant) pair the objective sums.

    Parameters
    ----------
    params : Parameters
    settings : TuningSettings

    Returns
    -------
    list of TuningScenario
    """
    scenarios = []
    for reference in settings.references:
        duration = settings.duration or reference.default_duration()
        for label, variant in robust_variants(params, settings.robust):
            name = getattr(reference, "label", str(reference))
            scenarios.append(TuningScenario(reference, variant, name if label == "nominal"
                                            else f"{name} {label}", float(duration)))
    return scenarios


def make_controller(kind: str, gains, limits: ControllerLimits):
    """A :class:`PIDController` or :class:`CascadePIDController`.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains
    limits : ControllerLimits
    """
    if kind == "pid":
        return PIDController(gains, limits)
    if kind == "cascade":
        return CascadePIDController(gains, limits)
    raise InputError(f"unknown controller {kind!r}: expected pid or cascade")


def _gains_from_vector(kind: str, vector):
    v = [float(x) for x in vector]
    if kind == "pid":
        return PIDGains(*v)
    return CascadeGains(PIDGains(*v[:3]), PIDGains(*v[3:]))


@dataclass(frozen=True)
class GainScaling:
    """Decision variables q ↔ gains: kp = s·e^q, ki = s·e^q (log-gains), kd = s·q.

    The log-gains make the problem about equally sensitive to relative changes
    of small and large gains; kd is linear because it may be zero (SIMC gives PI).

    Attributes
    ----------
    scale : ndarray
        Reference gains s (SIMC), kd's scale is kp·Td with Td = ``derivative_time``.
    gain_range : float
        Bounds: kp, ki in [s/R, s·R], kd in [0, s·R].
    """

    scale: np.ndarray
    gain_range: float

    @classmethod
    def around(cls, reference_gains, gain_range: float, derivative_time: float = 0.05):
        """Scaling around the reference gains (the SIMC rule's).

        Parameters
        ----------
        reference_gains : PIDGains or CascadeGains
            Need kp > 0 and ki > 0 in each loop.
        gain_range : float
            R of the bounds.
        derivative_time : float
            Td of kd's scale kp·Td [s].
        """
        scale = np.asarray(reference_gains.to_vector(), dtype=float).copy()
        for loop in range(len(scale) // 3):
            kp, ki = scale[3 * loop], scale[3 * loop + 1]
            if not (kp > 0 and ki > 0):
                raise ValueError("reference gains must have kp > 0 and ki > 0")
            scale[3 * loop + 2] = kp * derivative_time
        return cls(scale=scale, gain_range=float(gain_range))

    @property
    def is_log(self) -> np.ndarray:
        """True for the log-scaled entries (kp, ki)."""
        return np.array([i % 3 != 2 for i in range(self.scale.size)])

    def gains(self, q):
        """Gain vector of decision variables.

        Parameters
        ----------
        q : array_like or casadi.MX or casadi.SX
        """
        parts = [self.scale[i] * (ca.exp(q[i]) if self.is_log[i] else q[i])
                 for i in range(self.scale.size)]
        return ca.vertcat(*parts) if isinstance(q, ca.MX | ca.SX) else np.array(
            [float(p) for p in parts])

    def variables(self, gain_vector) -> np.ndarray:
        """Decision variables of a gain vector (clipped into the bounds).

        Parameters
        ----------
        gain_vector : array_like
            ``[kp, ki, kd]`` or the cascade's six gains.
        """
        g = np.asarray(gain_vector, dtype=float)
        lower, upper = self.bounds()
        q = np.where(self.is_log, np.log(np.maximum(g, 1e-300) / self.scale), g / self.scale)
        return np.clip(q, lower, upper)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the decision variables."""
        r = math.log(self.gain_range)
        lower = np.where(self.is_log, -r, 0.0)
        upper = np.where(self.is_log, r, self.gain_range)
        return lower, upper


def _error_residual(error, kind: str, delta: float):
    """Residual r(e) whose square is the per-sample error cost.

    ISE: r = e. Smoothed IAE: √(e² + δ²) − δ = e² / (√(e² + δ²) + δ), so
    r = e / √(√(e² + δ²) + δ) squares to it exactly and, unlike √(√(e² + δ²) − δ),
    stays differentiable at e = 0: the IAE gets a Gauss–Newton Hessian too (an
    iteratively-reweighted least-squares model of it).
    """
    if kind == "ise":
        return error
    return error / ca.sqrt(ca.sqrt(error**2 + delta**2) + delta)


def _block_maximum(temperature, block: int, sharpness: float):
    """Smooth upper bounds (log-sum-exp) of the maxima of consecutive blocks."""
    n = temperature.numel()
    if block <= 1:
        return ca.vec(temperature)
    blocks = -(-n // block)
    pad = blocks * block - n
    if pad:
        temperature = ca.horzcat(temperature, ca.repmat(temperature[-1], 1, pad))
    matrix = ca.reshape(temperature, block, blocks)
    top = matrix[0, :]
    for i in range(1, block):
        top = ca.fmax(top, matrix[i, :])
    # exact in value and gradient: the shift by the (non-smooth) maximum cancels
    lse = top + ca.log(ca.sum1(ca.exp(sharpness * (matrix - ca.repmat(top, block, 1))))) / \
        sharpness
    return ca.vec(lse)


class _IterateRecorder(ca.Callback):
    """Ipopt iteration callback keeping every iterate's (x, f, max g).

    Single shooting through a saturated loop is flat in places and chaotic in
    others (limit cycles make the sensitivities explode), so Ipopt may wander off
    after a good iterate: the tuner verifies the best recorded iterates, not only
    the last one.
    """

    def __init__(self, nx: int, ng: int, bound: float, stall_iterations: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.bound, self.stall = nx, ng, bound, stall_iterations
        self.iterates = []
        self.best, self.since_best = math.inf, 0
        self.construct("tuning_iterates", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx, 1)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng, 1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[2]).ravel()
        f, hottest = float(arg[1]), float(np.max(g)) if g.size else -np.inf
        self.iterates.append((np.asarray(arg[0]).ravel().copy(), f, hottest))
        # stop Ipopt once it has wandered for a while without a better feasible iterate
        if hottest <= self.bound + 1e-6 and f < self.best * (1 - 1e-3):
            self.best, self.since_best = f, 0
        elif math.isfinite(self.best):  # infeasible starts may take long to become feasible
            self.since_best += 1
        return [1 if self.since_best >= self.stall else 0]


class TuningProblem:
    """The single-shooting NLP over the gains (built once, solved from any start).

    Parameters
    ----------
    kind : {"pid", "cascade"}
    params : Parameters
        The model (the nominal plant).
    settings : TuningSettings
    scaling : GainScaling
    margin : float, optional
        Temperature margin [°C]; default ``settings.temperature_margin``.

    Attributes
    ----------
    scenarios : list of TuningScenario
    temperature_bound : float
        tmax − margin, what the optimiser's path constraint enforces.
    """

    #: log-sum-exp sharpness for block maxima [1/°C]: overestimates by ≤ ln(block)/20
    SHARPNESS = 20.0

    def __init__(self, kind: str, params: Parameters, settings: TuningSettings,
                 scaling: GainScaling, margin: float | None = None):
        self.kind, self.params, self.settings, self.scaling = kind, params, settings, scaling
        self.scenarios = tuning_scenarios(params, settings)
        margin = settings.temperature_margin if margin is None else margin
        self.temperature_bound = settings.tmax - margin
        limits = settings.limits(params, smoothing=settings.smoothing)
        controller = make_controller(kind, _gains_from_vector(kind, scaling.scale), limits)
        step = closed_loop_function(controller.step_function, settings.sample_time,
                                    settings.substeps)
        model = SMAModel()
        q = ca.MX.sym("q", scaling.scale.size)
        gains = scaling.gains(q)
        n_z = step.size1_in(0)
        residuals, constraints, temperatures, ends = [], [], [], []
        window_residuals, window_temperatures = [], []
        accumulated = {}  # one mapaccum per segment length, shared by the scenarios
        layout = [self._segments(scenario) for scenario in self.scenarios]
        all_starts = ca.MX.sym("starts", n_z, sum(segments - 1 for _, _, segments in layout))
        offset = 0
        for scenario, (n, window, segments) in zip(self.scenarios, layout, strict=True):
            time = np.arange(segments * window) * settings.sample_time
            reference = np.asarray(scenario.reference(time), dtype=float)[None, :]
            theta = scenario.params.to_vector()
            x0 = model.initial_state(scenario.params)
            y0 = np.asarray(model.outputs(x0, 0, theta)).ravel()
            z0 = np.concatenate([x0, controller.initial_memory([y0[4], y0[0]])])
            if window not in accumulated:
                accumulated[window] = step.mapaccum("tuning_loop", window, [0], [0])
            loop = accumulated[window]
            # the same run twice: chained segments (the true run), and segments that start
            # from given states (parameters), through which sensitivities do not carry
            window_starts = all_starts[:, offset:offset + segments - 1]
            offset += segments - 1
            for chained in (True, False):
                z_start, states, voltages = ca.DM(z0), [], []
                for k in range(segments):
                    if not chained and k > 0:
                        z_start = window_starts[:, k - 1]
                    z, voltage, _, _ = loop(z_start, reference[:, k * window:(k + 1) * window],
                                            np.zeros((2, window)), gains, theta)
                    # z[:, j] is the state after sample j of the segment
                    states += [z_start[:2], z[:2, :-1]]
                    voltages.append(voltage)
                    z_start = z[:, -1]
                    if chained and k < segments - 1:
                        ends.append(z_start)
                states, voltage = ca.horzcat(*states)[:, :n], ca.horzcat(*voltages)[:, :n]
                outputs = model.outputs.map(n)(states, voltage, theta)
                temperature, position = outputs[0, :], outputs[4, :]
                error = position - reference[:, :n]
                # the objective is a sum of squares: mean r(e)² + w · mean (v / vmax)²
                run_residuals = [ca.vec(_error_residual(error, settings.objective,
                                                        settings.iae_smoothing)) / math.sqrt(n),
                                 ca.vec(voltage) * (math.sqrt(settings.effort_weight / n)
                                                    / settings.vmax)]
                if chained:
                    residuals += run_residuals
                    temperatures.append(ca.vec(temperature))
                    block = max(1, -(-n // settings.max_constraints))
                    constraints.append(_block_maximum(temperature, block, self.SHARPNESS))
                else:
                    window_residuals += run_residuals
                    window_temperatures.append(ca.vec(temperature))
        self.q = q
        self.residual_expr = ca.vertcat(*residuals)
        self.objective_expr = ca.sumsqr(self.residual_expr)
        self.constraint_expr = ca.vertcat(*constraints)
        self.temperature_expr = ca.vertcat(*temperatures)
        #: segment start states of the true run, and the symbols they feed in the windowed run
        self.segment_ends_expr = ca.horzcat(*ends) if ends else ca.MX(n_z, 0)
        self.window_starts = all_starts
        self.window_residual_expr = ca.vertcat(*window_residuals)
        self.window_temperature_expr = ca.vertcat(*window_temperatures)
        self._lm = None
        self.objective_function = ca.Function("tuning_objective", [q], [self.objective_expr])

    def _segments(self, scenario: TuningScenario) -> tuple[int, int, int]:
        """(samples, samples per sensitivity window, windows) of a scenario."""
        n = scenario.samples(self.settings.sample_time)
        window = self.settings.sensitivity_window
        window = n if window is None else max(1, min(n, int(round(
            window / self.settings.sample_time))))
        return n, window, -(-n // window)

    def gauss_newton_hessian(self, normaliser: float) -> ca.Function:
        """Ipopt's ``hess_lag``: the Gauss–Newton Hessian of the objective, no constraint term.

        The NLP objective is f = ‖r(q)‖² / normaliser, so ∇²f ≈ 2 JᵀJ / normaliser
        with J = ∂r/∂q, computed by forward AD (one direction per gain, 3 or 6)
        through windows of ``settings.sensitivity_window`` (see :mod:`mpc.tuning_lm`;
        exact for None), while Ipopt's gradient stays exact. The curvature of the
        temperature constraints (λ·∇²g) is dropped: at the optimum few of them are
        active and their multipliers are small.

        Parameters
        ----------
        normaliser : float
            The objective's divisor (see :meth:`solver`).

        Returns
        -------
        casadi.Function
            ``(x, p, lam_f, lam_g) -> hess_gamma_x_x`` = lam_f · triu(2 JᵀJ / normaliser),
            the convention of CasADi's ``docs/examples/python/sysid.py``.
        """
        # windowed sensitivities (see mpc.tuning_lm): ∂r/∂q with the segment starts held,
        # then the starts replaced by the true run's
        jacobian = ca.substitute(ca.jacobian(self.window_residual_expr, self.q),
                                 self.window_starts, self.segment_ends_expr)
        lam_f = ca.MX.sym("lam_f")
        hessian = lam_f * ca.triu(ca.mtimes(jacobian.T, jacobian)) * (2.0 / normaliser)
        return ca.Function("nlp_hess_l", {"x": self.q, "lam_f": lam_f,
                                          "hess_gamma_x_x": hessian},
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])

    def solver(self, normaliser: float, max_iter: int, verbose: bool, recorder=None,
               mu_strategy: str | None = None):
        """An Ipopt solver of this NLP.

        Parameters
        ----------
        normaliser : float
            The objective is divided by it (the start's objective: Ipopt sees ≈ 1).
        max_iter : int
        verbose : bool
            Print Ipopt's iterations.
        recorder : casadi.Callback, optional
            Iteration callback.
        mu_strategy : str, optional
            Overrides ``settings.mu_strategy``.
        """
        options = {"iteration_callback": recorder} if recorder is not None else {}
        hessian = self.settings.hessian
        if hessian == "gauss-newton":
            options["hess_lag"] = self.gauss_newton_hessian(normaliser)
            hessian = "exact"  # Ipopt calls hess_lag for its "exact" Hessian
        options |= {"ipopt.hessian_approximation": hessian,
                   "ipopt.max_iter": int(max_iter), "ipopt.tol": 1e-6,
                   "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5,
                   "ipopt.print_level": 5 if verbose else 0, "print_time": False,
                   "ipopt.sb": "yes", "ipopt.mu_strategy": mu_strategy or self.settings.mu_strategy,
                    "ipopt.mu_init": self.settings.mu_init}
        nlp = {"x": self.q, "f": self.objective_expr / normaliser, "g": self.constraint_expr}
        return ca.nlpsol("tune", "ipopt", nlp, options)

    def solve(self, q0, max_iter: int, verbose: bool, candidates: int = 3,
              mu_strategy: str | None = None):
        """Run the solver (Ipopt or Levenberg–Marquardt) from ``q0``.

        Parameters
        ----------
        q0 : array_like
            Start (decision variables).
        max_iter : int
        verbose : bool
        candidates : int
            How many distinct feasible iterates to return.
        mu_strategy : str, optional
            Overrides ``settings.mu_strategy``.

        Returns
        -------
        (list of (q, smoothed objective), status, iterations)
            Up to ``candidates`` distinct iterates that satisfy the smoothed
            temperature constraint, best first (the final one included).
        """
        if self.settings.solver == "levenberg-marquardt":
            return self._solve_lm(q0, max_iter, verbose, candidates)
        start_objective = float(self.objective_function(q0))
        normaliser = start_objective if start_objective > 0 else 1.0
        recorder = _IterateRecorder(self.q.numel(), self.constraint_expr.numel(),
                                    self.temperature_bound, self.settings.stall_iterations)
        solver = self.solver(normaliser, max_iter, verbose, recorder, mu_strategy)
        lower, upper = self.scaling.bounds()
        try:
            solution = solver(x0=q0, lbx=lower, ubx=upper, lbg=-np.inf,
                              ubg=self.temperature_bound)
            final = [(np.asarray(solution["x"]).ravel(), float(solution["f"]),
                      float(np.max(np.asarray(solution["g"]))))]
        except RuntimeError:  # an evaluation error Ipopt could not recover from
            final = []
        stats = solver.stats()
        status = stats.get("return_status", "unknown")
        if status == "User_Requested_Stop":
            status = "Stalled"  # our callback: no better feasible iterate for a while
        iterates = [(x, f * normaliser, g) for x, f, g in recorder.iterates + final]
        return self._best_feasible(iterates, candidates), status, int(stats.get("iter_count", 0))

    def _solve_lm(self, q0, max_iter, verbose, candidates):
        from .tuning_lm import LevenbergMarquardt

        if self._lm is None:
            self._lm = LevenbergMarquardt(self)
        iterates, status, iterations = self._lm.solve(
            q0, max_iter, self.settings.stall_iterations, progress=print if verbose else None)
        return self._best_feasible(iterates, candidates), status, iterations

    def _best_feasible(self, iterates, candidates):
        """Up to ``candidates`` distinct (q, objective) with T ≤ bound, best first."""
        feasible = [(x, f) for x, f, g in iterates
                    if np.isfinite(f) and g <= self.temperature_bound + 1e-6]
        feasible.sort(key=lambda item: item[1])
        chosen = []
        for x, f in feasible:
            if all(np.max(np.abs(x - y)) > 1e-6 for y, _ in chosen):
                chosen.append((x, f))
            if len(chosen) == candidates:
                break
        return chosen


def evaluate_gains(kind: str, gains, params: Parameters, settings: TuningSettings):
    """Exact re-simulation: the unsmoothed controller on the default simulation.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains
    params : Parameters
        The model (the scenarios' perturbed wires derive from it).
    settings : TuningSettings

    Returns
    -------
    (objective, max_temperature_C, runs)
        The objective as the optimiser defines it but with the exact controller,
        |e| instead of its smoothed form and 1 ms RK4 steps; the largest
        temperature over all scenarios; one :class:`ClosedLoopResult` per scenario.
    """
    limits = settings.limits(params)
    total, hottest, runs = 0.0, -np.inf, []
    for scenario in tuning_scenarios(params, settings):
        run = run_closed_loop(make_controller(kind, gains, limits), scenario.params,
                              scenario.reference,
                              ClosedLoopSettings(sample_time=settings.sample_time,
                                                 duration=scenario.duration))
        error = run.error
        cost = np.mean(error**2) if settings.objective == "ise" else np.mean(np.abs(error))
        total += float(cost + settings.effort_weight * np.mean((run.voltage / settings.vmax)**2))
        hottest = max(hottest, float(np.max(run.temperature)))
        runs.append(run)
    return total, hottest, runs


def exact_objective(kind: str, gain_vector, params: Parameters, settings: TuningSettings,
                    penalty: float = 10.0) -> float:
    """Exact objective plus ``penalty`` × (overshoot of tmax in °C)², for derivative-free search.

    Negative gains return +inf. This is the function the Nelder–Mead baseline of
    ``benchmarks/tune_speed.py`` minimises.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gain_vector : array_like
    params : Parameters
    settings : TuningSettings
    penalty : float
        Weight of the squared overshoot [objective unit / °C²].
    """
    if np.any(np.asarray(gain_vector) < 0):
        return math.inf
    value, hottest, _ = evaluate_gains(kind, _gains_from_vector(kind, gain_vector), params,
                                       settings)
    return value + penalty * max(0.0, hottest - settings.tmax) ** 2


class TuningFailed(RuntimeError):
    """The tuner found no gains better than the start that respect tmax.

    Parameters
    ----------
    message : str
        One line naming the start used and why it failed.
    result : TuningResult, optional

    Attributes
    ----------
    result : TuningResult or None
        What the last attempt gave, for inspection.
    """

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


@dataclass
class TuningResult:
    """Tuned gains and how they were verified.

    Attributes
    ----------
    controller : str
    gains, initial_gains : PIDGains or CascadeGains
    start : str
        Which start the optimiser was run from (``"simc"``: the model core's default rule).
    objective, initial_objective : float
        Exact re-simulation objective of the tuned and of the starting gains.
    smoothed_objective : float
        The optimiser's own (smoothed, coarse) objective at the solution.
    max_temperature_C, initial_max_temperature_C : float
        Exact re-simulation, over all scenarios.
    status : str
        The solver's return status of the round that gave the gains.
    iterations : int
        Solver iterations over all rounds.
    wall_time_s : float
    tmax : float
        The temperature limit [°C].
    solver : str
        ``"levenberg-marquardt"`` or ``"ipopt (<hessian>)"``.
    scenarios : list of str
    references : list of str
    runs, initial_runs : list of ClosedLoopResult
        Exact re-simulations, one per scenario.
    """

    controller: str
    gains: object
    initial_gains: object
    start: str
    objective: float
    initial_objective: float
    smoothed_objective: float
    max_temperature_C: float
    initial_max_temperature_C: float
    status: str
    iterations: int
    wall_time_s: float
    tmax: float
    solver: str = "levenberg-marquardt"
    scenarios: list = field(default_factory=list)
    references: list = field(default_factory=list)
    runs: list = field(default_factory=list, repr=False)
    initial_runs: list = field(default_factory=list, repr=False)

    @property
    def improvement(self) -> float:
        """Relative reduction of the exact objective (0.3 = 30 % lower)."""
        return 1.0 - self.objective / self.initial_objective

    def to_json(self) -> dict:
        """GAINS.json content (design keys first, then extra ones)."""
        return {"controller": self.controller, "gains": self.gains.to_dict(),
                "objective": self.objective, "initial_objective": self.initial_objective,
                "max_temperature_C": self.max_temperature_C, "wall_time_s": self.wall_time_s,
                "start": self.start, "initial_gains": self.initial_gains.to_dict(),
                "initial_max_temperature_C": self.initial_max_temperature_C,
                "smoothed_objective": self.smoothed_objective, "status": self.status,
                "iterations": self.iterations, "solver": self.solver, "tmax": self.tmax,
                "references": self.references, "scenarios": self.scenarios}

    def save(self, path):
        """Write GAINS.json atomically (:func:`sma_casadi.controllers.save_gains`).

        Parameters
        ----------
        path : str or Path
        """
        from sma_casadi.controllers import save_gains

        record = self.to_json()
        record.pop("controller"), record.pop("gains")
        return save_gains(path, self.controller, self.gains, **record)

    def summary(self) -> str:
        """A few lines for the terminal."""
        def fmt(g):
            return ", ".join(f"{k}={v:.4g}" for k, v in g.to_dict().items()) if isinstance(
                g, PIDGains) else f"outer({fmt(g.outer)}) inner({fmt(g.inner)})"
        return (f"{self.controller}: start {self.start}: {fmt(self.initial_gains)}\n"
                f"  tuned: {fmt(self.gains)}\n"
                f"  exact objective {self.initial_objective:.5g} -> {self.objective:.5g} "
                f"({100 * self.improvement:.1f} % lower), max T "
                f"{self.initial_max_temperature_C:.1f} -> {self.max_temperature_C:.1f} °C "
                f"(tmax {self.tmax:g}); {self.solver} {self.status}, {self.iterations} it, "
                f"{self.wall_time_s:.1f} s")

    def plot(self, path=None):
        """Before/after tracking and temperature, one column per scenario.

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from sma_casadi.graphics import _pyplot, save_figure

        plt = _pyplot()
        n = len(self.runs)
        fig, axes = plt.subplots(2, n, figsize=(4.2 * n + 1, 5.6), squeeze=False, sharex="col")
        for j, (before, after, label) in enumerate(zip(self.initial_runs, self.runs,
                                                       self.scenarios, strict=True)):
            ax = axes[0, j]
            ax.plot(after.time, after.reference, "k:", label="reference")
            ax.plot(before.time, before.position, label=f"start ({self.start})")
            ax.plot(after.time, after.position, label="tuned")
            ax.set(title=label, ylabel="position [mm]" if j == 0 else None)
            ax = axes[1, j]
            ax.plot(before.time, before.temperature, label=f"start ({self.start})")
            ax.plot(after.time, after.temperature, label="tuned")
            ax.axhline(self.tmax, color="k", linestyle=":", label="tmax")
            ax.set(xlabel="time [s]", ylabel="temperature [°C]" if j == 0 else None)
            for a in axes[:, j]:
                a.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[1, 0].legend(fontsize=8)
        fig.suptitle(f"{self.controller} tuning: exact objective {self.initial_objective:.4g}"
                     f" → {self.objective:.4g}")
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return fig


def tune_gains(kind: str, params: Parameters, settings: TuningSettings | None = None,
               initial_gains=None, start: str | None = None, progress=print) -> TuningResult:
    """Tune PID or cascade gains on the model by trajectory optimisation.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    params : Parameters
        The model to tune on.
    settings : TuningSettings, optional
    initial_gains : PIDGains or CascadeGains, optional
        Start of the optimisation; default the SIMC rule of
        :func:`sma_casadi.tuning_rules.default_gains` (``start="simc"``).
    start : str, optional
        Name of the start in the result (default ``"simc"`` or ``"given"``).
    progress : callable or None
        Called with one line per phase.

    Returns
    -------
    TuningResult

    Raises
    ------
    InputError
        Unknown controller or infeasible settings (e.g. tmax below ambient).
    TuningFailed
        The solver failed, or the exact re-simulation of its gains violates tmax or
        does not beat the start (the problem is flat in places: no garbage is returned).
    """
    settings = (settings or TuningSettings()).validate(params)
    if kind not in CONTROLLER_KINDS:
        raise InputError(f"unknown controller {kind!r}: expected pid or cascade")
    say = progress or (lambda *_: None)
    name = settings.solver if settings.solver != "ipopt" else f"ipopt ({settings.hessian})"
    clock = _time.perf_counter()
    simc = default_gains(kind, params, settings.limits(params))
    if initial_gains is None:
        initial_gains, start = simc, start or "simc"
    else:
        start = start or "given"
    scaling = GainScaling.around(simc, settings.gain_range)
    q0 = scaling.variables(initial_gains.to_vector())
    initial_objective, initial_hottest, initial_runs = evaluate_gains(kind, initial_gains,
                                                                      params, settings)
    say(f"tune {kind} from {start}: exact objective {initial_objective:.5g}, "
        f"max T {initial_hottest:.1f} °C")
    margin = settings.temperature_margin
    q, best, total_iterations, problem = q0, None, 0, None
    rounds, idle = 0, 0
    # restarts alternate the barrier strategy: on this rugged landscape the two take
    # different paths, and a path that stalls for one often goes on for the other
    strategies = (settings.mu_strategy,
                  "adaptive" if settings.mu_strategy == "monotone" else "monotone")
    while rounds <= settings.restarts:
        if problem is None or problem.temperature_bound != settings.tmax - margin:
            problem = TuningProblem(kind, params, settings, scaling, margin)
            say(f"  {name} on {len(problem.scenarios)} scenario(s), "
                f"{sum(s.samples(settings.sample_time) for s in problem.scenarios)} samples, "
                f"{problem.constraint_expr.numel()} temperature constraints, T ≤ "
                f"{problem.temperature_bound:.2f} °C")
        candidates, status, iterations = problem.solve(q, settings.max_iter, settings.verbose,
                                                       mu_strategy=strategies[rounds % 2])
        total_iterations += iterations
        if not candidates:
            if best is not None:
                break
            raise TuningFailed(f"tuning {kind} from start {start!r}: {name} ({status}) found no "
                               "gains that respect the temperature constraint")
        verified = [_verify(kind, q_c, f_c, scaling, params, settings) for q_c, f_c in candidates]
        # best exact objective among those below tmax, else the coolest
        verified.sort(key=lambda v: (v.hottest > settings.tmax,
                                     v.objective if v.hottest <= settings.tmax else v.hottest))
        found = verified[0]
        say(f"  {name}: {status} after {iterations} iterations; best of {len(verified)} "
            f"verified iterate(s): exact objective {found.objective:.5g}, "
            f"max T {found.hottest:.2f} °C")
        if found.hottest > settings.tmax:
            if best is not None or margin > settings.temperature_margin + 10:
                break
            margin += found.hottest - settings.tmax + 0.1
            say(f"  exact run overshoots tmax: re-solving with margin {margin:.2f} °C")
            q = found.q
            continue
        rounds += 1
        if best is not None and not found.objective < best.objective * (1 - 1e-3):
            idle += 1
            if idle == 2:
                break  # restarts that no longer help
        else:
            best, status_best, idle = found, status, 0
        q = best.q
        if rounds <= settings.restarts:
            say(f"  restarting {name}" + (f" ({strategies[rounds % 2]} barrier)"
                                          if settings.solver == "ipopt" else "")
                + " from the best verified gains")
    if best is None:
        best, status_best = found, status
    q, smoothed, gains, objective, hottest, runs = (best.q, best.smoothed, best.gains,
                                                    best.objective, best.hottest, best.runs)
    status, iterations = status_best, total_iterations
    result = TuningResult(
        controller=kind, gains=gains, initial_gains=initial_gains, start=start,
        objective=objective, initial_objective=initial_objective, smoothed_objective=smoothed,
        max_temperature_C=hottest, initial_max_temperature_C=initial_hottest, status=status,
        iterations=iterations, wall_time_s=_time.perf_counter() - clock, tmax=settings.tmax,
        solver=name,
        scenarios=[s.label for s in problem.scenarios],
        references=[getattr(r, "label", str(r)) for r in settings.references],
        runs=runs, initial_runs=initial_runs)
    _check(result, settings)
    return result


@dataclass
class _Verified:
    q: np.ndarray
    smoothed: float
    gains: object
    objective: float
    hottest: float
    runs: list


def _verify(kind, q, smoothed, scaling, params, settings) -> _Verified:
    q = np.clip(q, *scaling.bounds())  # Ipopt may step 1e-8 outside (bound_relax_factor)
    gains = _gains_from_vector(kind, scaling.gains(q))
    return _Verified(q, smoothed, gains, *evaluate_gains(kind, gains, params, settings))


def _check(result: TuningResult, settings: TuningSettings) -> None:
    # Ipopt's own status is informative only: what counts is the exact re-simulation
    where = (f"tuning {result.controller} from start {result.start!r} ({result.solver}: "
             f"{result.status})")
    if not np.isfinite(result.objective):
        raise TuningFailed(f"{where}: the exact re-simulation is not finite", result)
    if result.max_temperature_C > settings.tmax:
        raise TuningFailed(f"{where}: the exact controller reaches {result.max_temperature_C:.2f}"
                           f" °C > tmax {settings.tmax:g} °C", result)
    start_feasible = result.initial_max_temperature_C <= settings.tmax
    if start_feasible and not result.objective < result.initial_objective:
        raise TuningFailed(f"{where}: no improvement on the exact re-simulation "
                           f"({result.objective:.5g} vs {result.initial_objective:.5g} at the "
                           "start; the problem is flat here)", result)

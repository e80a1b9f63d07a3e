"""The unrolled closed-loop problem of the autotuner (single shooting over the gains).

The closed loop — the controller's CasADi step function and the plant's RK4
step, the very functions :func:`sma_casadi.closedloop.run_closed_loop` simulates
with — is unrolled with ``mapaccum`` over each tuning scenario, with the gains
as the only decision variables and θ fixed numerically. The objective, tracking
error plus a small effort term, is a sum of squares ‖r(q)‖² of residuals over
the run; the temperature enters as a path constraint (block maxima) and as the
plain trajectory. Both the true run and a *windowed* one (segments started from
given states, see :mod:`mpc.tuning.lm`) are built.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from sma_casadi.closedloop import closed_loop_function
from sma_casadi.model import SMAModel
from sma_casadi.optim import gauss_newton_hessian
from sma_casadi.parameters import Parameters

from .kinds import gains_from_vector, make_controller
from .scaling import GainScaling
from .scenarios import TuningScenario, tuning_scenarios
from .settings import TuningSettings

__all__ = ["TuningProblem", "block_maximum", "error_residual"]


def error_residual(error, kind: str, delta: float):
    """Residual r(e) whose square is the per-sample error cost.

    ISE: r = e. Smoothed IAE: √(e² + δ²) − δ = e² / (√(e² + δ²) + δ), so
    r = e / √(√(e² + δ²) + δ) squares to it exactly and, unlike √(√(e² + δ²) − δ),
    stays differentiable at e = 0: the IAE gets a Gauss–Newton Hessian too (an
    iteratively-reweighted least-squares model of it).

    Parameters
    ----------
    error : casadi.MX or casadi.DM
        Tracking errors e [mm].
    kind : {"ise", "iae"}
        The objective.
    delta : float
        δ of the smoothed absolute value [mm].

    Returns
    -------
    casadi.MX or casadi.DM
        r(e), elementwise.
    """
    if kind == "ise":
        return error
    return error / ca.sqrt(ca.sqrt(error**2 + delta**2) + delta)


def block_maximum(temperature, block: int, sharpness: float):
    """Smooth upper bounds (log-sum-exp) of the maxima of consecutive blocks.

    Parameters
    ----------
    temperature : casadi.MX or casadi.DM, shape (1, n)
        A temperature trajectory [°C].
    block : int
        Samples per block (≤ 1: every sample, no smoothing); the last block is
        padded with the last sample.
    sharpness : float
        Log-sum-exp sharpness [1/°C]: each bound exceeds the block's maximum by at
        most ln(block) / sharpness.

    Returns
    -------
    casadi.MX or casadi.DM
        One bound per block (a column).
    """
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
        controller = make_controller(kind, gains_from_vector(kind, scaling.scale), limits)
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
                run_residuals = [ca.vec(error_residual(error, settings.objective,
                                                        settings.iae_smoothing)) / math.sqrt(n),
                                 ca.vec(voltage) * (math.sqrt(settings.effort_weight / n)
                                                    / settings.vmax)]
                if chained:
                    residuals += run_residuals
                    temperatures.append(ca.vec(temperature))
                    block = max(1, -(-n // settings.max_constraints))
                    constraints.append(block_maximum(temperature, block, self.SHARPNESS))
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
        through windows of ``settings.sensitivity_window`` (see :mod:`mpc.tuning.lm`;
        exact for None), while Ipopt's gradient stays exact. The curvature of the
        temperature constraints (λ·∇²g) is dropped: at the optimum few of them are
        active and their multipliers are small.

        Parameters
        ----------
        normaliser : float
            The objective's divisor (see :func:`mpc.tuning.ipopt.ipopt_solver`).

        Returns
        -------
        casadi.Function
            ``(x, p, lam_f, lam_g) -> hess_gamma_x_x`` = lam_f · triu(2 JᵀJ / normaliser),
            the convention of CasADi's ``docs/examples/python/sysid.py``.
        """
        # windowed sensitivities (see mpc.tuning.lm): ∂r/∂q with the segment starts held,
        # then the starts replaced by the true run's
        jacobian = ca.substitute(ca.jacobian(self.window_residual_expr, self.q),
                                 self.window_starts, self.segment_ends_expr)
        return gauss_newton_hessian(self.q, jacobian, n_constraints=self.constraint_expr.numel(),
                                    weight=1.0 / normaliser)

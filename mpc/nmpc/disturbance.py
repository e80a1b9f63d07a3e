"""The offset-free NMPC's disturbance model and its estimator (a Kalman filter on the model).

Disturbance model (the standard offset-free MPC construction; docs/nmpc.md):

- **d_a [°C], on the heat balance**: an offset of the ambient temperature,
  ``loss = h(T) A_s (T − T_amb − d_a)``, i.e. a heat input d_q = h(T) A_s d_a [W].
  It enters the model through θ, so the hysteresis sees the same Ṫ (the Duhem
  rate ξ̇ ∝ Ṫ); it absorbs a wrong convection (h0), a wrong ambient or power.
  Held constant over the horizon (an NLP parameter of the prediction).
- **d_y [mm], on the position output** (``DisturbanceSettings.output_disturbance``):
  ``position = 1e3 stroke (1 − ξ) + d_y``. It absorbs what the hysteresis model
  gets wrong (μ±, σ±, the smoothed switch, thermal expansion). The NMPC tracks
  ``r − d_y``.

At a hold ξ and d_y both have eigenvalue 1 and reach the outputs only through the
one combination ``−1e3 stroke ξ + d_y``: the augmented system (T, ξ, d_a, d_y) is
then not detectable (:func:`detectability`). So the filter corrects only one of
them:

- ``output_disturbance=False`` (the default): ξ is read from the position every
  sample (as the plain NMPC does), d_y = 0; the filter's system (T, ξ, d_a) with
  the outputs (T, position) is detectable (n_d = 1 ≤ n_y = 2);
- ``output_disturbance=True``: ξ is propagated by the prediction model from the
  estimated temperature history, without process noise or gain (an input of the
  filter); the filter's system (T, d_a, d_y) is detectable (n_d = n_y = 2).

Both have full PBH rank at λ = 1 at every operating point checked, on both branches
(``tests/test_offset_free.py``, ``python experiments/offset_free.py
--detectability``). In a steady state their innovations vanish, so the predicted
outputs equal the measured ones and the NMPC's target is the true position's: no
steady offset.

Without a temperature reading (a NaN or missing ``temperature_C``) the filter skips
the temperature row: T is then predicted open-loop with d_a frozen at its estimate
(T's own mode is stable, so (T, d_y) stays detectable from the position alone).
A sensor delay the rig knows is ``DisturbanceSettings.measurement_delay``.

Why here and not in :mod:`sma_casadi.estimation`: the filter predicts with the
NMPC's own prediction model (its switch width, its RK4 over the first interval,
its power input u = (v / vmax)²), which lives in :mod:`mpc.nmpc`; ``sma_casadi``
does not import ``mpc``.
"""

from __future__ import annotations

import collections
import math

import casadi as ca
import numpy as np

from sma_casadi.compile import compiled

from .formulation import Formulation, ambient_unit_vector
from .guides import POWER_FLOOR, voltage_of_power
from .transcription import MultipleShooting

__all__ = ["DisturbanceEstimator", "disturbance_flow", "detectability"]

#: Variance standing in for a missing reading (its row then has no gain).
_MISSING_VARIANCE = 1e12


def disturbance_flow(formulation: Formulation) -> ca.Function:
    """The prediction model over one sample with the heat disturbance: ``flow(x, [u, d_a]) -> x⁺``.

    The same dynamics as the NMPC's first interval (its model, power input and, for
    multiple shooting, its RK4 steps; collocation: the default
    :class:`~mpc.nmpc.transcription.MultipleShooting`).

    Parameters
    ----------
    formulation : Formulation

    Returns
    -------
    casadi.Function
        ``(x[2], inputs[2]) -> x_next[2]`` (SX).
    """
    model, params = formulation.model, formulation.params
    x = ca.SX.sym("x", 2)
    inputs = ca.SX.sym("inputs", 2)
    theta = ca.DM(params.to_vector()) + ca.DM(ambient_unit_vector()) * inputs[1]
    voltage = voltage_of_power(inputs[0], formulation.limits.vmax, POWER_FLOOR)
    dynamics = ca.Function("sma_power_dynamics_disturbed", [x, inputs],
                           [model.dynamics(x, voltage, theta)])
    transcription = formulation.settings.transcription
    if not isinstance(transcription, MultipleShooting):
        transcription = MultipleShooting()
    integrator, length = transcription.discretise(
        dynamics, 2, 2, [formulation.limits.sample_time]).flows[0]
    return ca.Function("disturbance_flow", [x, inputs], [integrator(x, inputs, length)],
                       ["x", "inputs"], ["x_next"])


def _filter_step(formulation: Formulation) -> ca.Function:
    """``step([z(4), vec P(9), u, y(2), mask(2)]) -> [z⁺, vec P⁺, innovation(2)]``.

    One sample of the filter: predict with the model, correct (T, d_a, d_y).
    """
    s = formulation.settings.disturbance
    ts = formulation.limits.sample_time
    stroke_mm = 1e3 * formulation.params.stroke
    theta = ca.DM(formulation.params.to_vector())
    flow = disturbance_flow(formulation)
    z = ca.SX.sym("z", 4)
    cov = ca.SX.sym("P", 3, 3)
    u = ca.SX.sym("u")
    y = ca.SX.sym("y", 2)
    mask = ca.SX.sym("mask", 2)
    x_next = flow(z[:2], ca.vertcat(u, z[2]))
    x_next = formulation.model.project_to_band(
        ca.vertcat(x_next[0], ca.fmin(ca.fmax(x_next[1], 0), 1)), theta)
    # The filter's state e = (T, d_a, d_y); ξ is a known input of it (no process noise).
    e = ca.vertcat(z[0], z[2], z[3])
    e_pred = ca.vertcat(x_next[0], z[2], z[3])
    transition = ca.jacobian(e_pred, e)
    noise = ca.diag(ca.DM([s.temperature_process_noise**2, s.ambient_process_noise**2,
                           s.output_process_noise**2])) * ts
    cov_pred = transition @ cov @ transition.T + noise
    sens = ca.DM([[1, 0, 0], [0, 0, 1]])
    predicted = ca.vertcat(x_next[0], stroke_mm * (1 - x_next[1]) + z[3])
    innovation = mask * (y - predicted)
    reading = ca.diag(ca.vertcat(s.temperature_noise**2, s.position_noise**2)
                      + (1 - mask) * _MISSING_VARIANCE)
    innovation_cov = sens @ cov_pred @ sens.T + reading
    gain = cov_pred @ sens.T @ ca.inv(innovation_cov)
    joseph = ca.DM.eye(3) - gain @ sens
    cov_post = joseph @ cov_pred @ joseph.T + gain @ reading @ gain.T
    e_post = e_pred + gain @ innovation
    z_post = ca.vertcat(e_post[0], x_next[1], e_post[1], e_post[2])
    # One flat input and output: each numpy argument costs a conversion per call.
    packed = ca.vertcat(z, ca.vec(cov), u, y, mask)
    unpacked = ca.vertcat(z_post, ca.vec(0.5 * (cov_post + cov_post.T)), innovation)
    return ca.Function("disturbance_filter", [packed], [unpacked], {"cse": True})


class DisturbanceEstimator:
    """Kalman filter of the offset-free NMPC: (T, ξ, d_a, d_y) from the measured T and position.

    Each :meth:`update` predicts the last sample with the voltage the plant held
    (the NMPC's model, d_a in its heat balance) and corrects T and d_a with the
    temperature reading; ξ is then read from the position
    (``output_disturbance=False``) or kept as the model predicted it while d_y is
    corrected with the position reading (``True``); module docstring.

    Parameters
    ----------
    formulation : Formulation
        The NMPC's problem (its model, power input, sample time and
        ``settings.disturbance``); with ``settings.compile_stages`` the filter's
        step is compiled like the real-time iteration's stages.

    Attributes
    ----------
    state : ndarray
        (T [°C], ξ, d_a [°C], d_y [mm]) at the time of the last reading used
        (``measurement_delay`` samples ago).
    delay : int
        ``settings.disturbance.measurement_delay``.
    covariance : ndarray
        3×3 covariance of (T, d_a, d_y).
    innovation : ndarray
        The last update's (temperature [°C], position [mm]) innovation (0 where a
        reading was missing).
    """

    def __init__(self, formulation: Formulation):
        self.formulation = formulation
        self.params = formulation.params
        self.vmax = formulation.limits.vmax
        self._step = _filter_step(formulation)
        self._flow = disturbance_flow(formulation)
        if formulation.settings.compile_stages:
            self._step, self._flow = compiled(self._step), compiled(self._flow)
        self.delay = formulation.settings.disturbance.measurement_delay
        self._voltages = collections.deque(maxlen=self.delay + 1)
        self._stroke_mm = 1e3 * formulation.params.stroke
        self.state = np.array([self.params.ambient_temperature, 1.0, 0.0, 0.0])
        self.covariance = np.eye(3)
        self.innovation = np.zeros(2)

    def reset(self, temperature_C: float, position_mm: float) -> None:
        """Start from a first measurement: T measured, ξ from the position, d_a = 0.

        ξ = 1 − position / stroke, clipped to [0, 1] and to the model's band at T;
        d_y takes up what the clipping leaves of the position.

        Parameters
        ----------
        temperature_C : float
            Measured temperature [°C] (NaN: the model's ambient).
        position_mm : float
            Measured position [mm].
        """
        s = self.formulation.settings.disturbance
        t = float(temperature_C)
        t = self.params.ambient_temperature if not math.isfinite(t) else t
        xi = min(max(1.0 - float(position_mm) / self._stroke_mm, 0.0), 1.0)
        x = self.formulation.model.project_to_band(ca.DM([t, xi]),
                                                   ca.DM(self.params.to_vector()))
        xi = float(x[1])
        offset = float(position_mm) - self._stroke_mm * (1 - xi)
        self.state = np.array([t, xi, 0.0, offset])
        self.covariance = np.diag([s.temperature_noise**2, s.initial_ambient_std**2,
                                   s.initial_output_std**2])
        self.innovation = np.zeros(2)
        self._voltages.clear()

    def update(self, voltage_V: float, temperature_C: float, position_mm: float) -> None:
        """Predict the sample just held at ``voltage_V``, then correct with the readings.

        Parameters
        ----------
        voltage_V : float
            The voltage held over the last sample [V].
        temperature_C : float
            Temperature read now [°C] (NaN: no reading).
        position_mm : float
            Position read now [mm] (NaN: no reading).
        """
        self._voltages.append(self._power(voltage_V))
        if len(self._voltages) <= self.delay:
            return  # the readings still show the state of the first sample
        u = self._voltages[0]
        readings = np.array([temperature_C, position_mm], dtype=float)
        mask = np.isfinite(readings).astype(float)
        measured_xi = not self.formulation.settings.disturbance.output_disturbance
        if measured_xi:
            mask[1] = 0.0
        packed = np.concatenate([self.state, self.covariance.ravel(order="F"), [u],
                                 np.where(mask > 0, readings, 0.0), mask])
        out = np.asarray(self._step(packed)).ravel()
        self.state = out[:4]
        self.covariance = out[4:13].reshape(3, 3, order="F")
        self.innovation = out[13:]
        if measured_xi and math.isfinite(position_mm):
            self.state[1] = min(max(1.0 - float(position_mm) / self._stroke_mm, 0.0), 1.0)
            self.state[3] = 0.0

    def _power(self, voltage_V: float) -> float:
        return (min(max(float(voltage_V), 0.0), self.vmax) / self.vmax) ** 2

    @property
    def prediction_state(self) -> np.ndarray:
        """What the NMPC predicts from: (T [°C], ξ, d_a [°C]).

        With a ``measurement_delay`` of n samples, the filter's estimate of n samples
        ago predicted forward through the n voltages applied since.
        """
        x = self.state[:2]
        if self.delay:
            pending = list(self._voltages)[-self.delay:] if len(self._voltages) > self.delay \
                else list(self._voltages)
            for u in pending:
                x = np.asarray(self._flow(x, [u, self.state[2]])).ravel()
            x[1] = min(max(x[1], 0.0), 1.0)
        return np.array([x[0], x[1], self.state[2]])

    @property
    def output_offset(self) -> float:
        """d_y [mm]: the NMPC tracks ``reference − d_y``."""
        return float(self.state[3])

    @property
    def heat_disturbance(self) -> float:
        """d_a as a heat input d_q = h(T̂) A_s d_a [W] at the estimated temperature."""
        p = self.params
        return float(p.convection(self.state[0]) * p.surface_area * self.state[2])


def detectability(formulation: Formulation, state, voltage_V: float,
                  tolerance: float = 1e-6) -> dict:
    """PBH rank test at λ = 1 of the augmented model linearised at an operating point.

    Three augmented systems with the outputs (T, position): the full one,
    (T, ξ, d_a, d_y); the filter's (T, d_a, d_y) with ξ a known input; and that of
    ``output_disturbance=False``, (T, ξ, d_a) with ξ read from the position. The
    offset-free condition is ``rank [[I − A, −B_d], [C, C_d]] = n_x + n_d`` (the
    disturbances are detectable and distinguishable from the states in steady state).

    Parameters
    ----------
    formulation : Formulation
        The NMPC's problem.
    state : array_like
        (T [°C], ξ) of the operating point.
    voltage_V : float
        The voltage held there [V]; with the state it sets the branch the model
        moves along (Ṫ > 0 heating, < 0 cooling, 0 a hold).
    tolerance : float
        Singular values below ``tolerance`` times the largest count as zero.

    Returns
    -------
    dict
        ``full_rank``, ``full_size`` (4), ``full_smallest_singular_value``,
        ``filter_rank``, ``filter_size`` (3), ``filter_smallest_singular_value``,
        ``heat_only_rank``, ``heat_only_size`` (3), ``heat_only_smallest_singular_value``,
        ``temperature_rate`` [°C per sample], ``martensite_rate`` [per sample].
    """
    flow = disturbance_flow(formulation)
    stroke_mm = 1e3 * formulation.params.stroke
    x = ca.SX.sym("x", 2)
    d = ca.SX.sym("d", 2)
    u = (float(voltage_V) / formulation.limits.vmax) ** 2
    x_next = flow(x, ca.vertcat(u, d[0]))
    z = ca.vertcat(x, d)
    z_next = ca.vertcat(x_next, d)
    outputs = ca.vertcat(x[0], stroke_mm * (1 - x[1]) + d[1])
    point = np.concatenate([np.asarray(state, float).ravel()[:2], [0.0, 0.0]])
    a = np.array(ca.Function("a", [z], [ca.jacobian(z_next, z)])(point))
    c = np.array(ca.Function("c", [z], [ca.jacobian(outputs, z)])(point))
    pbh = np.vstack([np.eye(4) - a, c])
    keep = [0, 2, 3]  # the filter's states: ξ is an input, its row and column go
    pbh_filter = np.vstack([np.eye(3) - a[np.ix_(keep, keep)], c[:, keep]])
    moved = np.asarray(flow(point[:2], [u, 0.0])).ravel() - point[:2]
    # output_disturbance=False: (T, ξ, d_a), ξ read from the position (no d_y).
    heat_only = [0, 1, 2]
    pbh_heat = np.vstack([np.eye(3) - a[np.ix_(heat_only, heat_only)], c[:, heat_only]])

    def rank(matrix):
        values = np.linalg.svd(matrix, compute_uv=False)
        return int(np.sum(values > tolerance * values[0])), float(values[-1])

    (full_rank, full_low), (filter_rank, filter_low) = rank(pbh), rank(pbh_filter)
    heat_rank, heat_low = rank(pbh_heat)
    return {"full_rank": full_rank, "full_size": 4, "full_smallest_singular_value": full_low,
            "filter_rank": filter_rank, "filter_size": 3,
            "filter_smallest_singular_value": filter_low,
            "heat_only_rank": heat_rank, "heat_only_size": 3,
            "heat_only_smallest_singular_value": heat_low,
            "temperature_rate": float(moved[0]), "martensite_rate": float(moved[1])}

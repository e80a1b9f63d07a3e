"""Default gains from one stated rule, the same for both controllers.

The rule (SIMC, Skogestad 2003, on a step test of the model at mid-stroke):

1. Operating point: mid-stroke on the major heating curve, ξ0 = ξ_H(T0) = ½ at
   T0 = μ+ + s(½, T0), the bias load's Clausius–Clapeyron shift s included
   (:meth:`~sma_casadi.model.SMAModel.heating_curve_temperature`; T0 = μ+ without it),
   held by the voltage v0 that balances the heat loss there.
2. Step test: the input is raised by 2 % and the response fitted by a first-order
   plus dead-time model with the two-point method (τ = 1.5 (t63 − t28), θ = t63 − τ).
3. SIMC PI: effective delay θ_e = θ + Ts (the zero-order hold and one sample of
   computation), τc = θ_e ("tight" SIMC), Kc = τ / (k (τc + θ_e)),
   τI = min(τ, 4 (τc + θ_e)), ki = Kc / τI, kd = 0.

PID: one step test, voltage → position. Cascade: the inner loop from a
voltage → temperature test, then the outer loop from a temperature-reference →
position test with that inner loop closed. Gains that are not positive are refused
(:func:`~sma_casadi.controllers.check_gains`), e.g. a cascade whose T0 is above tmax:
its outer test's reference is clipped to tmax and the wire cools.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .closedloop import ClosedLoopSettings, run_closed_loop
from .controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDGains,
    check_gains,
    make_pid_controller,
)
from .errors import InputError
from .hysteresis import major_curves
from .model import SMAModel
from .parameters import Parameters
from .reference import Step
from .simulator import simulate

__all__ = ["FirstOrderModel", "fit_first_order", "simc_pi", "operating_point", "default_gains",
           "default_controller"]

STEP_FRACTION = 0.02


@dataclass(frozen=True)
class FirstOrderModel:
    """First-order plus dead-time fit ``k e^{-θ s} / (τ s + 1)`` of a step test.

    Attributes
    ----------
    gain, time_constant, delay : float
        k [output/input], τ [s], θ [s].
    """

    gain: float
    time_constant: float
    delay: float


def fit_first_order(time, response, input_step: float) -> FirstOrderModel:
    """Two-point (28.3 % / 63.2 %) fit of a step response starting at ``time[0]``.

    Parameters
    ----------
    time, response : array_like
        Response relative to its initial value.
    input_step : float
        Size of the input step.

    Returns
    -------
    FirstOrderModel

    Raises
    ------
    ValueError
        If the step test shows no response.
    """
    time = np.asarray(time) - time[0]
    response = np.asarray(response) - response[0]
    final = response[-1]
    if abs(final) < 1e-12:
        raise ValueError("step test: no response")
    normalised = response / final
    t28 = float(np.interp(0.283, np.maximum.accumulate(normalised), time))
    t63 = float(np.interp(0.632, np.maximum.accumulate(normalised), time))
    tau = 1.5 * (t63 - t28)
    return FirstOrderModel(gain=final / input_step, time_constant=tau, delay=max(t63 - tau, 0.0))


def simc_pi(plant: FirstOrderModel, sample_time: float) -> PIDGains:
    """SIMC PI gains with τc = θ_e = θ + Ts (module docstring, step 3).

    Parameters
    ----------
    plant : FirstOrderModel
    sample_time : float
        Ts [s].

    Returns
    -------
    PIDGains
        ``kp = τ / (K (τc + θ_e))``, ``ki = kp / min(τ, 4 (τc + θ_e))``, ``kd = 0``.
    """
    delay = plant.delay + sample_time
    closed_loop = delay
    kc = plant.time_constant / (plant.gain * (closed_loop + delay))
    integral_time = min(plant.time_constant, 4.0 * (closed_loop + delay))
    return PIDGains(kp=float(kc), ki=float(kc / integral_time), kd=0.0)


def operating_point(params: Parameters, model: SMAModel | None = None):
    """Mid-stroke on the heating curve: ``(x0, v0)`` with x0 = (T0, ξ_H(T0)) and ξ_H(T0) = ½.

    T0 is the heating curve's mid-point under the bias load,
    :meth:`SMAModel.heating_curve_temperature` of ½: μ+ plus the Clausius–Clapeyron
    shift s(½, T0), exactly μ+ without one.

    Parameters
    ----------
    params : Parameters
    model : SMAModel, optional

    Returns
    -------
    x0 : list of float
        ``[T0, ξ_H(T0)]``.
    v0 : float
        The voltage [V] that holds T0 (heat input equal to the convective loss).
    """
    model = model or SMAModel()
    temperature = model.heating_curve_temperature(params, 0.5)
    shift = float(model.stress_shift([temperature, 0.5], params.to_dict())[0])
    xi = float(major_curves(temperature, params.mu_plus + shift, params.sigma_plus,
                            params.mu_minus + shift, params.sigma_minus)[0])
    return [temperature, xi], math.sqrt(float(model.holding_voltage_squared(temperature, xi,
                                                                             params)))


def _test_length(params: Parameters, temperature: float) -> float:
    return 12.0 * params.thermal_time_constant(temperature)


def _open_loop_test(params, sample_time, model):
    x0, v0 = operating_point(params, model)
    duration = _test_length(params, x0[0])
    time = np.arange(0.0, duration, sample_time / 10)
    result = simulate(params, time, np.full_like(time, v0 * (1 + STEP_FRACTION)), x0=x0,
                      model=model)
    return result, v0 * STEP_FRACTION


class _HeldTemperature(CascadePIDController):
    """Cascade with the outer loop opened: a constant temperature reference."""

    name = "cascade_outer_open"

    def __init__(self, inner: PIDGains, limits, temperature_ref, inner_integral):
        super().__init__(CascadeGains(PIDGains(0.0), inner), limits)
        self._temperature_ref, self._inner_integral = temperature_ref, inner_integral

    def initial_memory(self, measurement):
        memory = super().initial_memory(measurement)
        memory[0], memory[3] = self._temperature_ref, self._inner_integral
        return memory


def default_gains(kind: str, params: Parameters, limits: ControllerLimits | None = None):
    """Gains from the rule of this module.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    params : Parameters
        The model the step tests run on.
    limits : ControllerLimits, optional
        Its ``sample_time`` enters the rule.

    Returns
    -------
    PIDGains or CascadeGains

    Raises
    ------
    InputError
        When the rule gives a gain that is not positive (:func:`check_gains`), e.g.
        a cascade whose mid-stroke temperature is above ``limits.tmax``.
    """
    limits = limits or ControllerLimits.for_parameters(params)
    model = SMAModel()
    ts = limits.sample_time
    source = f"the SIMC rule ({kind}) for these parameters"
    test, dv = _open_loop_test(params, ts, model)
    if kind == "pid":
        return check_gains(simc_pi(fit_first_order(test.time, test.position, dv), ts), source)
    if kind != "cascade":
        raise InputError(f"unknown controller {kind!r}: expected pid or cascade")
    inner = simc_pi(fit_first_order(test.time, test.temperature, dv), ts)
    x0, v0 = operating_point(params, model)
    d_temperature = STEP_FRACTION * (x0[0] - params.ambient_temperature)
    hint = ""
    if x0[0] + d_temperature > limits.tmax:
        hint = (f"; its outer step test holds {x0[0] + d_temperature:.2f} °C (mid-stroke on the "
                f"heating curve), above tmax {limits.tmax:g} °C")
    held = _HeldTemperature(inner, limits, x0[0] + d_temperature, v0)

    # The outer gains are zero, so the reference only sets the metrics window.
    reference = Step(final=0.0, at=0.0, initial=0.0, duration=_test_length(params, x0[0]))
    run = run_closed_loop(held, params, reference,
                          ClosedLoopSettings(sample_time=ts, initial_state=tuple(x0)))
    outer = simc_pi(fit_first_order(run.time, run.position, d_temperature), ts)
    return check_gains(CascadeGains(outer=outer, inner=inner), source, hint)


def default_controller(kind: str, params: Parameters, limits: ControllerLimits | None = None):
    """A :class:`PIDController` or :class:`CascadePIDController` with :func:`default_gains`.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    params : Parameters
    limits : ControllerLimits, optional

    Returns
    -------
    PIDController or CascadePIDController

    Raises
    ------
    InputError
        If ``kind`` is neither, or the rule's gains are refused
        (:func:`default_gains`).
    """
    limits = limits or ControllerLimits.for_parameters(params)
    gains = default_gains(kind, params, limits)
    return make_pid_controller(kind, gains, limits)

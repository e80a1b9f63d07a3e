"""How long a fixed RK4 step the wire allows: stability and accuracy at any power.

The model is integrated with fixed-step RK4 (≤ ``ModelSettings.max_step``, 1 ms). At
the voltages of a rig that is far inside RK4's stability region, but the heat
balance stiffens with temperature (h(T) grows with T², so the loss grows with T³)
and at a few hundred volts on the 0.038 mm wire a 1 ms step diverges: before this
module, ``simulate --steps 0:0,1:800`` printed T = −2699 °C. The step is now chosen
from the wire's own rates:

* **stability** of the thermal balance: λ(T) = ∂(loss)/∂T / (ρ c V) at the hottest
  temperature reachable, h·λ ≤ 1 (RK4 is stable up to h·λ ≈ 2.8);
* **accuracy** of the hysteresis: the temperature moves at most ``σ_min / 2`` per
  step, so ξ is resolved through the transformation band.

The hottest reachable temperature is the larger of the start and the steady state
of the largest voltage. Above :data:`MAX_TEMPERATURE` (near the melting point of
NiTi, 1310 °C) the model means nothing: :func:`check_voltage` refuses such inputs
with one line. At the voltages of the presets' use (≤ 10–15 V) the bound is above
1 ms and nothing changes.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError
from .limits import check_work
from .parameters import Parameters
from .wire import resistance_range

__all__ = ["MAX_TEMPERATURE", "steady_temperature", "max_voltage", "check_voltage",
           "step_bound", "step_count", "substeps_for", "interval_steps"]

#: Hottest temperature the model is integrated to [°C]; NiTi melts at about 1310 °C.
MAX_TEMPERATURE = 1300.0


def _min_resistance(params: Parameters) -> float:
    """Smallest resistance over ξ ∈ [0, 1] [Ω] (:func:`~sma_casadi.wire.resistance_range`)."""
    return resistance_range(params)[0]


def steady_temperature(params: Parameters, voltage: float) -> float:
    """Steady-state temperature at a held voltage, with the smallest resistance [°C].

    The root of v²/R_min = h(T) A_s (T − T_e) by bisection (the loss increases with T
    above ambient for the presets' h ≥ 0); an upper bound of the true steady state.

    Parameters
    ----------
    params : Parameters
    voltage : float
        Held voltage [V] (its magnitude counts).

    Returns
    -------
    float
        T [°C]; ``inf`` when no temperature below 10⁶ °C balances the power.

    Examples
    --------
    >>> from sma_casadi import preset
    >>> 80 < steady_temperature(preset("paper"), 5.0) < 90
    True
    """
    power = voltage**2 / _min_resistance(params)
    low, high = params.ambient_temperature, 1e6
    if params.heat_loss(high) < power:
        return math.inf
    for _ in range(200):
        mid = 0.5 * (low + high)
        if params.heat_loss(mid) < power:
            low = mid
        else:
            high = mid
        if high - low < 1e-9 * max(1.0, abs(high)):
            break
    return high


def max_voltage(params: Parameters, temperature: float = MAX_TEMPERATURE) -> float:
    """The voltage whose steady state (smallest resistance) is ``temperature`` [V].

    Parameters
    ----------
    params : Parameters
    temperature : float
        Steady-state temperature [°C], default :data:`MAX_TEMPERATURE`.

    Returns
    -------
    float
        Voltage [V].

    Examples
    --------
    >>> from sma_casadi import preset
    >>> 150 < max_voltage(preset("paper")) < 250
    True
    """
    loss = max(float(params.heat_loss(temperature)), 0.0)
    return math.sqrt(loss * _min_resistance(params))


def check_voltage(params: Parameters, voltage: float, source: str = "voltage") -> None:
    """Refuse a voltage that would drive the wire beyond :data:`MAX_TEMPERATURE`.

    Parameters
    ----------
    params : Parameters
    voltage : float
        Largest voltage of an input [V].
    source : str
        What the voltage came from, for the message (a file and column, an option).

    Raises
    ------
    InputError
        One line: the voltage, where it came from, and the largest one allowed.
    """
    if not math.isfinite(voltage):
        raise InputError(f"{source}: voltage {voltage} is not finite")
    limit = max_voltage(params)
    if abs(voltage) > limit:
        raise InputError(
            f"{source}: {abs(voltage):.4g} V would heat this wire beyond "
            f"{MAX_TEMPERATURE:.0f} °C (near NiTi's melting point, where the model means "
            f"nothing); at most {limit:.4g} V")


def _thermal_eigenvalue(params: Parameters, temperature: float) -> float:
    """|∂Ṫ/∂T| = [h(T) + h'(T)(T − T_e)] A_s / (ρ c V) [1/s]."""
    h = params.convection(temperature)
    slope = params.h1 + 2.0 * params.h2 * temperature
    derivative = (h + slope * (temperature - params.ambient_temperature)) * params.surface_area
    return abs(derivative) / params.heat_capacity


def step_bound(params: Parameters, voltage: float, start_temperature: float | None = None,
               ) -> float:
    """Longest RK4 step [s] that keeps the integration stable and ξ resolved.

    Parameters
    ----------
    params : Parameters
    voltage : float
        Largest voltage held over the steps [V].
    start_temperature : float, optional
        Initial temperature [°C] (default ambient).

    Returns
    -------
    float
        The bound; ``inf`` where neither criterion binds (no power, no loss slope).

    Examples
    --------
    >>> from sma_casadi import preset
    >>> step_bound(preset("paper"), 10.0) > 1e-3      # 1 ms RK4 is fine at 10 V
    True
    >>> step_bound(preset("paper"), 150.0) < 1e-4
    True
    """
    start = params.ambient_temperature if start_temperature is None else start_temperature
    hottest = max(start, steady_temperature(params, voltage))
    hottest = min(hottest, 2 * MAX_TEMPERATURE)
    temps = [t for t in (params.ambient_temperature, start, hottest) if math.isfinite(t)]
    lam = max(_thermal_eigenvalue(params, t) for t in temps)
    heating = voltage**2 / _min_resistance(params)
    losses = max(abs(float(params.heat_loss(t))) for t in temps)
    rate = max(heating, losses) / params.heat_capacity   # |Ṫ| ≤ max(heat in, heat out)
    sigma = min(params.sigma_plus, params.sigma_minus)
    bounds = [1.0 / lam if lam > 0 else math.inf, 0.5 * sigma / rate if rate > 0 else math.inf]
    return min(bounds)


def step_count(length, max_step):
    """RK4 steps of at most ``max_step`` over ``length``: ``max(1, ceil(length / max_step))``.

    The one rule every integrator here uses (the model's discrete step, the plants,
    the open-loop grid, the batch and bench defaults, the NMPC's transcription); a
    1e-9 slack on the ratio keeps ``ceil(0.01 / 0.001)`` at 10 despite rounding.

    Parameters
    ----------
    length : float or array_like
        Interval length(s) [s].
    max_step : float or array_like
        Longest step [s] (one per interval, or one for all).

    Returns
    -------
    int or ndarray
        An int for a scalar length; a float array of counts otherwise (``inf`` where a
        degenerate step would need unboundedly many, for the caller's work check).

    Examples
    --------
    >>> step_count(0.01, 0.001), step_count(0.0, 0.001)
    (10, 1)
    """
    counts = np.maximum(1.0, np.ceil(np.asarray(length, dtype=float) / max_step - 1e-9))
    return int(counts) if counts.ndim == 0 else counts


def substeps_for(params: Parameters, sample_time: float, max_step: float, voltage: float,
                 start_temperature: float | None = None) -> int:
    """RK4 steps per sample: ``ceil(sample_time / min(max_step, step_bound(...)))``.

    Equal to the fixed rule ``ceil(sample_time / max_step)`` wherever the wire's rates
    allow ``max_step``, so results at ordinary voltages do not change.

    Parameters
    ----------
    params : Parameters
    sample_time : float
        Sample time [s].
    max_step : float
        The model's longest RK4 step [s] (``ModelSettings.max_step``).
    voltage : float
        Largest voltage held [V].
    start_temperature : float, optional
        Initial temperature [°C].

    Returns
    -------
    int
        ≥ 1.

    Raises
    ------
    InputError
        More steps than :func:`sma_casadi.limits.max_samples` (degenerate parameters).
    """
    step = min(max_step, step_bound(params, voltage, start_temperature))
    steps = sample_time / step
    check_work(steps, f"one {sample_time:g} s sample at the RK4 step the wire's rates allow "
               f"({step:.3g} s at {voltage:g} V)", "lower the voltage or check the wire's "
               "parameters (heat capacity, convection)")
    return step_count(sample_time, step)


def interval_steps(params: Parameters, voltage, max_step: float,
                   start_temperature: float | None = None):
    """The longest RK4 step of each interval of a voltage profile [s].

    ``max_step`` wherever the interval's voltage allows it (the plain fixed-step rule,
    so ordinary profiles integrate exactly as before); on the intervals whose voltage
    needs shorter steps, the bound of the profile's largest voltage.

    Parameters
    ----------
    params : Parameters
    voltage : array_like
        Voltage held over each interval [V], finite (see :func:`check_voltage`).
    max_step : float
        The model's longest RK4 step [s].
    start_temperature : float, optional
        Initial temperature [°C].

    Returns
    -------
    float or ndarray
        ``max_step`` when no interval needs less, else one step per interval.
    """
    magnitude = np.abs(np.asarray(voltage, dtype=float))
    if magnitude.size == 0:
        return max_step
    peak = float(magnitude.max())
    bound = step_bound(params, peak, start_temperature)
    if bound >= max_step:
        return max_step
    # The largest voltage that still allows max_step (step_bound decreases with voltage).
    low, high = 0.0, peak
    if step_bound(params, 0.0, start_temperature) < max_step:
        high = 0.0
    for _ in range(60):
        mid = 0.5 * (low + high)
        if step_bound(params, mid, start_temperature) >= max_step:
            low = mid
        else:
            high = mid
    return np.where(magnitude > low, bound, max_step)

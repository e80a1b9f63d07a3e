"""The extended Kalman filter of self-sensing: the model's RK4 step, resistance v / i only.

The filter's prediction is the model's own RK4 step and its Jacobians are
CasADi's exact derivatives of that step and of the resistance output, built once
as CasADi functions. What it can and cannot observe is stated in
:mod:`sma_casadi.estimation` (and ``docs/selfsensing.md``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError
from ..hysteresis import curve_temperature
from ..model import ModelSettings, SMAModel
from ..parameters import Parameters

__all__ = ["EstimatorSettings", "ExtendedKalmanFilter", "filter_model"]

#: RK4 steps inside one prediction function call; longer intervals are split.
_PREDICTION_SUBSTEPS = 10


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and start-up of the extended Kalman filter.

    Parameters
    ----------
    resistance_noise : float
        Standard deviation of a resistance reading v/i [Ω] (default 0.15 Ω rms).
    current_noise : float
        Additive noise of the current reading [A]; it adds (R² σ_i / v)² to the
        reading's variance, which is why low-voltage readings weigh little.
    min_reading_voltage : float
        Readings taken at |v| below this [V] are ignored (no current, no reading).
    temperature_process_noise : float
        Intensity q_T [°C/√s] of the white noise on Ṫ: model error of the thermal
        balance (convection, ambient, power). It sets how far the temperature
        estimate is trusted where R does not see T: the open-loop variance tends to
        about q_T² τ / 2 with τ the thermal time constant (≈ 0.9 °C std at the default
        on the ``paper`` preset).
    martensite_process_noise : float
        Intensity q_ξ [1/√s] of the white noise on ξ̇ (hysteresis model error).
    initial_temperature : float or None
        Prior mean of T [°C]; None: the model's ambient temperature.
    initial_martensite_fraction : float
        Prior mean of ξ (default 1, the cold fully martensitic start).
    initial_temperature_std, initial_martensite_std : float
        Prior standard deviations [°C], [-].
    band_projection : bool
        Move estimates that leave the hysteresis band ξ_C(T) ≤ ξ ≤ ξ_H(T) back onto
        it along T (the only direction in which R says nothing).
    band_margin : float
        The band is widened by this many standard deviations of ξ before
        projecting, so that resistance noise near saturation cannot drag T.

    Raises
    ------
    InputError
        For a negative or non-finite setting, both noises 0, or an initial ξ outside
        [0, 1].
    """

    resistance_noise: float = 0.15
    current_noise: float = 0.0
    min_reading_voltage: float = 0.05
    temperature_process_noise: float = 2.0
    martensite_process_noise: float = 0.02
    initial_temperature: float | None = None
    initial_martensite_fraction: float = 1.0
    initial_temperature_std: float = 10.0
    initial_martensite_std: float = 0.2
    band_projection: bool = True
    band_margin: float = 3.0

    def __post_init__(self):
        for name in ("resistance_noise", "current_noise", "min_reading_voltage",
                     "temperature_process_noise", "martensite_process_noise",
                     "initial_temperature_std", "initial_martensite_std", "band_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"estimator setting {name} must be finite and ≥ 0, got {value}")
        if self.resistance_noise == 0 and self.current_noise == 0:
            raise InputError("estimator: resistance_noise and current_noise cannot both be 0")
        if not 0.0 <= self.initial_martensite_fraction <= 1.0:
            raise InputError("estimator: initial_martensite_fraction must lie in [0, 1]")


def _filter_functions(model: SMAModel):
    """Build the EKF's prediction and update as CasADi functions (once per model)."""
    x = ca.SX.sym("x", 2)
    v = ca.SX.sym("v")
    theta = ca.SX.sym("theta", model.n_parameters)
    dt = ca.SX.sym("dt")
    q = ca.SX.sym("q", 2)
    cov = ca.SX.sym("P", 2, 2)
    x_next = x
    for _ in range(_PREDICTION_SUBSTEPS):
        x_next = model.rk4(x_next, v, theta, dt / _PREDICTION_SUBSTEPS)
    transition = ca.jacobian(x_next, x)
    cov_next = transition @ cov @ transition.T + ca.diag(q) * dt
    predict = ca.Function("ekf_predict", [x, cov, v, theta, dt, q],
                          [x_next, 0.5 * (cov_next + cov_next.T)],
                          ["x", "P", "v", "theta", "dt", "q"], ["x_pred", "P_pred"],
                          {"cse": True})
    reading = ca.SX.sym("r")
    reading_var = ca.SX.sym("r_var")
    resistance = model.outputs(x, 0, theta)[2]
    sens = ca.jacobian(resistance, x)
    innovation = reading - resistance
    innovation_var = sens @ cov @ sens.T + reading_var
    gain = cov @ sens.T / innovation_var
    joseph = ca.SX.eye(2) - gain @ sens
    cov_post = joseph @ cov @ joseph.T + gain @ gain.T * reading_var
    update = ca.Function("ekf_update", [x, cov, reading, reading_var, theta],
                         [x + gain * innovation, cov_post, innovation, innovation_var, resistance],
                         ["x", "P", "r", "r_var", "theta"],
                         ["x_post", "P_post", "innovation", "innovation_var", "r_pred"],
                         {"cse": True})
    return predict, update


_FUNCTIONS: dict[int, tuple] = {}


@functools.lru_cache(maxsize=1)
def _position_gradient() -> ca.Function:
    """∂position/∂(T, ξ) of :meth:`SMAModel.position_mm` (the one formula), once."""
    x = ca.SX.sym("x", 2)
    theta = ca.SX.sym("theta", len(Parameters.names()))
    position = SMAModel.position_mm(x, SMAModel.unpack(theta))
    return ca.Function("position_gradient", [x, theta], [ca.jacobian(position, x)])


def filter_model() -> SMAModel:
    """The model the filter predicts with: the default one, without clipping ξ to the band.

    The plant's RK4 may clip ξ onto the hysteresis band at the current T. In a
    filter that clip points the wrong way: with a wrong T̂ it overwrites the
    well-measured ξ̂ (and zeroes ∂ξ⁺/∂ξ, so the reading can no longer correct it),
    whereas the band should correct the poorly known T̂. The filter therefore
    predicts without the clip and projects along T instead (``band_projection``).

    Returns
    -------
    SMAModel
        ``SMAModel(ModelSettings(project_to_band=False))``, built once per process.
    """
    return _filter_model()


@functools.lru_cache(maxsize=1)
def _filter_model() -> SMAModel:
    return SMAModel(ModelSettings(project_to_band=False))


class ExtendedKalmanFilter:
    """EKF on the symbolic model, measuring only the resistance v / i.

    Parameters
    ----------
    params : Parameters
        The model the filter runs on.
    settings : EstimatorSettings, optional
    model : SMAModel, optional
        Default :func:`filter_model`.

    Attributes
    ----------
    state : ndarray
        Current estimate (T [°C], ξ).
    covariance : ndarray
        Its 2×2 covariance.
    readings_used : int
        Resistance readings incorporated since the last reset.
    """

    def __init__(self, params: Parameters, settings: EstimatorSettings | None = None,
                 model: SMAModel | None = None):
        self.params = params
        self.settings = settings or EstimatorSettings()
        self.model = model or filter_model()
        key = id(self.model)
        if key not in _FUNCTIONS:
            _FUNCTIONS[key] = (self.model, *_filter_functions(self.model))
        _, self._predict, self._update = _FUNCTIONS[key]
        self._theta = params.to_vector()
        s = self.settings
        self._q = [s.temperature_process_noise**2, s.martensite_process_noise**2]
        self.reset()

    def reset(self, temperature: float | None = None,
              martensite_fraction: float | None = None) -> None:
        """Return to the prior (settings' values unless given here).

        Parameters
        ----------
        temperature : float, optional
            Prior mean of T [°C]; default the settings' (or ambient).
        martensite_fraction : float, optional
            Prior mean of ξ; default the settings'.
        """
        s = self.settings
        t0 = temperature if temperature is not None else s.initial_temperature
        t0 = self.params.ambient_temperature if t0 is None else t0
        xi0 = s.initial_martensite_fraction if martensite_fraction is None else martensite_fraction
        self.state = np.array([float(t0), float(xi0)])
        self.covariance = np.diag([s.initial_temperature_std**2, s.initial_martensite_std**2])
        self.readings_used = 0
        self.last_innovation = (math.nan, math.nan)

    def predict(self, voltage: float, dt: float) -> None:
        """Propagate the estimate over ``dt`` with ``voltage`` held (heating included).

        Parameters
        ----------
        voltage : float
            Voltage held over the interval [V].
        dt : float
            Interval [s]; nothing happens for dt ≤ 0.
        """
        if dt <= 0:
            return
        chunks = max(1, math.ceil(dt / (_PREDICTION_SUBSTEPS * self.model.settings.max_step)
                                  - 1e-9))
        for _ in range(chunks):
            x, cov = self._predict(self.state, self.covariance, float(voltage), self._theta,
                                   dt / chunks, self._q)
            self.state = np.asarray(x).ravel()
            self.covariance = np.asarray(cov)
        self._constrain()

    def reading_variance(self, voltage: float, resistance: float) -> float:
        """Variance of the reading v / i [Ω²]: resistance noise plus mapped current noise.

        Parameters
        ----------
        voltage : float
            Voltage of the reading [V] (nonzero).
        resistance : float
            The reading v / i [Ω].

        Returns
        -------
        float
            ``resistance_noise² + (R² · current_noise / |v|)²`` [Ω²].
        """
        s = self.settings
        return s.resistance_noise**2 + (resistance**2 * s.current_noise / abs(voltage))**2

    def update(self, voltage: float, current: float) -> bool:
        """Incorporate the current that flowed under ``voltage`` at the present state.

        Parameters
        ----------
        voltage : float
            Applied voltage [V].
        current : float
            Current read under it [A] (NaN: no reading).

        Returns
        -------
        bool
            False when there was no usable reading (|v| too small, current missing
            or not positive); the estimate is then left as predicted.
        """
        if (not math.isfinite(current) or not math.isfinite(voltage)
                or abs(voltage) < self.settings.min_reading_voltage or current * voltage <= 0):
            self.last_innovation = (math.nan, math.nan)
            return False
        reading = voltage / current
        x, cov, innovation, innovation_var, _ = self._update(
            self.state, self.covariance, reading, self.reading_variance(voltage, reading),
            self._theta)
        self.state = np.asarray(x).ravel()
        self.covariance = np.asarray(cov)
        self.last_innovation = (float(innovation), float(innovation_var))
        self.readings_used += 1
        self._constrain()
        return True

    def _constrain(self) -> None:
        temperature, xi = self.state
        xi = min(max(xi, 0.0), 1.0)
        if self.settings.band_projection:
            temperature = self._project_on_band(temperature, xi)
        self.state = np.array([temperature, xi])

    def _project_on_band(self, temperature: float, xi: float) -> float:
        # ξ ≤ ξ_H(T) ⇔ T ≤ T_H(ξ) and ξ ≥ ξ_C(T) ⇔ T ≥ T_C(ξ), both curves decreasing;
        # ξ is uncertain, so the bounds use the least restrictive ξ within the margin.
        p = self.params
        spread = self.settings.band_margin * math.sqrt(max(self.covariance[1, 1], 0.0))
        low_xi, high_xi = xi - spread, xi + spread
        if low_xi > 0.0:
            upper = float(curve_temperature(low_xi, p.mu_plus, p.sigma_plus))
            temperature = min(temperature, upper)
        if high_xi < 1.0:
            lower = float(curve_temperature(high_xi, p.mu_minus, p.sigma_minus))
            temperature = max(temperature, lower)
        return temperature

    @property
    def temperature(self) -> float:
        """Estimated temperature [°C]."""
        return float(self.state[0])

    @property
    def martensite_fraction(self) -> float:
        """Estimated martensite fraction."""
        return float(self.state[1])

    @property
    def position_mm(self) -> float:
        """Estimated position (contraction) [mm] (:meth:`SMAModel.position_mm`, thermal
        expansion included when the parameters have it)."""
        return float(SMAModel.position_mm(self.state, SMAModel.unpack(self.params.to_vector())))

    @property
    def std(self) -> dict[str, float]:
        """Standard deviations of temperature [°C], martensite fraction and position [mm].

        The position's is propagated through the position's gradient in (T, ξ),
        (−1e3·α·l, −1e3·stroke): with α = 0 it is 1e3·stroke·std(ξ).
        """
        var = np.maximum(np.diag(self.covariance), 0.0)
        xi_std = math.sqrt(var[1])
        if self.params.thermal_expansion:
            gradient = np.asarray(_position_gradient()(self.state, self.params.to_vector()),
                                  dtype=float).ravel()
            position_var = float(gradient @ self.covariance @ gradient)
        else:
            position_var = (1e3 * self.params.stroke * xi_std) ** 2
        return {"temperature_C": math.sqrt(var[0]), "martensite_fraction": xi_std,
                "position_mm": math.sqrt(max(position_var, 0.0))}

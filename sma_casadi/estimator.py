"""Self-sensing: estimate temperature, martensite fraction and position from voltage and current.

The wire's resistance R = v / i is the only measurement. An extended Kalman
filter (EKF) runs on the symbolic model: its prediction is the model's own RK4
step and its Jacobians are CasADi's exact derivatives of that step and of the
resistance output, built once as CasADi functions.

Observability, stated plainly (see ``docs/selfsensing.md``): R = ρ_e(ξ) l(ξ)² / V
depends on ξ only, not on T. The resistance therefore measures ξ (and the
position, x = stroke·(1 − ξ)) directly, while T is seen only through the way ξ
moves with T inside the transformation bands. Where ξ is saturated (cold and
fully martensitic, hot and fully austenitic) or flat (a reversal inside the
hysteresis loop), T is unobservable from R; the filter then runs the thermal
balance open loop with the known input power v·i, and its temperature variance
grows to the level the process noise and the stable thermal dynamics set — the
covariance says so rather than pretending. One piece of information the
linearisation misses is kept by a projection: the hysteresis band
ξ_C(T) ≤ ξ ≤ ξ_H(T) bounds T given ξ, so an estimate outside the band (widened
by the ξ uncertainty) is moved back onto it along T.

Zero voltage gives no current and no reading. In closed loop the
:class:`SelfSensingController` never applies less than a small sensing voltage
(:class:`SensingSettings`, default 0.5 V, ≈ 0.9 °C of self-heating at ambient);
the plant sees that voltage and the filter's prediction includes its heating.
Offline, rows with (near) zero voltage or a missing current are prediction-only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .controllers import CascadePIDController, ControllerLimits, SymbolicController
from .data import ExperimentLog, write_csv
from .errors import InputError
from .frames import DataFrameMixin
from .hysteresis import curve_temperature
from .model import ModelSettings, SMAModel
from .parameters import Parameters

__all__ = ["EstimatorSettings", "ExtendedKalmanFilter", "EstimationResult", "estimate_signals",
           "estimate_log", "SensingSettings", "SelfSensingController", "bench_factory",
           "ESTIMATE_COLUMNS", "filter_model"]

#: Columns of an estimate CSV (``sma-casadi estimate --out``).
ESTIMATE_COLUMNS = ("time_s", "voltage_V", "current_A", "resistance_ohm", "temperature_C",
                    "temperature_std_C", "martensite_fraction", "martensite_fraction_std",
                    "position_mm", "position_std_mm")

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


def filter_model() -> SMAModel:
    """The model the filter predicts with: the default one, without clipping ξ to the band.

    The plant's RK4 may clip ξ onto the hysteresis band at the current T. In a
    filter that clip points the wrong way: with a wrong T̂ it overwrites the
    well-measured ξ̂ (and zeroes ∂ξ⁺/∂ξ, so the reading can no longer correct it),
    whereas the band should correct the poorly known T̂. The filter therefore
    predicts without the clip and projects along T instead (``band_projection``).
    """
    global _FILTER_MODEL
    if _FILTER_MODEL is None:
        names = {f.name for f in dataclasses.fields(ModelSettings)}
        settings = ModelSettings(project_to_band=False) if "project_to_band" in names else None
        _FILTER_MODEL = SMAModel(settings)
    return _FILTER_MODEL


_FILTER_MODEL: SMAModel | None = None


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
        """Return to the prior (settings' values unless given here)."""
        s = self.settings
        t0 = temperature if temperature is not None else s.initial_temperature
        t0 = self.params.ambient_temperature if t0 is None else t0
        xi0 = s.initial_martensite_fraction if martensite_fraction is None else martensite_fraction
        self.state = np.array([float(t0), float(xi0)])
        self.covariance = np.diag([s.initial_temperature_std**2, s.initial_martensite_std**2])
        self.readings_used = 0
        self.last_innovation = (math.nan, math.nan)

    def predict(self, voltage: float, dt: float) -> None:
        """Propagate the estimate over ``dt`` [s] with ``voltage`` held (heating included)."""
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
        """Variance of the reading v / i [Ω²]: resistance noise plus mapped current noise."""
        s = self.settings
        return s.resistance_noise**2 + (resistance**2 * s.current_noise / abs(voltage))**2

    def update(self, voltage: float, current: float) -> bool:
        """Incorporate the current that flowed under ``voltage`` at the present state.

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
        """Estimated position (contraction) [mm]."""
        return 1e3 * self.params.stroke * (1.0 - self.state[1])

    @property
    def std(self) -> dict[str, float]:
        """Standard deviations of temperature [°C], martensite fraction and position [mm]."""
        var = np.maximum(np.diag(self.covariance), 0.0)
        xi_std = math.sqrt(var[1])
        return {"temperature_C": math.sqrt(var[0]), "martensite_fraction": xi_std,
                "position_mm": 1e3 * self.params.stroke * xi_std}


@dataclass
class EstimationResult(DataFrameMixin):
    """Estimates of a run, one row per sample, with their standard deviations.

    Attributes
    ----------
    time, voltage, current : ndarray
        [s], [V] applied from ``time[k]``, [A] read at ``time[k]`` (NaN if none).
    resistance : ndarray
        The reading v/i [Ω] (NaN where none was used).
    temperature, martensite_fraction, position : ndarray
        Estimates at ``time[k]`` after that row's reading [°C], [-], [mm].
    temperature_std, martensite_fraction_std, position_std : ndarray
        Their standard deviations.
    truth : dict of str to ndarray
        Measured or true ``temperature_C`` / ``position_mm`` / ``martensite_fraction``
        when known, for :meth:`errors` and :meth:`plot`.
    """

    time: np.ndarray
    voltage: np.ndarray
    current: np.ndarray
    resistance: np.ndarray
    temperature: np.ndarray
    temperature_std: np.ndarray
    martensite_fraction: np.ndarray
    martensite_fraction_std: np.ndarray
    position: np.ndarray
    position_std: np.ndarray
    truth: dict = field(default_factory=dict)

    _ESTIMATES = {"temperature_C": ("temperature", "temperature_std"),
                  "martensite_fraction": ("martensite_fraction", "martensite_fraction_std"),
                  "position_mm": ("position", "position_std")}

    def columns(self) -> dict[str, np.ndarray]:
        """Signals under :data:`ESTIMATE_COLUMNS`."""
        values = (self.time, self.voltage, self.current, self.resistance, self.temperature,
                  self.temperature_std, self.martensite_fraction, self.martensite_fraction_std,
                  self.position, self.position_std)
        return dict(zip(ESTIMATE_COLUMNS, values, strict=True))

    def to_csv(self, path):
        """Write the estimates (atomically); returns the path."""
        return write_csv(path, self.columns())

    def errors(self, skip: float = 0.0) -> dict[str, dict[str, float]]:
        """Estimation error against :attr:`truth`, per channel.

        Parameters
        ----------
        skip : float
            Ignore the first ``skip`` seconds (start-up transient).

        Returns
        -------
        dict
            ``{channel: {"rmse", "max_abs", "mean_std", "within_2std"}}`` where
            ``within_2std`` is the fraction of samples with |error| ≤ 2σ.
        """
        out = {}
        keep = self.time >= self.time[0] + skip
        for channel, (mean_name, std_name) in self._ESTIMATES.items():
            if channel not in self.truth:
                continue
            truth = np.asarray(self.truth[channel], dtype=float)
            ok = keep & np.isfinite(truth)
            if not ok.any():
                continue
            err = getattr(self, mean_name)[ok] - truth[ok]
            std = getattr(self, std_name)[ok]
            out[channel] = {"rmse": float(np.sqrt(np.mean(err**2))),
                            "max_abs": float(np.max(np.abs(err))),
                            "mean_std": float(np.mean(std)),
                            "within_2std": float(np.mean(np.abs(err) <= 2 * std))}
        return out

    def plot(self, path=None, title=None):
        """Estimates with ±2σ bands, the truth where known, and the voltage.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .graphics import _pyplot, save_figure

        plt = _pyplot()
        fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 8.2))
        panels = [("temperature_C", "temperature [°C]"),
                  ("martensite_fraction", "martensite fraction"), ("position_mm", "position [mm]")]
        for ax, (channel, label) in zip(axes, panels, strict=False):
            mean_name, std_name = self._ESTIMATES[channel]
            mean, std = getattr(self, mean_name), getattr(self, std_name)
            ax.fill_between(self.time, mean - 2 * std, mean + 2 * std, alpha=0.25,
                            label="estimate ±2σ")
            ax.plot(self.time, mean, label="estimate")
            if channel in self.truth:
                ax.plot(self.time, self.truth[channel], "k--", lw=1, label="measured / true")
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        axes[3].step(self.time, self.voltage, where="post")
        axes[3].set_ylabel("voltage [V]")
        axes[3].set_xlabel("time [s]")
        axes[3].grid(True, alpha=0.3)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return fig


class _Recorder:
    """Collects per-sample estimates of a filter into an :class:`EstimationResult`."""

    def __init__(self):
        self.rows = []

    def add(self, time, voltage, current, used, ekf: ExtendedKalmanFilter):
        std = ekf.std
        resistance = voltage / current if used else math.nan
        self.rows.append((time, voltage, current, resistance, ekf.temperature,
                          std["temperature_C"], ekf.martensite_fraction,
                          std["martensite_fraction"], ekf.position_mm, std["position_mm"]))

    def result(self, truth=None) -> EstimationResult:
        data = np.array(self.rows, dtype=float).reshape(-1, len(ESTIMATE_COLUMNS))
        return EstimationResult(*data.T, truth=dict(truth or {}))


def estimate_signals(params: Parameters, time, voltage, current,
                     settings: EstimatorSettings | None = None, truth: dict | None = None,
                     model: SMAModel | None = None) -> EstimationResult:
    """Run the EKF offline over logged signals.

    Row k holds the voltage applied from ``time[k]`` to ``time[k+1]`` and the
    current read at ``time[k]`` under that voltage (the CSV contract and
    ``sma-casadi simulate``): its reading v/i measures the state at ``time[k]``.

    Parameters
    ----------
    params : Parameters
        The model.
    time, voltage, current : array_like
        [s], [V], [A]; NaN current = no reading. Time may be non-uniform.
    settings : EstimatorSettings, optional
    truth : dict, optional
        Known ``temperature_C`` / ``position_mm`` / ``martensite_fraction`` for errors and plots.
    model : SMAModel, optional

    Returns
    -------
    EstimationResult
    """
    time = np.asarray(time, dtype=float)
    voltage = np.asarray(voltage, dtype=float)
    current = np.asarray(current, dtype=float)
    ekf = ExtendedKalmanFilter(params, settings, model)
    recorder = _Recorder()
    for k in range(len(time)):
        if k:
            ekf.predict(voltage[k - 1], time[k] - time[k - 1])
        used = ekf.update(voltage[k], current[k])
        recorder.add(time[k], voltage[k], current[k], used, ekf)
    return recorder.result(truth)


def estimate_log(log: ExperimentLog, params: Parameters,
                 settings: EstimatorSettings | None = None) -> EstimationResult:
    """Run the EKF over an experiment log that has ``voltage_V`` (or duty) and ``current_A``.

    Measured ``temperature_C`` and ``position_mm`` columns, if present, become the
    result's :attr:`~EstimationResult.truth` (they are never given to the filter).

    Raises
    ------
    InputError
        If the log has no (non-empty) ``current_A`` column.
    """
    current = log.channels.get("current_A")
    if current is None:
        raise InputError(f"{log.path}: column current_A missing: self-sensing needs the "
                         "measured current (and voltage_V or duty)")
    if not np.isfinite(current).any():
        raise InputError(f"{log.path}, column current_A: no current values")
    truth = {c: log.channels[c] for c in ("temperature_C", "position_mm") if c in log.channels}
    return estimate_signals(params, log.time, log.voltage, current, settings, truth)


@dataclass(frozen=True)
class SensingSettings:
    """How a self-sensing controller reads the wire.

    Parameters
    ----------
    minimum_voltage : float
        The controller never applies less than this [V], so that a current always
        flows and R = v/i can be read. The plant sees it, so its heating is real
        (≈ v²/R: 1.3 mW, +0.9 °C at ambient on the ``paper`` preset at 0.5 V) and the
        filter's prediction includes it. Chosen over probe pulses: a continuous
        reading, no pulse scheduling, and a self-heating far below the 47 °C at which
        the wire starts to transform back.
    simulated_resistance_noise : float
        Noise [Ω rms] the controller adds to its own reading, for simulations where
        the harness's current is noise-free (``BenchSettings.noise`` is empty by
        default). Set it to 0 on hardware, or when the harness already adds
        ``noise["current_A"]``.
    seed : int
        Seed of that simulated noise.
    """

    minimum_voltage: float = 0.5
    simulated_resistance_noise: float = 0.15
    seed: int = 0

    def __post_init__(self):
        if not (self.minimum_voltage >= 0 and self.simulated_resistance_noise >= 0):
            raise InputError("sensing: minimum_voltage and simulated_resistance_noise must be ≥ 0")


class SelfSensingController:
    """Any controller of position and temperature, fed by the EKF instead of sensors.

    Each step reads only ``sample["voltage_V"]`` and ``sample["current_A"]`` (the
    current that flowed under that voltage), predicts the estimate over the last
    sample with the voltage the plant really saw, updates it with the reading and
    gives the wrapped controller a sample whose ``position_mm`` and
    ``temperature_C`` are the estimates. The output is raised to the sensing
    voltage and clipped to the supply.

    Parameters
    ----------
    inner : SymbolicController or Python-stepped controller
        Consumes ``[position_mm, temperature_C]`` (a cascade PID, an NMPC, …).
    model_params : Parameters
        Model of the filter.
    limits : ControllerLimits
        ``vmax`` and ``sample_time`` are used.
    estimator : EstimatorSettings, optional
    sensing : SensingSettings, optional
    name : str, optional

    Attributes
    ----------
    filter : ExtendedKalmanFilter
    inner_references : ndarray or None
        The wrapped cascade's temperature references (for the harness).
    """

    def __init__(self, inner, model_params: Parameters, limits: ControllerLimits,
                 estimator: EstimatorSettings | None = None,
                 sensing: SensingSettings | None = None, name: str | None = None):
        self.inner = inner
        self.limits = limits
        self.sensing = sensing or SensingSettings()
        self.filter = ExtendedKalmanFilter(model_params, estimator)
        self.name = name or f"{getattr(inner, 'name', 'controller')}_selfsensing"
        self.preview_length = int(getattr(inner, "preview_length", 1))
        self._inner_refs: list[float] = []
        self._recorder = _Recorder()
        self._rng = np.random.default_rng(self.sensing.seed)
        self._last_time = None
        self._memory = None

    @property
    def failures(self) -> int:
        """Failures of the wrapped controller (e.g. NMPC fallbacks)."""
        return int(getattr(self.inner, "failures", 0))

    @property
    def inner_references(self):
        """Temperature references of a wrapped symbolic cascade, else None."""
        return np.asarray(self._inner_refs) if self._inner_refs else None

    def estimated_sample(self, sample: dict) -> dict:
        """``sample`` with position and temperature replaced by the current estimates."""
        return {**sample, "position_mm": self.filter.position_mm,
                "temperature_C": self.filter.temperature}

    def estimates(self, truth: dict | None = None) -> EstimationResult:
        """Estimates of the run so far (one row per step)."""
        return self._recorder.result(truth)

    def reset(self, sample: dict, time: float = 0.0) -> None:
        """Start a run: the filter returns to its prior; nothing but v and i is read."""
        self.filter.reset()
        self._recorder = _Recorder()
        self._inner_refs = []
        self._rng = np.random.default_rng(self.sensing.seed)
        self._last_time = None
        self._read(sample)
        start = self.estimated_sample(sample)
        if isinstance(self.inner, SymbolicController):
            self._memory = self.inner.initial_memory([start["position_mm"],
                                                      start["temperature_C"]])
        else:
            self.inner.reset(start, time)

    def _read(self, sample: dict) -> bool:
        voltage = float(sample["voltage_V"])
        current = float(sample["current_A"])
        noise = self.sensing.simulated_resistance_noise
        if noise > 0 and current * voltage > 0:
            current = voltage / (voltage / current + noise * self._rng.standard_normal())
        return self.filter.update(voltage, current)

    def step(self, time: float, sample: dict, reference_preview) -> float:
        """Voltage for this sample from the estimate; see the class docstring."""
        if self._last_time is not None:
            self.filter.predict(float(sample["voltage_V"]), time - self._last_time)
            used = self._read(sample)
        else:
            used = self.filter.readings_used > 0
        self._last_time = time
        self._recorder.add(time, float(sample["voltage_V"]), float(sample["current_A"]), used,
                           self.filter)
        estimate = self.estimated_sample(sample)
        if isinstance(self.inner, SymbolicController):
            voltage, memory, inner_ref = self.inner.step_function(
                self._memory, [estimate["position_mm"], estimate["temperature_C"]],
                float(reference_preview[0]), self.inner.gain_vector)
            self._memory = np.asarray(memory).ravel()
            self._inner_refs.append(float(inner_ref))
            voltage = float(voltage)
        else:
            voltage = float(self.inner.step(time, estimate, reference_preview))
        return min(max(voltage, self.sensing.minimum_voltage), self.limits.vmax)


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None,
                  estimator: EstimatorSettings | None = None,
                  sensing: SensingSettings | None = None) -> SelfSensingController:
    """``cascade_selfsensing`` for ``sma-casadi bench``: the cascade PID fed by the EKF.

    Parameters
    ----------
    name : str
        Reported controller name.
    model_params : Parameters
        Model of the filter and of the default gains.
    limits : ControllerLimits
    gains : CascadeGains, optional
        Default: :func:`~sma_casadi.tuning_rules.default_gains` ("cascade"), the same
        as the sensor cascade's.
    estimator : EstimatorSettings, optional
    sensing : SensingSettings, optional
    """
    from .tuning_rules import default_gains

    gains = gains if gains is not None else default_gains("cascade", model_params, limits)
    return SelfSensingController(CascadePIDController(gains, limits), model_params, limits,
                                 estimator, sensing, name=name)

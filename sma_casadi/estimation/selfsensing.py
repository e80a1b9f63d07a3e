"""Closed-loop self-sensing: any position/temperature controller fed by the EKF.

Zero voltage gives no current and no reading, so the
:class:`SelfSensingController` never applies less than a small sensing voltage
(:class:`SensingSettings`, default 0.5 V, ≈ 0.9 °C of self-heating at ambient);
the plant sees that voltage and the filter's prediction includes its heating.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controllers import CascadePIDController, ControllerLimits, SymbolicController
from ..errors import InputError
from ..parameters import Parameters
from ..protocols import ControllerBase, as_stepped_controller
from .ekf import EstimatorSettings, ExtendedKalmanFilter
from .offline import EstimateRecorder, EstimationResult

__all__ = ["SensingSettings", "SelfSensingController", "bench_factory"]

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

    Raises
    ------
    InputError
        If ``minimum_voltage`` or ``simulated_resistance_noise`` is negative.
    """

    minimum_voltage: float = 0.5
    simulated_resistance_noise: float = 0.15
    seed: int = 0

    def __post_init__(self):
        if not (self.minimum_voltage >= 0 and self.simulated_resistance_noise >= 0):
            raise InputError("sensing: minimum_voltage and simulated_resistance_noise must be ≥ 0")


class SelfSensingController(ControllerBase):
    """Any controller of position and temperature, fed by the EKF instead of sensors.

    Each step reads only ``sample["voltage_V"]`` and ``sample["current_A"]`` (the
    current that flowed under that voltage), predicts the estimate over the last
    sample with the voltage the plant really saw, updates it with the reading and
    gives the wrapped controller a sample whose ``position_mm`` and
    ``temperature_C`` are the estimates. The output is raised to the sensing
    voltage and clipped to the supply.

    Parameters
    ----------
    inner : SymbolicController or SteppedController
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
        self._stepped = as_stepped_controller(inner)
        self.limits = limits
        self.sensing = sensing or SensingSettings()
        self.filter = ExtendedKalmanFilter(model_params, estimator)
        self.name = name or f"{self._stepped.name}_selfsensing"
        self.preview_length = int(self._stepped.preview_length)
        self._inner_refs: list[float] = []
        self._recorder = EstimateRecorder()
        self._rng = np.random.default_rng(self.sensing.seed)
        self._last_time = None
        self._memory = None

    @property
    def failures(self) -> int:
        """Failures of the wrapped controller (e.g. NMPC fallbacks)."""
        return int(self._stepped.failures)

    @property
    def inner_references(self):
        """Temperature references of a wrapped symbolic cascade, else None."""
        return np.asarray(self._inner_refs) if self._inner_refs else None

    def estimated_sample(self, sample: dict) -> dict:
        """``sample`` with position and temperature replaced by the current estimates.

        Parameters
        ----------
        sample : dict
            A measurement sample (see :mod:`sma_casadi.protocols`).

        Returns
        -------
        dict
            A copy of ``sample`` with the filter's ``position_mm`` and ``temperature_C``.
        """
        return {**sample, "position_mm": self.filter.position_mm,
                "temperature_C": self.filter.temperature}

    def estimates(self, truth: dict | None = None) -> EstimationResult:
        """Estimates of the run so far (one row per step).

        Parameters
        ----------
        truth : dict, optional
            Known signals (see :attr:`EstimationResult.truth`).

        Returns
        -------
        EstimationResult
            One row per step of the run so far.
        """
        return self._recorder.result(truth)

    def prepare(self, time, reference) -> None:
        """Pass the run's grid and reference on to the wrapped controller.

        Parameters
        ----------
        time : numpy.ndarray
            Sample times [s].
        reference : numpy.ndarray
            Reference at those times [mm].
        """
        self._stepped.prepare(time, reference)

    def reset(self, sample: dict, time: float = 0.0) -> None:
        """Start a run: the filter returns to its prior; nothing but v and i is read.

        Parameters
        ----------
        sample : dict
            The first sample (only ``voltage_V`` and ``current_A`` are read).
        time : float
            Start time [s].
        """
        self.filter.reset()
        self._recorder = EstimateRecorder()
        self._inner_refs = []
        self._rng = np.random.default_rng(self.sensing.seed)
        self._last_time = None
        self._read(sample)
        start = self.estimated_sample(sample)
        if isinstance(self.inner, SymbolicController):
            self._memory = self.inner.initial_memory([start["position_mm"],
                                                      start["temperature_C"]])
        else:
            self._stepped.reset(start, time)

    def _read(self, sample: dict) -> bool:
        voltage = float(sample["voltage_V"])
        current = float(sample["current_A"])
        noise = self.sensing.simulated_resistance_noise
        if noise > 0 and current * voltage > 0:
            current = voltage / (voltage / current + noise * self._rng.standard_normal())
        return self.filter.update(voltage, current)

    def step(self, time: float, sample: dict, reference_preview) -> float:
        """Voltage for this sample from the estimate; see the class docstring.

        Parameters
        ----------
        time : float
            Sample time [s].
        sample : dict
            This sample (only ``voltage_V`` and ``current_A`` are read).
        reference_preview : array_like
            Reference [mm], passed on to the wrapped controller.

        Returns
        -------
        float
            Voltage [V], at least the sensing voltage and at most ``vmax``.
        """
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
            voltage = float(self._stepped.step(time, estimate, reference_preview))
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

    Returns
    -------
    SelfSensingController
        A :class:`CascadePIDController` behind the filter.
    """
    from ..tuning_rules import default_gains

    gains = gains if gains is not None else default_gains("cascade", model_params, limits)
    return SelfSensingController(CascadePIDController(gains, limits), model_params, limits,
                                 estimator, sensing, name=name)

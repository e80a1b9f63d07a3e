"""A wire whose hysteresis has return-point memory: the model's heat balance, Preisach ξ.

The project's Duhem hysteresis (:mod:`sma_casadi.hysteresis`) has no return-point
memory: inside the band, heating moves ξ with the slope g+(T)(ξ − ξ_C)/D and cooling
with g−(T)(ξ_H − ξ)/D, so a small temperature oscillation walks ξ through the band
(docs/nmpc.md, "Why the cascade is so good at slow sines") — a controller that dithers
can set any position at a mid-band temperature. NiTi wires show (approximate)
return-point memory instead: a minor loop closes, and a dither does not walk the wire.
This plant keeps everything of the model but the hysteresis, which it replaces by a
discrete **Preisach** operator, so that results can be checked on a plant whose
hysteresis is structurally different from the controllers' model.

* ``hysterons`` relay operators, each with a heating threshold α_i and a cooling one
  β_i ≤ α_i: a hysteron turns austenite when T ≥ α_i + s and martensite again when
  T ≤ β_i + s (s the bias load's Clausius–Clapeyron shift,
  :meth:`~sma_casadi.model.SMAModel.stress_shift`, 0 without one); ξ is the fraction
  of martensite hysterons.
* α_i = μ+ + σ+ z_i, β_i = μ− + σ− w_i with (z_i, w_i) standard normal quantiles of a
  two-dimensional Halton set and correlation ``correlation`` ρ (a Gaussian copula,
  w = ρ z + √(1 − ρ²) z′). The marginals make the **major curves the model's**:
  from cold, heating follows ξ_H(T) = 1 − Φ((T − μ+)/σ+); from hot, cooling follows
  ξ_C(T) = 1 − Φ((T − μ−)/σ−), to within one hysteron (1/``hysterons`` of the
  stroke). Inside the band the two differ: reversals leave closed minor loops
  (the Preisach wiping-out and congruency properties). ρ = 0: minor branches are
  scaled copies of the major ones; ρ → 1: flat (play-operator) minor loops, ξ
  constant until T reaches the other major curve.
* The heat balance, resistance, position (with thermal expansion) and current are
  the model's (:meth:`~sma_casadi.model.SMAModel.rate`,
  :meth:`~sma_casadi.model.SMAModel.output_expr`), T integrated with RK4 with ξ held
  over the sample (ξ enters Ṫ only through the resistance), the hysterons updated
  after every substep.

A hysteron pair drawn with α_i < β_i (the two normals overlap there; for the presets
fewer than 1e-6 of them) is ordered so that α_i ≥ β_i.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from ..limits import check_sample_time
from ..model import ModelSettings, SMAModel
from ..parameters import Parameters
from ..stepsize import step_count
from .simulated import measurement, plant_model

__all__ = ["PreisachPlant", "preisach_plant", "hysteron_thresholds"]

def _halton(n: int, base: int) -> np.ndarray:
    """The first ``n`` points (from index 1) of the van der Corput sequence in ``base``."""
    out = np.zeros(n)
    for i in range(n):
        f, k, value = 1.0, i + 1, 0.0
        while k:
            f /= base
            value += f * (k % base)
            k //= base
        out[i] = value
    return out


def hysteron_thresholds(params: Parameters, hysterons: int = 4096,
                        correlation: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Heating and cooling thresholds (α_i, β_i) of the Preisach hysterons [°C].

    Parameters
    ----------
    params : Parameters
        μ±, σ± of the major curves.
    hysterons : int
        Number of hysterons (the resolution of ξ is 1/hysterons).
    correlation : float
        ρ in [0, 1): correlation of α and β (module docstring).

    Returns
    -------
    (ndarray, ndarray)
        α and β, each of length ``hysterons``, α ≥ β.

    Raises
    ------
    ValueError
        ``hysterons`` below 2 or ``correlation`` outside [0, 1).

    Examples
    --------
    >>> from sma_casadi.parameters import preset
    >>> a, b = hysteron_thresholds(preset("paper"), 1000)
    >>> bool(abs(np.median(a) - preset("paper").mu_plus) < 0.1), bool(np.all(a >= b))
    (True, True)
    """
    if int(hysterons) < 2:
        raise ValueError(f"hysterons must be at least 2, got {hysterons}")
    if not 0.0 <= correlation < 1.0:
        raise ValueError(f"correlation must lie in [0, 1), got {correlation}")
    from statistics import NormalDist

    quantile = np.vectorize(NormalDist().inv_cdf)
    z = quantile(_halton(int(hysterons), 2))
    other = quantile(_halton(int(hysterons), 3))
    w = correlation * z + math.sqrt(1.0 - correlation**2) * other
    alpha = params.mu_plus + params.sigma_plus * z
    beta = params.mu_minus + params.sigma_minus * w
    return np.maximum(alpha, beta), np.minimum(alpha, beta)


@functools.lru_cache(maxsize=8)
def _temperature_steps(settings: ModelSettings | None, sample_time: float, substeps: int):
    """The temperatures after each RK4 substep of one sample with ξ held over the sample
    (it enters Ṫ only through the resistance), and the load's shift at each."""
    model = plant_model(settings)
    x = ca.SX.sym("x", model.n_states)
    v = ca.SX.sym("v")
    theta = ca.SX.sym("theta", model.n_parameters)
    h = sample_time / substeps
    p = SMAModel.unpack(theta)

    def temperature_rate(t):
        # Ṫ does not depend on the switch
        return model.rate(ca.vertcat(t, x[1]), v, theta, heating_weight=0.0)[0]

    temperatures, shifts, t = [], [], x[0]
    for _ in range(substeps):
        k1 = temperature_rate(t)
        k2 = temperature_rate(t + h / 2 * k1)
        k3 = temperature_rate(t + h / 2 * k2)
        k4 = temperature_rate(t + h * k3)
        t = t + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        temperatures.append(t)
        shifts.append(SMAModel.stress_shift(ca.vertcat(t, x[1]), p)[0])
    return ca.Function("preisach_temperatures", [x, v, theta],
                       [ca.vertcat(*temperatures), ca.vertcat(*shifts)])


class PreisachPlant:
    """The model's wire with a Preisach hysteresis: return-point memory (module docstring).

    Parameters
    ----------
    params : Parameters
        The plant's parameters (μ±, σ± set the major curves).
    sample_time : float
        [s]
    hysterons : int
        Number of hysterons (default 4096: ξ in steps of 1/4096).
    correlation : float
        ρ of the thresholds, in [0, 1) (default 0).
    substeps : int, optional
        RK4 substeps per sample; default ``ceil(sample_time / model_settings.max_step)``,
        as :class:`~sma_casadi.plants.ModelPlant`.
    model_settings : ModelSettings, optional
        Numerical settings of the model (its step; the switch is not used).
    initial_temperature : float, optional
        T at reset [°C], the wire heated to it from cold (the hysterons with
        α_i + s ≤ T austenite); default ambient, fully martensitic.

    Attributes
    ----------
    state : ndarray
        The true (T, ξ) now.
    austenite : ndarray of bool
        Which hysterons are austenite.
    """

    def __init__(self, params: Parameters, sample_time: float, hysterons: int = 4096,
                 correlation: float = 0.0, substeps: int | None = None,
                 model_settings: ModelSettings | None = None,
                 initial_temperature: float | None = None):
        self.params = params
        self.sample_time = check_sample_time(sample_time, "PreisachPlant")
        self._theta = np.asarray(params.to_vector(), dtype=float)
        self.alpha, self.beta = hysteron_thresholds(params, hysterons, correlation)
        settings = model_settings or ModelSettings()
        self._steps = _temperature_steps(
            model_settings, self.sample_time,
            substeps or step_count(self.sample_time, settings.max_step))
        self._outputs = plant_model(model_settings).outputs
        self._t0 = (params.ambient_temperature if initial_temperature is None
                    else float(initial_temperature))
        self.reset()

    def _update(self, temperature: float, shift: float) -> None:
        self.austenite |= self.alpha + shift <= temperature
        self.austenite &= ~(self.beta + shift >= temperature)

    def _fraction(self) -> float:
        return 1.0 - float(np.count_nonzero(self.austenite)) / self.austenite.size

    def _measure(self, voltage: float) -> dict:
        return measurement(self._outputs, self.state, voltage, self._theta)

    def reset(self) -> dict:
        """Return to the initial state (heated from cold to the initial temperature).

        Returns
        -------
        dict of str to float
            The first measurement (no current flows yet).
        """
        self.austenite = np.zeros(self.alpha.size, dtype=bool)
        self.state = np.array([self._t0, 1.0])
        # the shift depends on ξ: a few passes settle the hysterons at T0
        p = SMAModel.unpack(self._theta)
        for _ in range(3):
            shift = float(SMAModel.stress_shift(self.state, p)[0])
            self.austenite |= self.alpha + shift <= self._t0
            self.state[1] = self._fraction()
        return self._measure(0.0)

    def step(self, voltage_V: float) -> dict:
        """Hold a voltage for one sample (zero-order hold).

        Parameters
        ----------
        voltage_V : float
            [V]

        Returns
        -------
        dict of str to float
            The measurement at the end of the sample.
        """
        v = float(voltage_V)
        temperatures, shifts = self._steps(self.state, v, self._theta)
        for temperature, shift in zip(np.asarray(temperatures).ravel(),
                                      np.asarray(shifts).ravel(), strict=True):
            self._update(temperature, shift)
        self.state = np.array([float(temperature), self._fraction()])
        return self._measure(v)


def preisach_plant(params: Parameters, **options):
    """A picklable factory ``make(sample_time) -> PreisachPlant(params, sample_time, **options)``.

    Parameters
    ----------
    params : Parameters
    **options
        Keyword arguments of :class:`PreisachPlant` (``hysterons``, ``correlation``,
        ``substeps``, ``model_settings``, ``initial_temperature``).

    Returns
    -------
    callable
        The factory (a :func:`functools.partial`), e.g. for ``sma-casadi bench --plant``
        from a two-line file (docs/plants.md).
    """
    return functools.partial(PreisachPlant, params, **options)

"""Settings of a fit, and the default search bounds of every canonical parameter."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from sma_casadi.model import ModelSettings
from sma_casadi.parameters import Parameters

__all__ = ["FitSettings", "default_bounds", "OFFSET_CHANNELS"]

#: Default upper bounds of the optional real-wire terms (lower bound 0): α ≤ 1e-4 /K
#: (NiTi ≈ 1e-5), dT/dσ ≤ 1e-6 K/Pa (NiTi ≈ 1.5e-7), load ≤ 200 N, spring ≤ 1e5 N/m.
WIRE_TERM_BOUNDS = {"thermal_expansion": 1e-4, "clausius_clapeyron": 1e-6, "bias_force": 200.0,
                    "bias_spring_rate": 1e5}

#: Channels that may carry a per-experiment additive offset (nuisance parameter).
OFFSET_CHANNELS = ("position_mm", "temperature_C", "resistance_ohm", "current_A")


@dataclass(frozen=True)
class FitSettings:
    """Numerical settings of :func:`identification.fit`.

    Parameters
    ----------
    channels : list of str, optional
        Measured channels to fit (CSV column names). Default: every measurement
        channel present in at least one log.
    sigma : dict of str to float
        Noise standard deviation per channel (CSV units). Channels not listed
        have their noise estimated from the residuals (and re-weighted).
    offsets : list of str
        Channels (typically ``position_mm``) that get one additive offset per
        experiment, estimated as a nuisance parameter and reported per log.
    bounds : dict of str to (float, float)
        Bounds of estimated parameters (canonical SI units); the others use
        :func:`default_bounds`. A start outside its bounds is an error.
    initial_temperature : str
        ``"first"`` (default): each experiment starts at its given initial
        temperature (``initial_temperatures``, or the log's ``# initial_temperature_C:``
        comment), else its first measured temperature, else the ambient; ξ0 on the
        major heating curve (shifted by the bias load; 1 − h+(T0) without one).
        ``"estimate"``: every log without a given T0 gets a nuisance unknown T0
        (started at that value, within ``initial_temperature_bounds``), fitted with the
        rest and part of the covariance. ``"shared"``: one T0 shared by those logs.
    initial_temperatures : dict of str to float
        Given T0 [°C] per log (keyed by the log's name, its file stem); a given T0
        is never estimated. Overrides the log's comment.
    initial_temperature_bounds : (float, float), optional
        Bounds of an estimated T0 [°C]; default ``[ambient − 5, ambient + 60]``.
    starts : int
        Number of starts. The first is the given parameter set, the others are
        drawn inside the bounds with ``seed`` (see :mod:`identification.multistart`).
    seed : int
        Seed of the multi-start generator (deterministic).
    threads : int, optional
        Threads integrating the logs that share a sampling grid (CasADi ``map`` with
        ``"thread"`` parallelization); default the number of cores; 1 integrates
        one log after the other. Same results either way.
    jobs : int
        Worker processes for the starts (:mod:`identification.parallel_starts`, on
        :func:`sma_casadi.parallel.make_executor`); 1 (default) runs them inline.
        Same results either way.
    max_iterations : int
        Levenberg–Marquardt iterations per start and per noise re-weighting round.
    ftol : float
        Stop when an accepted step lowers the cost by less than ``ftol`` times the cost.
    xtol : float
        Stop when the scaled step is shorter than ``xtol`` (parameters are scaled to ≈ 1).
    gtol : float
        Stop when the projected, scaled gradient's largest entry is below ``gtol``.
    sigma_rounds : int
        Maximum number of noise re-estimation rounds (each refits from the last optimum).
    model : ModelSettings, optional
        Numerical settings of the model that is fitted (switch width ε, largest
        RK4 step, band projection); default ``ModelSettings()``. The effective
        settings are :meth:`model_settings`.
    max_step : float, optional
        Largest RK4 step [s]; when given (and non-zero) it overrides
        ``model.max_step``. When neither is given, the step is chosen from the data
        and the wire (:func:`identification.stepchoice.auto_max_step`: the shortest
        of the sample time, τ/20 with τ the thermal time constant, and the
        stability bound of :mod:`sma_casadi.stepsize` at the logs' largest voltage).
    switch_smoothing : float, optional
        Duhem switch width ε [°C/s]; when given (and non-zero) it overrides
        ``model.switch_smoothing``. Same results as passing it in ``model``.
    multiple_shooting : float, optional
        Segment length [s]; when given, the fit uses multiple shooting (shooting
        nodes every ``multiple_shooting`` seconds, continuity enforced by Ipopt
        with the Gauss–Newton Hessian JᵀJ). Default: single shooting with the
        package's own bounded Levenberg–Marquardt.
    jit : bool or None
        Compile the RK4 step and its sensitivities to C (needs a C compiler; a
        one-off build per estimated-parameter set, kept in the disk cache, measured
        in docs/identification.md, "Benchmarks"); ``None`` means "if a compiler is
        found". Results are identical, only faster.
    start_tolerance : float
        A start "reached the best cost" when its cost is within
        ``start_tolerance · max(1, best)`` of the best.
    correlation_threshold : float
        |correlation| above which two parameters are reported as indistinguishable.
    condition_threshold : float
        Condition number of the normalised Fisher information above which the
        fit warns that JᵀJ is near-singular and names the weakest direction.
    verbose : bool
        Print progress (iterations, starts) to stderr.
    progress : callable, optional
        Called as ``progress(message)`` instead of printing, when given.
    """

    channels: list[str] | None = None
    sigma: dict[str, float] = field(default_factory=dict)
    offsets: list[str] = field(default_factory=list)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    initial_temperature: str = "first"
    initial_temperatures: dict[str, float] = field(default_factory=dict)
    initial_temperature_bounds: tuple[float, float] | None = None
    starts: int = 1
    seed: int = 0
    jobs: int = 1
    threads: int | None = None
    max_iterations: int = 100
    ftol: float = 1e-10
    xtol: float = 1e-9
    gtol: float = 1e-9
    sigma_rounds: int = 4
    model: ModelSettings | None = None
    max_step: float | None = None
    switch_smoothing: float | None = None
    multiple_shooting: float | None = None
    jit: bool | None = None
    start_tolerance: float = 1e-4
    correlation_threshold: float = 0.99
    condition_threshold: float = 1e8
    verbose: bool = False
    progress: Callable[[str], None] | None = None

    def model_settings(self) -> ModelSettings:
        """The model's numerical settings: ``model`` with the ``max_step`` and
        ``switch_smoothing`` overrides applied.

        Returns
        -------
        ModelSettings
        """
        model = self.model or ModelSettings()
        return replace(model, switch_smoothing=self.switch_smoothing or model.switch_smoothing,
                       max_step=self.max_step or model.max_step)

    @property
    def automatic_step(self) -> bool:
        """True when neither ``max_step`` nor ``model`` is given: the step follows the data."""
        return not self.max_step and self.model is None

    def report(self, message: str) -> None:
        """Send a progress message to ``progress`` or stderr (if ``verbose``).

        Parameters
        ----------
        message : str
            One line of progress.
        """
        if self.progress is not None:
            self.progress(message)
        elif self.verbose:
            import sys

            print(message, file=sys.stderr, flush=True)


def default_bounds(name: str, start: float) -> tuple[float, float]:
    """Default search interval of a canonical parameter around its start value.

    Positive physical constants may move by a factor 10 either way, the
    transformation temperatures μ± by ±40 °C, σ± within [0.2, max(30, 3 σ)] °C,
    the ambient by ±30 °C, h1 within ±5 and h2 within ±0.05, the real-wire
    terms within [0, :data:`WIRE_TERM_BOUNDS`] (always including the start).

    Parameters
    ----------
    name : str
        Canonical parameter name.
    start : float
        Start value (canonical units).

    Returns
    -------
    (float, float)

    Raises
    ------
    KeyError
        If ``name`` is not a canonical parameter name.
    """
    if name not in Parameters.names():
        raise KeyError(name)
    if name in ("mu_plus", "mu_minus"):
        return start - 40.0, start + 40.0
    if name == "ambient_temperature":
        return start - 30.0, start + 30.0
    if name in WIRE_TERM_BOUNDS:   # the optional real-wire terms: ≥ 0, start 0 = off
        return 0.0, max(WIRE_TERM_BOUNDS[name], 10.0 * start)
    if name in ("sigma_plus", "sigma_minus"):
        return min(0.2, start / 2), max(30.0, 3.0 * start)
    if name == "h1":
        width = max(5.0, 10.0 * abs(start))
        return -width, width
    if name == "h2":
        width = max(0.05, 10.0 * abs(start))
        return -width, width
    if start > 0:
        return start / 10.0, start * 10.0
    width = max(1.0, 10.0 * abs(start))
    return start - width, start + width


def typical_scale(start: float, bounds: tuple[float, float]) -> float:
    """Scale that maps a parameter to ≈ 1: ``|start|``, else the bounds' magnitude, else 1.

    Parameters
    ----------
    start : float
        Start value (canonical units).
    bounds : (float, float)
        Its search interval.

    Returns
    -------
    float
        Positive scale (value = scale · z).
    """
    if start != 0 and math.isfinite(start):
        return abs(start)
    finite = [abs(b) for b in bounds if math.isfinite(b) and b != 0]
    return max(finite) if finite else 1.0

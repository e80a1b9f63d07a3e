"""Offline estimation: the EKF run over logged voltage and current, and its result.

Rows with (near) zero voltage or a missing current are prediction-only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..data import ExperimentLog, write_csv
from ..errors import InputError
from ..frames import DataFrameMixin
from ..model import SMAModel
from ..parameters import Parameters
from .ekf import EstimatorSettings, ExtendedKalmanFilter

__all__ = ["EstimationResult", "EstimateRecorder", "estimate_signals", "estimate_log",
           "ESTIMATE_COLUMNS", "RESISTANCE_TOLERANCE", "resistance_warning",
           "opposite_sign_samples"]

#: A median reading v/i more than this factor outside the model's resistance range
#: is implausible (a current logged in mA reads 1000× too high; the wrong wire).
RESISTANCE_TOLERANCE = 2.0

#: Columns of an estimate CSV (``sma-casadi estimate --out``).
ESTIMATE_COLUMNS = ("time_s", "voltage_V", "current_A", "resistance_ohm", "temperature_C",
                    "temperature_std_C", "martensite_fraction", "martensite_fraction_std",
                    "position_mm", "position_std_mm")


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
        """Signals under :data:`ESTIMATE_COLUMNS`.

        Returns
        -------
        dict of str to ndarray
            Column name → signal, in :data:`ESTIMATE_COLUMNS` order.
        """
        values = (self.time, self.voltage, self.current, self.resistance, self.temperature,
                  self.temperature_std, self.martensite_fraction, self.martensite_fraction_std,
                  self.position, self.position_std)
        return dict(zip(ESTIMATE_COLUMNS, values, strict=True))

    def to_csv(self, path):
        """Write the estimates (atomically); returns the path.

        Parameters
        ----------
        path : str or Path
            Destination CSV (columns :data:`ESTIMATE_COLUMNS`).

        Returns
        -------
        Path
            The file written.
        """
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

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there (drawn off-screen, pyplot untouched).
        title : str, optional
            Figure title.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from ..graphics import REFERENCE_STYLE, finish_figure, new_figure

        fig, axes = new_figure(4, 1, for_file=path is not None, sharex=True, figsize=(8, 8.2))
        panels = [("temperature_C", "temperature [°C]"),
                  ("martensite_fraction", "martensite fraction"), ("position_mm", "position [mm]")]
        for ax, (channel, label) in zip(axes, panels, strict=False):
            mean_name, std_name = self._ESTIMATES[channel]
            mean, std = getattr(self, mean_name), getattr(self, std_name)
            ax.fill_between(self.time, mean - 2 * std, mean + 2 * std, alpha=0.25,
                            label="estimate ±2σ")
            ax.plot(self.time, mean, label="estimate")
            if channel in self.truth:
                ax.plot(self.time, self.truth[channel], label="measured / true",
                        **REFERENCE_STYLE)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        axes[3].step(self.time, self.voltage, where="post")
        axes[3].set_ylabel("voltage [V]")
        axes[3].set_xlabel("time [s]")
        axes[3].grid(True, alpha=0.3)
        return finish_figure(fig, path, title)


class EstimateRecorder:
    """Collects per-sample estimates of a filter into an :class:`EstimationResult`.

    Attributes
    ----------
    rows : list of tuple
        One row of :data:`ESTIMATE_COLUMNS` per :meth:`add`.
    """

    def __init__(self):
        self.rows = []

    def add(self, time, voltage, current, used, ekf: ExtendedKalmanFilter):
        """Record the filter's estimate at one sample.

        Parameters
        ----------
        time : float
            [s].
        voltage, current : float
            Voltage applied from ``time`` [V] and the current read [A].
        used : bool
            Whether the reading v/i was incorporated (else its resistance is NaN).
        ekf : ExtendedKalmanFilter
            The filter, after that sample's update.
        """
        std = ekf.std
        resistance = voltage / current if used else math.nan
        self.rows.append((time, voltage, current, resistance, ekf.temperature,
                          std["temperature_C"], ekf.martensite_fraction,
                          std["martensite_fraction"], ekf.position_mm, std["position_mm"]))

    def result(self, truth=None) -> EstimationResult:
        """The rows so far as an :class:`EstimationResult`.

        Parameters
        ----------
        truth : dict, optional
            Known signals (see :attr:`EstimationResult.truth`).

        Returns
        -------
        EstimationResult
            One row per recorded step.
        """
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
    recorder = EstimateRecorder()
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

    Parameters
    ----------
    log : ExperimentLog
        The log (see :func:`sma_casadi.data.read_log`).
    params : Parameters
        The model.
    settings : EstimatorSettings, optional

    Returns
    -------
    EstimationResult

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


def resistance_warning(params: Parameters, resistance) -> str | None:
    """Whether the readings v/i the filter used can come from the model's wire.

    Parameters
    ----------
    params : Parameters
        The model (its resistance range over ξ ∈ [0, 1],
        :func:`~sma_casadi.wire.resistance_range`).
    resistance : array_like
        The readings [Ω], NaN where none was used (:attr:`EstimationResult.resistance`).

    Returns
    -------
    str or None
        One line when the median reading lies more than :data:`RESISTANCE_TOLERANCE`
        times outside the range (the estimates then mean little); None otherwise.
    """
    from ..wire import resistance_range

    readings = np.asarray(resistance, dtype=float)
    readings = readings[np.isfinite(readings)]
    if len(readings) == 0:
        return None
    low, high = resistance_range(params)
    median = float(np.median(readings))
    if low / RESISTANCE_TOLERANCE <= median <= high * RESISTANCE_TOLERANCE:
        return None
    factor, side = (median / high, "above") if median > high else (low / median, "below")
    return (f"the readings v/i have median {median:.4g} Ω, {factor:.3g}× {side} the model's "
            f"{low:.4g}..{high:.4g} Ω: check current_A's unit (A, not mA) and the wire "
            "(--preset/--params); the estimates below assume the model")


def opposite_sign_samples(voltage, current, min_voltage: float) -> np.ndarray:
    """Samples whose current has the opposite sign of a voltage large enough to read.

    The filter skips them (a reading v/i must be positive): a reversed current probe
    or sign convention makes every reading unusable.

    Parameters
    ----------
    voltage, current : array_like
        [V], [A].
    min_voltage : float
        Readings below this |v| are not taken anyway [V]
        (:attr:`EstimatorSettings.min_reading_voltage`).

    Returns
    -------
    ndarray of bool
    """
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    with np.errstate(invalid="ignore"):
        return (np.abs(v) >= min_voltage) & (v * i < 0)

"""Validation: prediction error of a fitted parameter set on held-out logs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sma_casadi.data import load_logs
from sma_casadi.hysteresis import austenite_curve
from sma_casadi.model import SMAModel
from sma_casadi.simulator import simulate

from .inputs import FitInputError, unique_names

__all__ = ["ValidationResult", "validate", "initial_state"]


def initial_state(params, log) -> tuple[float, float]:
    """Initial state the fit assumes for a log (see :mod:`identification.problem`).

    T0 is the first measured ``temperature_C`` sample, else the ambient; ξ0 lies
    on the major heating curve, ``1 − h+(T0)`` (1 for a cold wire).

    Parameters
    ----------
    params : Parameters
        The parameter set (ambient temperature and heating curve).
    log : ExperimentLog
        The log (its first ``temperature_C`` sample, if any).

    Returns
    -------
    (float, float)
    """
    temp = log.channels.get("temperature_C")
    t0 = params.ambient_temperature
    if temp is not None and np.isfinite(temp).any():
        t0 = float(temp[np.flatnonzero(np.isfinite(temp))[0]])
    return t0, 1.0 - float(austenite_curve(t0, params.mu_plus, params.sigma_plus))


@dataclass
class ValidationResult:
    """Prediction RMSE per held-out log and channel.

    Attributes
    ----------
    rmse : dict
        ``{log name: {channel: rmse}}`` (CSV units).
    offsets : dict
        ``{log name: {channel: offset}}`` aligned on the held-out log for the
        channels fitted with ``offsets`` (a sensor zero is not a prediction).
    predictions : list of dict
        Signals for plotting (same layout as :meth:`FitResult.predictions`).
    channels : list of str
        Channels validated (fitted channels present in some held-out log).
    """

    rmse: dict
    offsets: dict = field(default_factory=dict)
    predictions: list = field(default_factory=list)
    channels: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready ``{log: {channel: {"rmse": ..., "offset": ...}}}``."""
        out = {}
        for name, chans in self.rmse.items():
            out[name] = {}
            for c, v in chans.items():
                entry = {"rmse": float(v) if math.isfinite(v) else None}
                if c in self.offsets.get(name, {}):
                    entry["offset"] = self.offsets[name][c]
                out[name][c] = entry
        return out

    def summary(self) -> str:
        """One line per held-out log."""
        return "\n".join(f"validation {name}: " + ", ".join(f"{c} rmse {v:.4g}"
                                                            for c, v in chans.items())
                         for name, chans in self.rmse.items())

    def plot(self, path=None):
        """Measured vs predicted per channel and held-out log, with residuals.

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there (atomically).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plots import plot_measured_vs_model

        return plot_measured_vs_model(self.predictions, self.channels, path,
                                      title="validation on held-out logs")


def validate(result, logs, supply: float | None = None) -> ValidationResult:
    """Simulate held-out logs with the fitted parameters and report the RMSE per channel.

    Parameters
    ----------
    result : FitResult
        A fit (its parameters, channels and model settings are used).
    logs : iterable of str, Path or ExperimentLog
        Logs that were not fitted.
    supply : float, optional
        PWM supply [V] for logs with ``duty``.

    Returns
    -------
    ValidationResult
    """
    problem = result.problem
    params = result.parameters
    model = SMAModel(problem.model_settings)
    rmse, offsets, predictions = {}, {}, []
    channels = []
    logs = load_logs(logs, supply)
    for log, name in zip(logs, unique_names(log.name for log in logs), strict=True):
        sim = simulate(params, log.time, log.voltage, x0=initial_state(params, log), model=model)
        model_signals = {"temperature_C": sim.temperature, "resistance_ohm": sim.resistance,
                         "position_mm": sim.position, "current_A": sim.current}
        rmse[name], measured, fitted, idxs = {}, {}, {}, {}
        for c in problem.channels:
            values = log.channels.get(c)
            if values is None or not np.isfinite(values).any():
                continue
            idx = np.flatnonzero(np.isfinite(values))
            y = model_signals[c].copy()
            if c in problem.settings.offsets:
                off = float(np.mean(values[idx] - y[idx]))
                offsets.setdefault(name, {})[c] = off
                y = y + off
            rmse[name][c] = float(np.sqrt(np.mean((values[idx] - y[idx]) ** 2)))
            measured[c], fitted[c], idxs[c] = (log.time[idx], values[idx]), y, idx
            if c not in channels:
                channels.append(c)
        if not rmse[name]:
            raise FitInputError(f"{log.path}: none of the fitted channels "
                                f"({', '.join(problem.channels)}) is measured")
        predictions.append({"name": name, "time": log.time, "measured": measured,
                            "fitted": fitted, "idx": idxs,
                            "states": {"temperature_C": sim.temperature,
                                       "martensite_fraction": sim.martensite_fraction}})
    channels = [c for c in problem.channels if c in channels]
    return ValidationResult(rmse=rmse, offsets=offsets, predictions=predictions,
                            channels=channels)

"""Validation: prediction error of a fitted parameter set on held-out logs.

A channel fitted with a per-log offset (a sensor zero) needs an offset on the
held-out log too. By default (``offsets="baseline"``) it comes from the held-out
log's own baseline, its samples before the input first changes: the mean of
measured − predicted there. That uses no sample the prediction is judged on after
the input moves, unlike the least-squares offset over the whole log
(``offsets="fit"``), which is optimistic. A log without a baseline sample of the
channel falls back to the least-squares offset, and the result says so
(``offset_source``).

The initial temperature of a held-out log: a given one (``initial_temperatures``,
keyed by log name), else its ``# initial_temperature_C:`` comment, else the fit's
T0 of a fitted log of the same name, else its first measured temperature, else the
ambient.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sma_casadi.data import finite_or_none, load_logs
from sma_casadi.model import SMAModel
from sma_casadi.simulator import simulate

from .initial_state import baseline_length, log_initial_temperature
from .inputs import FitInputError, unique_names

#: Ways of aligning a held-out log's offset channels.
OFFSET_METHODS = ("baseline", "fit")

__all__ = ["ValidationResult", "validate", "initial_state"]


def initial_state(params, log, t0: float | None = None) -> tuple[float, float]:
    """Initial state the fit assumes for a log (see :mod:`identification.problem`).

    T0 is ``t0`` when given, else the log's ``# initial_temperature_C:`` comment,
    else its first measured ``temperature_C`` sample, else the ambient; ξ0 lies
    on the major heating curve under the bias load
    (:meth:`~sma_casadi.model.SMAModel.heating_curve_state`; ``1 − h+(T0)`` without
    a Clausius–Clapeyron slope, 1 for a cold wire).

    Parameters
    ----------
    params : Parameters
        The parameter set (ambient temperature and heating curve).
    log : ExperimentLog
        The log (its comment or first ``temperature_C`` sample, if any).
    t0 : float, optional
        A given initial temperature [°C].

    Returns
    -------
    (float, float)
    """
    if t0 is None:
        t0 = log_initial_temperature(log)      # also a hand-built log's meta comment
    if t0 is None:
        start = log.start_temperature()
        t0 = params.ambient_temperature if start is None else start[0]
    return t0, SMAModel().heating_curve_state(params, t0)[1]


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
    offset_source : dict
        ``{log name: {channel: "baseline" | "fit"}}``: how each offset was taken.
    initial_temperatures : dict
        ``{log name: T0 [°C]}`` used for each held-out log.
    """

    rmse: dict
    offsets: dict = field(default_factory=dict)
    predictions: list = field(default_factory=list)
    channels: list = field(default_factory=list)
    offset_source: dict = field(default_factory=dict)
    initial_temperatures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready ``{log: {channel: {"rmse", "offset", "offset_source"}}}``.

        Returns
        -------
        dict
            ``offset`` and ``offset_source`` only for the channels that have an offset;
            a non-finite RMSE as ``None``.
        """
        out = {}
        for name, chans in self.rmse.items():
            out[name] = {}
            for c, v in chans.items():
                entry = {"rmse": finite_or_none(v)}
                if c in self.offsets.get(name, {}):
                    entry["offset"] = self.offsets[name][c]
                    entry["offset_source"] = self.offset_source[name][c]
                out[name][c] = entry
        return out

    def summary(self) -> str:
        """One line per held-out log (with how its offsets were taken).

        Returns
        -------
        str
            The lines joined by newlines.
        """
        lines = []
        for name, chans in self.rmse.items():
            parts = []
            for c, v in chans.items():
                text = f"{c} rmse {v:.4g}"
                if c in self.offsets.get(name, {}):
                    text += (f" (offset {self.offsets[name][c]:+.4g} from the "
                             f"{_SOURCE_TEXT[self.offset_source[name][c]]})")
                parts.append(text)
            lines.append(f"validation {name}: " + ", ".join(parts))
        return "\n".join(lines)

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


_SOURCE_TEXT = {"baseline": "log's baseline before the input changes",
                "fit": "least-squares fit over the whole log",
                "fit (no baseline)": "least-squares fit: no baseline sample before the input "
                                     "changes"}


def _offset(values, y, idx, n_base: int, method: str):
    """(offset, source) aligning model ``y`` on measured ``values`` at ``idx``."""
    if method == "baseline":
        base = idx < n_base
        if base.any():
            return float(np.mean(values[idx][base] - y[idx][base])), "baseline"
        return float(np.mean(values[idx] - y[idx])), "fit (no baseline)"
    return float(np.mean(values[idx] - y[idx])), "fit"


def validate(result, logs, supply: float | None = None, offsets: str = "baseline",
             initial_temperatures: dict | None = None) -> ValidationResult:
    """Simulate held-out logs with the fitted parameters and report the RMSE per channel.

    Parameters
    ----------
    result : FitResult
        A fit (its parameters, channels and model settings are used).
    logs : iterable of str, Path or ExperimentLog
        Logs that were not fitted.
    supply : float, optional
        PWM supply [V] for logs with ``duty``.
    offsets : str
        ``"baseline"`` (default) or ``"fit"``: how offset channels are aligned
        (module docstring).
    initial_temperatures : dict of str to float, optional
        Given T0 [°C] per held-out log name.

    Returns
    -------
    ValidationResult

    Raises
    ------
    FitInputError
        Unknown ``offsets`` method, a log measuring no fitted channel.
    """
    if offsets not in OFFSET_METHODS:
        raise FitInputError(f"--validate-offsets: expected one of {', '.join(OFFSET_METHODS)}, "
                            f"got {offsets!r}")
    given = dict(initial_temperatures or {})
    fitted_t0 = {e.name: t0 for e, (t0, source) in zip(
        result.problem.experiments, result.problem.initial_temperature_report(result.u),
        strict=True) if source == "estimated"}
    problem = result.problem
    params = result.parameters
    model = SMAModel(problem.model_settings)
    rmse, aligned, sources, used_t0, predictions = {}, {}, {}, {}, []
    channels = []
    logs = load_logs(logs, supply)
    names = unique_names(log.name for log in logs)
    unknown = [n for n in given if n not in names]
    if unknown:
        raise FitInputError(f"--initial-temperature: no held-out log named {', '.join(unknown)}")
    for log, name in zip(logs, names, strict=True):
        t0 = given.get(name)
        if t0 is None and log_initial_temperature(log) is None:
            t0 = fitted_t0.get(name)
        x0 = initial_state(params, log, t0)
        used_t0[name] = float(x0[0])
        n_base = baseline_length(log.voltage)
        sim = simulate(params, log.time, log.voltage, x0=x0, model=model)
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
                off, source = _offset(values, y, idx, n_base, offsets)
                aligned.setdefault(name, {})[c] = off
                sources.setdefault(name, {})[c] = source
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
    return ValidationResult(rmse=rmse, offsets=aligned, predictions=predictions,
                            channels=channels, offset_source=sources,
                            initial_temperatures=used_t0)

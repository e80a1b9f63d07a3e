"""The fit's inputs checked and prepared: names, fitted channels, one record per log.

Every problem with the user's input is a :class:`FitInputError` (an
:class:`~sma_casadi.errors.InputError`) with a one-line message naming the
option at fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sma_casadi.data import MEASUREMENT_COLUMNS, ExperimentLog
from sma_casadi.errors import InputError

from .settings import OFFSET_CHANNELS, FitSettings, default_bounds, typical_scale

__all__ = ["FitInputError", "parse_names", "ExperimentData", "fitted_channels",
           "prepare_experiments", "unique_names", "search_bounds"]


class FitInputError(InputError):
    """Bad fit input (names, channels, bounds); the message is one line."""


def parse_names(text, what: str = "--estimate") -> list[str]:
    """Split ``"h0,h2, mu_plus"`` (or a list of such strings) into names, keeping order.

    Parameters
    ----------
    text : str or iterable of str
        Comma-separated names.
    what : str
        Option name used in error messages.

    Returns
    -------
    list of str

    Raises
    ------
    FitInputError
        If no name is given (the message starts with ``what``).
    """
    items = [text] if isinstance(text, str) else list(text)
    names: list[str] = []
    for item in items:
        for name in str(item).split(","):
            name = name.strip()
            if name and name not in names:
                names.append(name)
    if not names:
        raise FitInputError(f"{what}: no names given")
    return names


def unique_names(names) -> list[str]:
    """Labels made unique by a ``#k`` suffix on repeats (``a, a → a, a#2``).

    Parameters
    ----------
    names : iterable of str
        Labels (e.g. file stems of the logs).

    Returns
    -------
    list of str
    """
    seen: dict = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}#{seen[name]}")
    return out


@dataclass
class ExperimentData:
    """One log prepared for fitting.

    Attributes
    ----------
    name : str
        Label (file stem).
    time, voltage : ndarray
        Sample times [s] and heating-equivalent voltage [V].
    measured : dict of str to (ndarray, ndarray)
        Per fitted channel, the sample indices where it is measured and the values.
    initial_temperature : float or None
        First measured temperature, used as T0 (else the ambient is used).
    """

    name: str
    time: np.ndarray
    voltage: np.ndarray
    measured: dict
    initial_temperature: float | None


def fitted_channels(logs: list[ExperimentLog], settings: FitSettings) -> list[str]:
    """The channels to fit, with ``sigma`` and ``offsets`` of ``settings`` checked against them.

    Parameters
    ----------
    logs : list of ExperimentLog
        The logs fitted together.
    settings : FitSettings
        ``channels`` (default: every channel measured in some log), ``sigma``, ``offsets``.

    Returns
    -------
    list of str
        In :data:`~sma_casadi.data.MEASUREMENT_COLUMNS` order.

    Raises
    ------
    FitInputError
        No log, an unknown or unmeasured channel, a bad noise or offset channel.
    """
    if not logs:
        raise FitInputError("no experiment log given")
    present = [c for c in MEASUREMENT_COLUMNS
               if any(c in lg.channels and np.isfinite(lg.channels[c]).any() for lg in logs)]
    requested = settings.channels
    if requested:
        bad = [c for c in requested if c not in MEASUREMENT_COLUMNS]
        if bad:
            raise FitInputError(f"--channels: unknown channel(s) {', '.join(bad)}; "
                                f"known: {', '.join(MEASUREMENT_COLUMNS)}")
        missing = [c for c in requested if c not in present]
        if missing:
            raise FitInputError(f"--channels: {', '.join(missing)} not measured in any log")
        channels = [c for c in MEASUREMENT_COLUMNS if c in requested]
    else:
        channels = present
    if not channels:
        raise FitInputError(f"{logs[0].path}: no measured channel in any log: need one of "
                            + ", ".join(MEASUREMENT_COLUMNS))
    for name in settings.sigma:
        if name not in channels:
            raise FitInputError(f"--sigma: {name} is not a fitted channel "
                                f"({_why_not_fitted(name, logs, requested)})")
        if not (settings.sigma[name] > 0 and math.isfinite(settings.sigma[name])):
            raise FitInputError(f"--sigma {name}: must be a positive number")
    for name in settings.offsets:
        if name not in OFFSET_CHANNELS:
            raise FitInputError(f"--offsets: unknown channel {name!r}; "
                                f"choose from {', '.join(OFFSET_CHANNELS)}")
        if name not in channels:
            raise FitInputError(f"--offsets: {name} is not a fitted channel "
                                f"({_why_not_fitted(name, logs, requested)})")
    return channels


def _why_not_fitted(name: str, logs, requested) -> str:
    """Why ``name`` is not fitted: left out of ``--channels``, or the logs lacking it."""
    if requested and name in MEASUREMENT_COLUMNS and name not in requested:
        return f"not in --channels {','.join(requested)}"
    lacking = [lg for lg in logs
               if not (name in lg.channels and np.isfinite(lg.channels[name]).any())]
    ignored = sorted({c for lg in lacking for c in lg.ignored_columns})
    hint = f"; ignored column(s) there: {', '.join(ignored)}" if ignored else ""
    return f"not measured in {', '.join(str(lg.path) for lg in lacking)}{hint}"


def prepare_experiments(logs: list[ExperimentLog], channels: list[str]) -> list[ExperimentData]:
    """One :class:`ExperimentData` per log: its measured samples of the fitted channels.

    Parameters
    ----------
    logs : list of ExperimentLog
        The logs fitted together.
    channels : list of str
        Fitted channels (:func:`fitted_channels`).

    Returns
    -------
    list of ExperimentData
        Named by the logs' stems, made unique (:func:`unique_names`).

    Raises
    ------
    FitInputError
        A log measures none of the channels.
    """
    experiments = []
    for log, name in zip(logs, unique_names(log.name for log in logs), strict=True):
        measured = {}
        for c in channels:
            values = log.channels.get(c)
            if values is None:
                continue
            idx = np.flatnonzero(np.isfinite(values))
            if len(idx):
                measured[c] = (idx, np.asarray(values, dtype=float)[idx])
        if not measured:
            raise FitInputError(f"{log.path}: no measured channel among "
                                f"{', '.join(channels)}")
        experiments.append(ExperimentData(name=name, time=np.asarray(log.time, float),
                                          voltage=np.asarray(log.voltage, float),
                                          measured=measured,
                                          initial_temperature=log.first_measured(
                                              "temperature_C")))
    return experiments


def search_bounds(estimate: list[str], base, given: dict):
    """Checked bounds and scales of the estimated parameters.

    Parameters
    ----------
    estimate : list of str
        Estimated parameter names.
    base : Parameters
        Their start values.
    given : dict of str to (float, float)
        User bounds (``FitSettings.bounds``); the others are :func:`default_bounds`.

    Returns
    -------
    scale : ndarray
        Scale of each parameter (value = scale · z, :func:`typical_scale`).
    lower, upper : list of float
        Bounds of the scaled parameters z.
    bounds : dict of str to (float, float)
        Bounds in canonical units (as ``scale · z``).

    Raises
    ------
    FitInputError
        Bounds of a parameter not estimated, empty, or excluding the start.
    """
    extra = [n for n in given if n not in estimate]
    if extra:
        raise FitInputError(f"--bounds: {', '.join(extra)} not estimated (add to --estimate)")
    lo, hi, scale = [], [], []
    for name in estimate:
        start = getattr(base, name)
        b = given.get(name, default_bounds(name, start))
        b = (float(b[0]), float(b[1]))
        if not b[0] < b[1]:
            raise FitInputError(f"--bounds {name}: lower bound {b[0]:g} must be below the "
                                f"upper bound {b[1]:g}")
        if not b[0] <= start <= b[1]:
            raise FitInputError(f"--bounds {name}: [{b[0]:g}, {b[1]:g}] excludes the start "
                                f"value {start:g}")
        s = typical_scale(start, b)
        scale.append(s)
        lo.append(b[0] / s)
        hi.append(b[1] / s)
    bounds = {n: (lo[j] * scale[j], hi[j] * scale[j]) for j, n in enumerate(estimate)}
    return np.asarray(scale), lo, hi, bounds

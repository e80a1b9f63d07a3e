"""The given initial temperature of a log, its baseline, and whether it starts at rest.

A log's initial temperature may be given by its ``# initial_temperature_C:``
comment (or ``ExperimentLog.initial_temperature`` where the reader sets it). Its
*baseline* is its samples before the input first changes: validation takes
held-out offsets there, and a log whose baseline is at 0 V with a steady
position *starts at rest*, so an estimated T0 far from the ambient is suspicious.
"""

from __future__ import annotations

import math

import numpy as np

from .inputs import FitInputError

__all__ = ["log_initial_temperature", "baseline_length", "starts_at_rest", "REST_SAMPLES",
           "REST_TOLERANCE"]

#: A log "starts at rest" when its voltage is 0 over its first this many samples (at least).
REST_SAMPLES = 5
#: |T0 − ambient| [°C] above which an estimated T0 of a log at rest is warned about.
REST_TOLERANCE = 10.0


def log_initial_temperature(log) -> float | None:
    """A log's given initial temperature: ``log.initial_temperature`` or its comment.

    Parameters
    ----------
    log : ExperimentLog
        The log (``# initial_temperature_C: 31.5`` is kept in ``meta``).

    Returns
    -------
    float or None
        [°C]; ``None`` when not given.

    Raises
    ------
    FitInputError
        The comment is not a number.
    """
    value = getattr(log, "initial_temperature", None)
    if value is not None:
        return float(value)
    text = getattr(log, "meta", {}).get("initial_temperature_C")
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise FitInputError(f"{log.path}: initial_temperature_C comment {text!r} is not a "
                            "number") from None


def baseline_length(voltage) -> int:
    """Samples before the input first changes (the whole log when it never does).

    Parameters
    ----------
    voltage : ndarray
        Input of a log [V].

    Returns
    -------
    int
    """
    v = np.asarray(voltage, dtype=float)
    if len(v) == 0:
        return 0
    changed = np.flatnonzero(v != v[0])
    return int(changed[0]) if len(changed) else len(v)


def starts_at_rest(log) -> bool:
    """Whether a log starts at rest: 0 V over its first samples and a steady position.

    At rest: the voltage is 0 before it first changes, for at least
    :data:`REST_SAMPLES` samples, and where ``position_mm`` is measured there its
    range over those samples is below 0.05 mm plus six times its sample-to-sample
    noise (√(mean Δy²/2)).

    Parameters
    ----------
    log : ExperimentLog
        The log.

    Returns
    -------
    bool
    """
    n = baseline_length(log.voltage)
    if n < REST_SAMPLES or float(np.asarray(log.voltage, float)[0]) != 0.0:
        return False
    pos = log.channels.get("position_mm")
    if pos is None:
        return True
    y = np.asarray(pos, dtype=float)[:n]
    y = y[np.isfinite(y)]
    if len(y) < 2:
        return True
    noise = math.sqrt(float(np.mean(np.diff(y) ** 2)) / 2.0)
    return float(np.ptp(y)) <= 0.05 + 6.0 * noise

"""The one Python stepping loop and the run conventions every closed loop shares.

:func:`step_controller` drives a stepped controller against anything that turns
a held voltage into the next measurement: the project's model
(:func:`sma_casadi.closedloop.run_closed_loop`) or a plant plug-in
(:func:`sma_casadi.plants.run_with_plant`). :func:`noise_streams` and
:func:`metrics_window_mask` are the draw order of the measurement noise and the
scoring window, shared by the single run, the batch runner and the metrics.
"""

from __future__ import annotations

import copy
import time as _time

import numpy as np

__all__ = ["NOISE_CHANNELS", "noise_streams", "noise_draws", "metrics_window",
           "metrics_window_mask", "step_controller"]

#: Measurement channels in the order their noise is drawn from one seed.
NOISE_CHANNELS = ("position_mm", "temperature_C", "current_A")


def noise_streams(noise: dict, seed: int, n: int) -> dict[str, np.random.Generator]:
    """One generator per measurement channel, each where a run's draws for it start.

    A run of ``n`` samples draws, from ``default_rng(seed)``, ``n`` position
    values, then ``n`` temperature values, then ``n`` current values. Each
    generator returned is positioned at its channel's first draw, so a caller may
    draw all ``n`` at once or in chunks and get the same numbers.

    Parameters
    ----------
    noise : dict of str to float
        Standard deviation per channel (absent: 0).
    seed : int
    n : int
        Samples of the run.

    Returns
    -------
    dict of str to numpy.random.Generator
        Keyed by :data:`NOISE_CHANNELS`.

    Examples
    --------
    >>> streams = noise_streams({"position_mm": 0.01}, seed=0, n=3)
    >>> one = np.random.default_rng(0)
    >>> first = one.normal(0.0, 0.01, 3)
    >>> bool(np.allclose(streams["temperature_C"].normal(0.0, 1.0, 3), one.normal(0.0, 1.0, 3)))
    True
    """
    streams, rng = {}, np.random.default_rng(seed)
    for name in NOISE_CHANNELS:
        streams[name] = copy.deepcopy(rng)
        if name != NOISE_CHANNELS[-1]:
            rng.normal(0.0, noise.get(name, 0.0), n)  # step past this channel's draws
    return streams


def noise_draws(noise: dict, seed: int, n: int) -> dict[str, np.ndarray]:
    """All ``n`` draws of every channel, in :func:`noise_streams`' order (one pass).

    Parameters
    ----------
    noise : dict of str to float
        Standard deviation per channel (absent: 0).
    seed : int
    n : int

    Returns
    -------
    dict of str to ndarray
        Keyed by :data:`NOISE_CHANNELS`, ``n`` values each.
    """
    rng = np.random.default_rng(seed)
    return {name: rng.normal(0.0, noise.get(name, 0.0), n) for name in NOISE_CHANNELS}


def metrics_window(reference, duration: float) -> float:
    """Length of the scored trailing window [s]: one period of the reference, at most the run.

    Parameters
    ----------
    reference : object
        Has ``period`` [s].
    duration : float
        [s]

    Returns
    -------
    float
    """
    return min(reference.period, duration)


def metrics_window_mask(time: np.ndarray, sample_time: float, window: float) -> np.ndarray:
    """Samples inside the trailing scoring window (the last ``window`` seconds of the run).

    Parameters
    ----------
    time : ndarray
        Sample times [s].
    sample_time : float
        [s]
    window : float
        [s]

    Returns
    -------
    ndarray of bool

    Examples
    --------
    >>> metrics_window_mask(np.arange(5) * 0.1, 0.1, 0.2).tolist()
    [False, False, False, True, True]
    """
    return time >= time[-1] + sample_time - window - 1e-9


def step_controller(controller, time: np.ndarray, sample_time: float, ref: np.ndarray,
                    reference, first: dict, advance, clip=None):
    """Step a controller sample by sample against a plant, from Python.

    The controller sees ``prepare(time, ref)`` (when it has it), ``reset(sample,
    time[0])``, then ``step(t, sample, preview)`` each sample: ``sample`` is the
    measurement plus ``voltage_V`` (the voltage held over the previous sample),
    ``preview`` the reference over its ``preview_length`` samples (attribute,
    default 1; past the end of ``ref`` taken from ``reference``).

    Parameters
    ----------
    controller : object
        ``reset``/``step`` as above.
    time : ndarray
        Sample times [s].
    sample_time : float
        [s]
    ref : ndarray
        The reference at ``time`` [mm].
    reference : callable
        The reference of time (for previews past the run's end).
    first : dict
        The measurement at ``time[0]``.
    advance : callable
        ``advance(k, voltage) -> dict``: hold ``voltage`` over sample k and return
        the measurement at its end.
    clip : (float, float), optional
        Bounds applied to the controller's voltage before ``advance``.

    Returns
    -------
    voltage, solve_times : ndarray
        The voltage held from ``time[k]`` on, and the wall time of each
        ``step`` call [s].
    """
    n = len(time)
    preview = int(getattr(controller, "preview_length", 1))
    prepare = getattr(controller, "prepare", None)
    if prepare is not None:
        prepare(time, ref)
    voltage = np.empty(n)
    solve_times = np.empty(n)
    measured, previous_voltage = first, 0.0
    for k in range(n):
        sample = dict(measured, voltage_V=previous_voltage)
        if k == 0:
            controller.reset(sample, time[0])
        horizon = ref[k:k + preview]
        if len(horizon) < preview:
            horizon = np.asarray(reference(time[k] + sample_time * np.arange(preview)),
                                 dtype=float)
        start = _time.perf_counter()
        v = float(controller.step(time[k], sample, horizon))
        solve_times[k] = _time.perf_counter() - start
        if clip is not None:
            v = min(max(v, clip[0]), clip[1])
        voltage[k] = v
        previous_voltage = v
        measured = advance(k, v)
    return voltage, solve_times

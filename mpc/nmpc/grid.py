"""The NMPC's time grid: interval lengths, node times and the node references.

The first interval is always the controller's sample time Ts (the input applied
now is held exactly as the model assumes); the N − 1 after it are uniform or grow
geometrically (:func:`graded_multiples`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sma_casadi.parameters import Parameters

from .errors import NMPCError
from .guides import cooling_time_constant
from .settings import NMPCSettings

__all__ = ["NodeGrid", "graded_multiples", "default_interval", "node_grid"]


def graded_multiples(horizon: int, total: int) -> list[int]:
    """Interval lengths in samples, growing geometrically from 1, summing to about ``total``.

    Parameters
    ----------
    horizon : int
        Number of intervals N.
    total : int
        Horizon length in samples.

    Returns
    -------
    list of int
        Non-decreasing, the first is 1; the sum is within a few samples of ``total``.
    """
    if total <= horizon:
        return [1] * horizon
    low, high = 1.0, 2.0
    while sum(high ** j for j in range(horizon)) < total:
        high *= 2
    for _ in range(60):
        ratio = 0.5 * (low + high)
        short = sum(ratio ** j for j in range(horizon)) < total
        low, high = (ratio, high) if short else (low, ratio)
    multiples, previous = [], 1
    for j in range(horizon):
        previous = max(previous, int(round(low ** j)))
        multiples.append(previous)
    return multiples


def default_interval(params: Parameters, sample_time: float,
                     settings: NMPCSettings) -> float:
    """The interval for ``settings.interval = None``: a multiple of Ts such that the
    horizon spans ``preview_time_constants`` cooling time constants.

    Parameters
    ----------
    params : Parameters
        The prediction model.
    sample_time : float
        Ts [s].
    settings : NMPCSettings
        Provides ``horizon`` and ``preview_time_constants``.

    Returns
    -------
    float
        [s]
    """
    span = settings.preview_time_constants * cooling_time_constant(params)
    per_interval = (span - sample_time) / max(settings.horizon - 1, 1)
    return sample_time * max(1, round(per_interval / sample_time))


@dataclass(frozen=True, eq=False)
class NodeGrid:
    """The horizon's grid (read-only arrays).

    Attributes
    ----------
    sample_time : float
        Ts [s].
    interval : float
        Length of the intervals after the first [s] (``settings.interval`` resolved).
    steps_per_interval : int
        Controller samples per interval of length ``interval``.
    intervals : tuple of float
        The N interval lengths [s]: Ts, then ``interval`` (uniform) or growing.
    node_times : ndarray
        The N + 1 node times from now [s].
    node_samples : ndarray
        Node indices into the per-sample reference preview.
    """

    sample_time: float
    interval: float
    steps_per_interval: int
    intervals: tuple
    node_times: np.ndarray
    node_samples: np.ndarray

    @property
    def preview_length(self) -> int:
        """Reference samples needed: up to the last node, ``node_samples[-1] + 1``."""
        return int(self.node_samples[-1]) + 1

    @property
    def half_widths(self) -> np.ndarray:
        """Samples on each side of a node averaged into its reference (0 at node 0)."""
        steps = np.diff(self.node_samples)
        return np.concatenate([[0], steps // 2]).astype(int)

    def node_reference(self, preview) -> np.ndarray:
        """Reference at the N + 1 nodes from a per-sample preview.

        Node k stands for the interval around it (its cost is weighted by the
        interval's length), so it gets the mean of the reference over the samples
        within half an interval of it, not the single sample at it: a coarse grid
        would otherwise alias a fast reference.

        Parameters
        ----------
        preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples (index 0: now).

        Returns
        -------
        ndarray
            N + 1 node references [mm].
        """
        preview = np.asarray(preview, dtype=float).ravel()
        low, end, count = self._windows(preview.size)
        total = np.empty(preview.size + 1)
        total[0] = 0.0
        np.cumsum(preview, out=total[1:])
        return (total[end] - total[low]) / count

    @cached_property
    def _window_cache(self) -> dict:
        return {}

    def _windows(self, size: int):
        # Each node's window in a preview of ``size`` samples (computed once per size:
        # the step calls node_reference every sample).
        windows = self._window_cache.get(size)
        if windows is None:
            last = size - 1
            half = self.half_widths
            low = np.clip(self.node_samples - half, 0, last)
            high = np.clip(self.node_samples + half, 0, last)
            windows = self._window_cache[size] = (low, high + 1, high - low + 1)
        return windows


def _read_only(array) -> np.ndarray:
    array = np.asarray(array)
    array.flags.writeable = False
    return array


def node_grid(params: Parameters, sample_time: float, settings: NMPCSettings) -> NodeGrid:
    """The grid of ``settings`` at the sample time ``sample_time``.

    Parameters
    ----------
    params : Parameters
        The prediction model (for the default interval).
    sample_time : float
        Ts [s].
    settings : NMPCSettings
        Provides ``horizon``, ``interval`` and ``grid``.

    Returns
    -------
    NodeGrid

    Raises
    ------
    NMPCError
        When the interval is not a multiple of the sample time.
    """
    s, ts = settings, sample_time
    interval = s.interval or default_interval(params, ts, s)
    ratio = interval / ts
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise NMPCError(f"interval {interval} s is not a multiple of the sample time {ts} s")
    steps = int(round(ratio))
    multiples = ([1] + [steps] * (s.horizon - 1) if s.grid == "uniform"
                 else graded_multiples(s.horizon, 1 + steps * (s.horizon - 1)))
    intervals = tuple(ts * m for m in multiples)
    return NodeGrid(sample_time=ts, interval=interval, steps_per_interval=steps,
                    intervals=intervals,
                    node_times=_read_only(np.concatenate([[0.0], np.cumsum(intervals)])),
                    node_samples=_read_only(np.concatenate([[0], np.cumsum(multiples)])
                                            .astype(int)))

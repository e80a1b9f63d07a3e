"""Position references for closed-loop runs: the design's sinusoid, steps, sums."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["Sine", "Step", "check_reference", "nyquist_frequency", "parse_reference"]


def nyquist_frequency(sample_time: float) -> float:
    """Half the sampling rate, 0.5 / Ts [Hz]: a sine at or above it is aliased.

    Parameters
    ----------
    sample_time : float
        Controller period Ts [s].

    Returns
    -------
    float
        ``0.5 / sample_time`` [Hz].
    """
    return 0.5 / sample_time


@dataclass(frozen=True)
class Sine:
    """``offset + amplitude · sin(2π f t)`` [mm]; the design's default is 4 + 3 sin.

    Parameters
    ----------
    freq_hz : float
    offset : float
    amplitude : float
    """

    freq_hz: float
    offset: float = 4.0
    amplitude: float = 3.0

    @property
    def period(self) -> float:
        """1 / f [s]."""
        return 1.0 / self.freq_hz

    def default_duration(self) -> float:
        """Two periods, at least 20 s (design).

        Returns
        -------
        float
            ``max(2 · period, 20)`` [s].
        """
        return max(2.0 * self.period, 20.0)

    def __call__(self, t):
        """Reference at time(s) ``t`` [mm]."""
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * self.freq_hz * np.asarray(t))

    @property
    def label(self) -> str:
        """``sine:<freq>`` as given on the command line."""
        return f"sine:{self.freq_hz}"

    def position_range(self) -> tuple[float, float]:
        """Lowest and highest position the reference asks for [mm].

        Returns
        -------
        tuple of float
            ``(offset − |amplitude|, offset + |amplitude|)``.
        """
        return self.offset - abs(self.amplitude), self.offset + abs(self.amplitude)


@dataclass(frozen=True)
class Step:
    """``initial`` until ``at``, then ``final`` [mm].

    Parameters
    ----------
    final : float
    at : float
    initial : float
    duration : float
    """

    final: float
    at: float = 1.0
    initial: float = 0.0
    duration: float = 20.0

    @property
    def period(self) -> float:
        """Metrics window: the time after the step [s]."""
        return self.duration - self.at

    def default_duration(self) -> float:
        """The step's duration [s].

        Returns
        -------
        float
            ``duration`` [s].
        """
        return self.duration

    def __call__(self, t):
        """Reference at time(s) ``t`` [mm]."""
        return np.where(np.asarray(t) >= self.at, self.final, self.initial)

    @property
    def label(self) -> str:
        """``step:<final>@<at>`` as given on the command line."""
        return f"step:{self.final}@{self.at}"

    def position_range(self) -> tuple[float, float]:
        """Lowest and highest position the reference asks for [mm].

        Returns
        -------
        tuple of float
            ``(min(initial, final), max(initial, final))``.
        """
        return min(self.initial, self.final), max(self.initial, self.final)


def check_reference(reference, sample_time: float, stroke_mm: float) -> None:
    """Raise :class:`InputError` for a reference a sampled controller cannot track.

    A sine at or above the Nyquist frequency of the sample time is aliased (the
    controller sees another signal), and a position outside ``[0, stroke]`` is
    out of the wire's reach (the controller saturates and the run says nothing).

    Parameters
    ----------
    reference : Sine or Step
        Anything with ``label`` and ``position_range()``; a ``freq_hz`` is checked too.
    sample_time : float
        Controller period Ts [s].
    stroke_mm : float
        The model's stroke [mm] (``1e3 · params.stroke``).

    Raises
    ------
    InputError
        One line naming the reference and the bound it breaks.
    """
    freq = getattr(reference, "freq_hz", None)
    if freq is not None:
        nyquist = nyquist_frequency(sample_time)
        if not freq < nyquist:
            raise InputError(f"reference {reference.label}: {freq:g} Hz is at or above the "
                             f"Nyquist frequency {nyquist:g} Hz of the sample time "
                             f"{sample_time:g} s (lower the frequency)")
    lo, hi = reference.position_range()
    if not (0.0 <= lo and hi <= stroke_mm):
        raise InputError(f"reference {reference.label}: asks for {lo:g} to {hi:g} mm, outside "
                         f"the model's stroke [0, {stroke_mm:g}] mm")


def parse_reference(spec: str):
    """Parse ``sine:FREQ_HZ[:OFFSET:AMPLITUDE]`` or ``step:FINAL_MM[@TIME_S]``.

    Parameters
    ----------
    spec : str

    Returns
    -------
    Sine or Step

    Raises
    ------
    InputError
        For a spec of neither form (or a frequency that is not positive).
    """
    kind, _, rest = spec.partition(":")
    try:
        if kind == "sine":
            values = [float(v) for v in rest.split(":")]
            if not 1 <= len(values) <= 3 or values[0] <= 0 or not all(map(math.isfinite, values)):
                raise ValueError
            return Sine(*values)
        if kind == "step":
            final, _, at = rest.partition("@")
            step = Step(float(final), float(at) if at else 1.0)
            if not (math.isfinite(step.final) and 0 <= step.at < step.duration):
                raise ValueError
            return step
    except ValueError:
        pass
    raise InputError(f"--reference {spec!r}: expected sine:FREQ_HZ (FREQ_HZ > 0, optionally "
                     ":OFFSET_MM:AMPLITUDE_MM) or step:FINAL_MM[@TIME_S]")

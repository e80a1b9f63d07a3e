"""Open-loop simulation of voltage profiles (zero-order hold, fixed-step RK4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .data import write_csv
from .frames import DataFrameMixin
from .limits import check_work
from .model import OUTPUT_NAMES, ModelSettings, SMAModel
from .parameters import Parameters
from .stepsize import check_voltage, interval_steps, step_count

__all__ = ["SimulationResult", "simulate", "step_profile", "parse_steps", "refine_grid"]


@dataclass
class SimulationResult(DataFrameMixin):
    """Signals of a simulation, one entry per sample time.

    Attributes
    ----------
    time : ndarray
        [s]
    voltage : ndarray
        Applied voltage held from ``time[k]`` to ``time[k+1]`` [V].
    temperature, martensite_fraction, resistance, current, position : ndarray
        [°C], [-], [Ω], [A], [mm] at ``time[k]``.
    params : Parameters
        The parameter set simulated.
    """

    time: np.ndarray
    voltage: np.ndarray
    temperature: np.ndarray
    martensite_fraction: np.ndarray
    resistance: np.ndarray
    current: np.ndarray
    position: np.ndarray
    params: Parameters

    def columns(self) -> dict[str, np.ndarray]:
        """Signals under the CSV contract's column names.

        Returns
        -------
        dict of str to ndarray
            ``time_s``, ``voltage_V``, ``current_A``, ``temperature_C``, ``resistance_ohm``,
            ``position_mm``, ``martensite_fraction``.
        """
        return {"time_s": self.time, "voltage_V": self.voltage, "current_A": self.current,
                "temperature_C": self.temperature, "resistance_ohm": self.resistance,
                "position_mm": self.position, "martensite_fraction": self.martensite_fraction}

    def to_csv(self, path):
        """Write the signals as a contract CSV log (atomically).

        Parameters
        ----------
        path : str or Path
            Destination.

        Returns
        -------
        Path
        """
        return write_csv(path, self.columns())

    def plot(self, path=None, title: str | None = None):
        """Plot voltage, temperature, position and martensite fraction against time.

        Parameters
        ----------
        path : str or Path, optional
            Save the figure as PNG there.
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .graphics import plot_signals

        return plot_signals(self.time, [
            ("voltage [V]", {"voltage": self.voltage}, "steps"),
            ("temperature [°C]", {"temperature": self.temperature}, None),
            ("position [mm]", {"position": self.position}, None),
            ("martensite fraction", {"ξ": self.martensite_fraction}, None),
        ], path=path, title=title)


def refine_grid(time: np.ndarray, max_step: float):
    """Split each interval of a (possibly non-uniform) grid into RK4 steps ≤ ``max_step``.

    Parameters
    ----------
    time : ndarray
        Sample times [s], strictly increasing.
    max_step : float or ndarray
        Longest RK4 step [s], or one per interval.

    Returns
    -------
    (interval_of_step, step_length, end_index)
        For each RK4 step the interval it belongs to and its length; for each
        interval the index of its last RK4 step.

    Raises
    ------
    InputError
        More RK4 steps than :func:`sma_casadi.limits.max_samples`.
    """
    dt = np.diff(np.asarray(time, dtype=float))
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):   # refused below
        counts = step_count(dt, max_step)
    check_work(float(counts.sum()), f"{dt.sum():.3g} s at RK4 steps down to "
               f"{np.min(max_step):.3g} s", "shorten the run, lower the voltage or check the "
               "wire's parameters")
    counts = counts.astype(int)
    interval = np.repeat(np.arange(len(dt)), counts)
    lengths = np.repeat(dt / counts, counts)
    return interval, lengths, np.cumsum(counts) - 1


#: Largest block of RK4 steps evaluated per call (see :meth:`SMAModel.rk4_steps`).
BLOCK = 1024


def _integrate(model: SMAModel, x0, voltage, theta, lengths) -> np.ndarray:
    """States after each RK4 step, in fixed-size blocks padded with zero-length steps."""
    n = len(lengths)
    block = min(BLOCK, 1 << max(0, (n - 1).bit_length()))   # powers of two: few sizes cached
    blocks = -(-n // block)
    pad = blocks * block - n
    voltage = np.concatenate([voltage, np.zeros(pad)])
    lengths = np.concatenate([lengths, np.zeros(pad)])
    run = model.rk4_steps(block)
    out = np.empty((2, blocks * block))
    x = np.asarray(x0, dtype=float)
    for b in range(blocks):
        window = slice(b * block, (b + 1) * block)
        out[:, window] = np.asarray(run(x, voltage[None, window], theta, lengths[None, window]))
        x = out[:, window.stop - 1]
    return out[:, :n]


def simulate(params: Parameters, time, voltage, x0=None, model: SMAModel | None = None,
             ) -> SimulationResult:
    """Simulate an open-loop voltage profile.

    Parameters
    ----------
    params : Parameters
    time : array_like
        Sample times [s], strictly increasing, uniform or not.
    voltage : array_like
        Voltage held from ``time[k]`` to ``time[k+1]`` [V] (the last one is only
        used for the current at the last sample).
    x0 : (float, float), optional
        Initial (T [°C], ξ); default ambient and fully martensitic.
    model : SMAModel, optional
        Reuse a model (and its settings); default a new one, without the real-wire
        terms' expressions when ``params`` has them all 0
        (:meth:`~sma_casadi.model.ModelSettings.for_parameters`).

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        If ``time`` and ``voltage`` differ in length or are not finite, ``time`` is
        empty or not strictly increasing, or ``x0`` is not finite.
    """
    model = model or SMAModel(ModelSettings().for_parameters(params))
    time = np.asarray(time, dtype=float).ravel()
    voltage = np.asarray(voltage, dtype=float).ravel()
    if time.shape != voltage.shape:
        raise ValueError("time and voltage must have the same length")
    if not (np.all(np.isfinite(time)) and np.all(np.isfinite(voltage))):
        raise ValueError("time and voltage must be finite (no NaN or inf)")
    if len(time) < 1 or np.any(np.diff(time) <= 0):
        raise ValueError("time must be non-empty and strictly increasing")
    theta = params.to_vector()
    x0 = model.initial_state(params) if x0 is None else [float(v) for v in x0]
    if not all(math.isfinite(v) for v in x0):
        raise ValueError(f"the initial state {x0} must be finite")
    check_voltage(params, float(np.max(np.abs(voltage))), "voltage")
    states = np.empty((2, len(time)))
    states[:, 0] = x0
    if len(time) > 1:
        steps = interval_steps(params, voltage[:-1], model.settings.max_step, x0[0])
        interval, lengths, end = refine_grid(time, steps)
        states[:, 1:] = _integrate(model, x0, voltage[interval], theta, lengths)[:, end]
    outputs = np.asarray(model.outputs.map(len(time))(states, voltage[None, :], theta))
    signals = dict(zip(OUTPUT_NAMES, outputs, strict=True))
    return SimulationResult(time=time, voltage=voltage, temperature=signals["temperature_C"],
                            martensite_fraction=signals["martensite_fraction"],
                            resistance=signals["resistance_ohm"], current=signals["current_A"],
                            position=signals["position_mm"], params=params)


def parse_steps(spec: str) -> list[tuple[float, float]]:
    """Parse ``"0:0,1:5,6:0"`` into ``[(time, voltage), ...]`` breakpoints.

    Parameters
    ----------
    spec : str
        Comma-separated ``time:voltage`` pairs, times strictly increasing.

    Returns
    -------
    list of (float, float)

    Raises
    ------
    ValueError
        For an item that is not ``time:voltage``, times not strictly increasing, or a
        value that is not finite.
    """
    points = []
    for item in spec.split(","):
        t, sep, v = item.strip().partition(":")
        try:
            if not sep:
                raise ValueError
            points.append((float(t), float(v)))
        except ValueError:
            raise ValueError(f"--steps {spec!r}: expected time:voltage pairs such as "
                             f"'0:0,1:5,6:0', got {item.strip()!r}") from None
    times = [p[0] for p in points]
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise ValueError(f"--steps {spec!r}: breakpoint times must be strictly increasing")
    if any(not math.isfinite(t) or not math.isfinite(v) for t, v in points):
        raise ValueError(f"--steps {spec!r}: values must be finite")
    return points


def step_profile(points, duration: float, dt: float = 0.01):
    """Uniform time grid and zero-order-hold voltage from ``(time, voltage)`` breakpoints.

    Before the first breakpoint the voltage is zero.

    Parameters
    ----------
    points : sequence of (float, float)
        ``(time [s], voltage [V])`` breakpoints, as :func:`parse_steps` returns them.
    duration : float
        Simulated time [s].
    dt : float
        Sample time [s].

    Returns
    -------
    (time, voltage) : ndarray, ndarray

    Raises
    ------
    ValueError
        If ``duration`` or ``dt`` is not positive, or ``dt`` is longer than ``duration``.
    """
    if duration <= 0 or dt <= 0:
        raise ValueError("duration and dt must be positive")
    if dt > duration:
        raise ValueError(f"dt {dt:g} s is longer than the duration {duration:g} s")
    n = int(round(duration / dt))
    time = np.arange(n + 1) * dt
    voltage = np.zeros_like(time)
    for t, v in points:
        voltage[time >= t - 1e-12] = v
    return time, voltage

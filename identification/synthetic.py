"""Synthetic experiment logs: voltage steps, staircases with minor loops, PRBS.

The logs follow the CSV data contract, so a log recorded on a rig and a
synthetic one go through exactly the same fitting path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sma_casadi.data import write_csv
from sma_casadi.model import SMAModel
from sma_casadi.parameters import Parameters
from sma_casadi.simulator import simulate

__all__ = ["steps_profile", "staircase_profile", "prbs_profile", "PROFILES", "synthetic_log",
           "write_synthetic_logs", "DEFAULT_NOISE"]

#: Noise std per channel used when none is given (CSV units).
DEFAULT_NOISE = {"temperature_C": 0.3, "position_mm": 0.02, "resistance_ohm": 0.05,
                 "current_A": 1e-4}


def _hold(time, breakpoints):
    voltage = np.zeros_like(time)
    for t, v in breakpoints:
        voltage[time >= t - 1e-12] = v
    return voltage


def steps_profile(duration: float = 12.0, dt: float = 0.01, levels=(5.0, 3.5, 4.5, 4.0),
                  on: float = 1.5, off: float = 1.5):
    """Voltage steps ``0 → level → 0`` of several amplitudes.

    Parameters
    ----------
    duration, dt : float
        Length and sample time [s].
    levels : sequence of float
        Step amplitudes [V], repeated cyclically.
    on, off : float
        Time at the level and at zero [s].

    Returns
    -------
    (time, voltage) : ndarray, ndarray
    """
    time = np.arange(int(round(duration / dt)) + 1) * dt
    points, t, k = [], 0.2, 0
    while t < duration:
        points += [(t, levels[k % len(levels)]), (t + on, 0.0)]
        t += on + off
        k += 1
    return time, _hold(time, points)


def staircase_profile(duration: float = 16.0, dt: float = 0.01,
                      levels=(3.8, 4.3, 4.0, 4.6, 4.2, 5.0, 4.4, 3.6, 4.1, 0.0), hold: float = 1.5):
    """A staircase up and down through the transformation, with reversals (minor loops).

    Parameters
    ----------
    duration, dt : float
        Length and sample time [s].
    levels : sequence of float
        Voltage levels [V], each held ``hold`` seconds after a first 0.2 s at 0 V;
        the last level lasts to the end.
    hold : float
        Time at each level [s].

    Returns
    -------
    (time, voltage)
    """
    time = np.arange(int(round(duration / dt)) + 1) * dt
    points = [(0.2 + k * hold, v) for k, v in enumerate(levels)]
    return time, _hold(time, points)


def prbs_profile(duration: float = 12.0, dt: float = 0.01, low: float = 0.0, high: float = 5.0,
                 min_hold: float = 0.25, seed: int = 0):
    """Pseudo-random binary voltage (holds of 1–4 × ``min_hold``), reproducible by ``seed``.

    Parameters
    ----------
    duration, dt : float
        Length and sample time [s].
    low, high : float
        The two voltage levels [V] (starting at ``high`` after 0.2 s at 0 V).
    min_hold : float
        Shortest hold [s]; each hold lasts 1 to 4 times it.
    seed : int
        Seed of the hold lengths.

    Returns
    -------
    (time, voltage)
    """
    rng = np.random.default_rng(seed)
    time = np.arange(int(round(duration / dt)) + 1) * dt
    points, t, level = [], 0.2, high
    while t < duration:
        points.append((t, level))
        t += min_hold * int(rng.integers(1, 5))
        level = low if level == high else high
    return time, _hold(time, points)


PROFILES = {"steps": steps_profile, "staircase": staircase_profile, "prbs": prbs_profile}


def synthetic_log(params: Parameters, time, voltage, noise: dict | None = None, seed: int = 0,
                  channels=("temperature_C", "position_mm"), offsets: dict | None = None,
                  supply: float | None = None, initial_temperature: float | None = None,
                  ) -> tuple[dict, dict]:
    """Simulate a voltage profile and add Gaussian noise to the chosen channels.

    Parameters
    ----------
    params : Parameters
        The "true" parameters.
    time, voltage : array_like
        Grid [s] and zero-order-hold voltage [V].
    noise : dict, optional
        Noise std per channel (CSV units); default :data:`DEFAULT_NOISE`.
    seed : int
        Noise seed.
    channels : sequence of str
        Measured channels to write.
    offsets : dict, optional
        Constant offset added per channel (e.g. ``{"position_mm": 0.4}``: a sensor zero).
    supply : float, optional
        Write a PWM ``duty = (v / supply)²`` column and a ``supply_V`` comment
        instead of ``voltage_V`` (same mean power as v).
    initial_temperature : float, optional
        Start warm at this temperature [°C], on the major heating curve
        (:meth:`~sma_casadi.model.SMAModel.heating_curve_state`), and say so in an
        ``initial_temperature_C`` comment; default the ambient, fully martensitic.

    Returns
    -------
    (columns, comments) : dict, dict
        Ready for :func:`sma_casadi.data.write_csv`.

    Raises
    ------
    ValueError
        If ``supply`` is given and the voltage exceeds it.
    """
    noise = {**DEFAULT_NOISE, **(noise or {})}
    rng = np.random.default_rng(seed)
    x0 = None
    if initial_temperature is not None:
        x0 = SMAModel().heating_curve_state(params, float(initial_temperature))
    sim = simulate(params, time, voltage, x0=x0)
    signals = {"temperature_C": sim.temperature, "position_mm": sim.position,
               "resistance_ohm": sim.resistance, "current_A": sim.current}
    columns = {"time_s": sim.time}
    comments = {"generator": "identification.synthetic", "seed": seed}
    if initial_temperature is not None:
        comments["initial_temperature_C"] = float(initial_temperature)
    if supply is None:
        columns["voltage_V"] = sim.voltage
    else:
        if np.max(sim.voltage) > supply:
            raise ValueError(f"voltage {np.max(sim.voltage)} exceeds the supply {supply}")
        columns["duty"] = (sim.voltage / supply) ** 2
        comments["supply_V"] = supply
    for c in channels:
        y = signals[c] + (offsets or {}).get(c, 0.0)
        columns[c] = y + noise.get(c, 0.0) * rng.standard_normal(len(y))
    return columns, comments


def write_synthetic_logs(params: Parameters, out_dir, kinds=("steps", "staircase", "prbs"),
                         noise: dict | None = None, seed: int = 0, duration: float | None = None,
                         dt: float = 0.01, channels=("temperature_C", "position_mm"),
                         offsets: dict | None = None, supply: float | None = None) -> list[Path]:
    """Write one synthetic log per profile kind into ``out_dir`` (``<kind>.csv``).

    Parameters
    ----------
    params : Parameters
        The "true" parameters.
    out_dir : str or Path
        Directory of the CSV files (created).
    kinds : sequence of str
        Keys of :data:`PROFILES`.
    noise, channels, supply
        See :func:`synthetic_log`.
    seed : int
        Noise seed of the first log (the next ones use ``seed + k``).
    duration, dt : float
        Length (default each profile's own) and sample time [s].
    offsets : dict, optional
        Sensor offsets, multiplied by ``k + 1`` for the k-th log so that runs differ.

    Returns
    -------
    list of Path
    """
    out_dir = Path(out_dir)
    paths = []
    for k, kind in enumerate(kinds):
        make = PROFILES[kind]
        kwargs = {"dt": dt} if duration is None else {"dt": dt, "duration": duration}
        time, voltage = make(**kwargs)
        offs = {c: v * (k + 1) for c, v in (offsets or {}).items()}
        columns, comments = synthetic_log(params, time, voltage, noise, seed + k, channels, offs,
                                          supply)
        comments["profile"] = kind
        paths.append(write_csv(out_dir / f"{kind}.csv", columns, comments))
    return paths

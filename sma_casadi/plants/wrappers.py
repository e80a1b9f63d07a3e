"""Sensor imperfections composable around any plant: delay, noise, quantisation, expansion.

Each wrapper is itself a plant. Wrap innermost what the wire does
(:class:`ThermalExpansion`) and outermost what the sensor does, e.g.
``Delayed(Quantised(Noisy(ThermalExpansion(plant, ...), ...), ...), 1)``.
:func:`compose` builds the same chain as a picklable factory.
"""

from __future__ import annotations

import collections
import functools
import math

import numpy as np

from ..errors import InputError, did_you_mean
from .base import MEASUREMENT_KEYS

__all__ = ["Delayed", "Noisy", "Quantised", "ThermalExpansion", "compose", "layer"]


class _Wrapper:
    def __init__(self, plant):
        self.plant = plant

    def _apply(self, measurement: dict) -> dict:
        return measurement

    def reset(self) -> dict:
        """Reset the wrapped plant; return its first measurement, transformed.

        Returns
        -------
        dict of str to float
        """
        return self._apply(dict(self.plant.reset()))

    def step(self, voltage_V: float) -> dict:
        """Step the wrapped plant; return its measurement, transformed.

        Parameters
        ----------
        voltage_V : float
            [V]

        Returns
        -------
        dict of str to float
        """
        return self._apply(dict(self.plant.step(voltage_V)))


def _check_keys(mapping: dict, what: str) -> dict:
    for key, value in mapping.items():
        if key not in MEASUREMENT_KEYS:
            hint = did_you_mean(key, MEASUREMENT_KEYS) if isinstance(key, str) else ""
            raise InputError(f"{what}: key {key!r} is not a measurement name{hint}; "
                             f"expected {', '.join(MEASUREMENT_KEYS)}")
        if not (isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value) and value >= 0):
            raise InputError(f"{what}: {key}={value!r} must be a finite number ≥ 0")
    return dict(mapping)


class Delayed(_Wrapper):
    """Report the measurement of ``samples`` samples ago (a sensor or bus delay).

    Until ``samples`` steps have passed, the first measurement is repeated.

    Parameters
    ----------
    plant : Plant
    samples : int
        Delay in samples (0: none).

    Raises
    ------
    InputError
        If ``samples`` is not an integer ≥ 0.
    """

    def __init__(self, plant, samples: int):
        if not isinstance(samples, int) or samples < 0:
            raise InputError(f"delay: samples={samples!r} must be an integer ≥ 0")
        super().__init__(plant)
        self.samples = samples
        self._queue = collections.deque()

    def reset(self) -> dict:
        """Reset; the delay line is filled with the first measurement.

        Returns
        -------
        dict of str to float
        """
        first = dict(self.plant.reset())
        self._queue = collections.deque([first] * (self.samples + 1), maxlen=self.samples + 1)
        return dict(first)

    def step(self, voltage_V: float) -> dict:
        """Step; return the measurement of ``samples`` samples before this one.

        Parameters
        ----------
        voltage_V : float
            [V]

        Returns
        -------
        dict of str to float
        """
        self._queue.append(dict(self.plant.step(voltage_V)))
        return dict(self._queue[0])


class Noisy(_Wrapper):
    """Add Gaussian noise of a standard deviation per channel.

    The generator restarts from ``seed`` at every reset, so runs are reproducible.

    Parameters
    ----------
    plant : Plant
    std : dict of str to float
        Standard deviation by key of :data:`~sma_casadi.plants.MEASUREMENT_KEYS`, e.g.
        ``{"position_mm": 0.01, "temperature_C": 0.2}``; the keys not given pass unchanged.
    seed : int

    Raises
    ------
    InputError
        For a key that is not a measurement name (a typo would add no noise) or a
        standard deviation that is not a finite number ≥ 0.
    """

    def __init__(self, plant, std: dict, seed: int = 0):
        super().__init__(plant)
        self.std = _check_keys(std, "noise")
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self) -> dict:
        """Reset the plant and the noise generator.

        Returns
        -------
        dict of str to float
        """
        self._rng = np.random.default_rng(self.seed)
        return super().reset()

    def _apply(self, measurement: dict) -> dict:
        for key in sorted(self.std):
            if key in measurement:
                measurement[key] = float(measurement[key]) + float(
                    self._rng.normal(0.0, self.std[key]))
        return measurement


class Quantised(_Wrapper):
    """Round channels to a resolution (an ADC or encoder), ``step · round(value / step)``.

    Parameters
    ----------
    plant : Plant
    step : dict of str to float
        Resolution by key of :data:`~sma_casadi.plants.MEASUREMENT_KEYS`, e.g.
        ``{"position_mm": 0.005}``; 0 leaves a key unchanged.

    Raises
    ------
    InputError
        For a key that is not a measurement name or a resolution that is not a
        finite number ≥ 0.
    """

    def __init__(self, plant, step: dict):
        super().__init__(plant)
        self.resolution = _check_keys(step, "quantisation")

    def _apply(self, measurement: dict) -> dict:
        for key, q in self.resolution.items():
            if key in measurement and q > 0:
                measurement[key] = q * round(float(measurement[key]) / q)
        return measurement


class ThermalExpansion(_Wrapper):
    """Thermal expansion of the wire: ``position_mm −= 1e3 · α · l · (T − T_amb)``.

    The design's formula for the ``thermal_expansion`` term (the model's own
    parameter of that name comes with issue 14); the temperature is the
    wrapped plant's ``temperature_C``, so wrap this one innermost.

    Parameters
    ----------
    plant : Plant
    coefficient : float
        α [1/K].
    length : float
        Wire length l [m].
    ambient : float
        T_amb [°C].
    """

    def __init__(self, plant, coefficient: float, length: float, ambient: float):
        super().__init__(plant)
        self.coefficient = float(coefficient)
        self.length = float(length)
        self.ambient = float(ambient)

    def _apply(self, measurement: dict) -> dict:
        if "position_mm" in measurement and "temperature_C" in measurement:
            elongation = self.coefficient * self.length * (
                float(measurement["temperature_C"]) - self.ambient)
            measurement["position_mm"] = float(measurement["position_mm"]) - 1e3 * elongation
        return measurement


class _Composed:
    """A factory: the base factory's plant wrapped by each layer in turn (picklable)."""

    def __init__(self, factory, layers):
        self.factory = factory
        self.layers = tuple(layers)

    def __call__(self, sample_time: float):
        plant = self.factory(sample_time)
        for layer in self.layers:
            plant = layer(plant)
        return plant


def compose(factory, *layers):
    """A plant factory with wrappers around the plants it makes.

    Parameters
    ----------
    factory : callable
        ``make(sample_time) -> plant``.
    *layers : callable
        ``plant -> plant``, innermost first, e.g.
        ``functools.partial(Delayed, samples=1)`` or :func:`layer`.

    Returns
    -------
    callable
        ``make(sample_time) -> wrapped plant``; picklable when the factory and layers are.
    """
    return _Composed(factory, layers)


def layer(wrapper, **options):
    """One wrapper with its options, for :func:`compose`: ``layer(Delayed, samples=1)``.

    Parameters
    ----------
    wrapper : type
        :class:`Delayed`, :class:`Noisy`, :class:`Quantised`, :class:`ThermalExpansion`
        or any ``plant -> plant`` callable taking keyword options.
    **options
        Its keyword arguments.

    Returns
    -------
    functools.partial
    """
    return functools.partial(wrapper, **options)

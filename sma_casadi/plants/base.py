"""The plant protocol and the checked wrapper that turns a bad plug-in into one line.

A plant is whatever a factory ``make(sample_time)`` returns: ``reset()`` gives
the first measurement, ``step(voltage_V)`` holds the voltage over one sample and
gives the measurement at the sample's end. Measurements are dicts keyed by the
CSV contract's names (:data:`MEASUREMENT_KEYS`); a plant returns those it has.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InputError, one_line

__all__ = ["MEASUREMENT_KEYS", "Plant", "PlantFactory", "PlantError", "CheckedPlant",
           "check_plant_object"]

#: Measurement names a plant may report (the CSV contract's column names).
MEASUREMENT_KEYS = ("position_mm", "temperature_C", "current_A")


@runtime_checkable
class Plant(Protocol):
    """What the closed loop drives: any object with ``reset`` and ``step``.

    Parameters
    ----------
    *args, **kwargs
        None: a protocol is not instantiated, only matched (``isinstance(obj, Plant)``).

    Methods
    -------
    reset() -> dict
        Start (or restart) the plant; return the first measurement.
    step(voltage_V) -> dict
        Hold ``voltage_V`` [V] (already limited to [0, vmax]) for one sample and
        return the measurement at the end of that sample.
    """

    def reset(self) -> dict:
        """Start the plant and return the first measurement.

        Returns
        -------
        dict of str to float
            Some of :data:`MEASUREMENT_KEYS`.
        """
        ...

    def step(self, voltage_V: float) -> dict:
        """Hold a voltage for one sample.

        Parameters
        ----------
        voltage_V : float
            Applied voltage [V], within [0, vmax].

        Returns
        -------
        dict of str to float
            The measurement at the end of the sample.
        """
        ...


#: A factory ``make(sample_time) -> Plant``.
PlantFactory = Callable[[float], Plant]


class PlantError(InputError):
    """A plant plug-in misbehaved (raised, non-finite value, missing key); one line."""


def check_plant_object(plant, name: str):
    """Check that an object has callable ``reset`` and ``step`` methods.

    Parameters
    ----------
    plant : object
        What a factory returned.
    name : str
        How to name the plant in the error (its spec, say).

    Returns
    -------
    object
        ``plant`` itself.

    Raises
    ------
    PlantError
        When ``reset`` or ``step`` is missing or not callable.
    """
    missing = [f"{m}()" for m in ("reset", "step") if not callable(getattr(plant, m, None))]
    if missing:
        raise PlantError(f"plant {name}: the factory's plant (type {type(plant).__name__}) has no "
                         f"{' and no '.join(missing)} (see docs/plants.md)")
    return plant


def _number(value) -> float | None:
    """A measured value as a float; None for text and bools, which ``float()`` would take."""
    if isinstance(value, str | bytes | bytearray | bool | np.bool_):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


class CheckedPlant:
    """A plant whose every measurement is checked; a bad one raises one :class:`PlantError`.

    The error names the plant, the sample (0 for ``reset``, k for the k-th
    ``step``) and the key: a plant that raises, returns something other than a
    dict, misses a required key or reports a non-finite or non-numeric value (text
    such as ``"3.2"`` and bools are not numbers here, though ``float()`` takes them).

    Parameters
    ----------
    plant : Plant
        The plant to check.
    name : str
        Its name in error messages (e.g. the ``--plant`` spec).
    required : sequence of str
        Keys every measurement must have (default ``position_mm``).
    """

    def __init__(self, plant, name: str, required=("position_mm",)):
        self.plant = check_plant_object(plant, name)
        self.name = name
        self.required = tuple(required)
        self.sample = 0

    def _check(self, what: str, call: Callable[[], object]) -> dict:
        try:
            measurement = call()
        except PlantError:
            raise
        except Exception as err:
            raise PlantError(f"plant {self.name}: sample {self.sample}: {what} raised "
                             f"{one_line(err)}") from err
        if not isinstance(measurement, Mapping):
            raise PlantError(f"plant {self.name}: sample {self.sample}: {what} returned a "
                             f"{type(measurement).__name__}, not a dict of measurements")
        for key in self.required:
            if key not in measurement:
                raise PlantError(f"plant {self.name}: sample {self.sample}: {what} returned "
                                 f"no {key!r} (has {', '.join(map(repr, measurement)) or 'none'})")
        clean = dict(measurement)
        for key in MEASUREMENT_KEYS:
            if key not in clean:
                continue
            value = _number(clean[key])
            if value is None:
                raise PlantError(f"plant {self.name}: sample {self.sample}: {key!r} is "
                                 f"{clean[key]!r}, not a number")
            if not math.isfinite(value):
                raise PlantError(f"plant {self.name}: sample {self.sample}: {key!r} is "
                                 f"{value} (not finite)")
            clean[key] = value
        return clean

    def reset(self) -> dict:
        """Reset the plant and check its first measurement.

        Returns
        -------
        dict of str to float
        """
        self.sample = 0
        return self._check("reset()", self.plant.reset)

    def step(self, voltage_V: float) -> dict:
        """Step the plant and check the measurement.

        Parameters
        ----------
        voltage_V : float
            [V]

        Returns
        -------
        dict of str to float
        """
        self.sample += 1
        return self._check(f"step({voltage_V:.6g})", lambda: self.plant.step(voltage_V))

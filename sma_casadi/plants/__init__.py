"""Plants that are not (only) the controllers' model: the plug-in protocol, variants, a driver.

A plant is made by a factory ``make(sample_time)``; ``reset()`` returns the first
measurement and ``step(voltage_V)`` the measurement after holding the voltage
one sample, both dicts keyed by ``position_mm``, ``temperature_C``,
``current_A`` (those the plant has). See ``docs/plants.md``.

Modules
-------
base
    :class:`Plant` protocol, :class:`PlantError`, :class:`CheckedPlant`.
simulated
    :class:`ModelPlant`: the project's model, smoothed or exact switch.
preisach
    :class:`PreisachPlant`: the model's heat balance with a Preisach hysteresis
    (return-point memory), a structurally different wire.
wrappers
    :class:`Delayed`, :class:`Noisy`, :class:`Quantised`, :class:`ThermalExpansion`,
    :func:`compose`.
loader
    :func:`load_plant` for ``FILE.py:FACTORY`` and ``package.module:FACTORY``.
run
    :func:`run_with_plant`, the closed loop on any plant.
"""

from .base import MEASUREMENT_KEYS, CheckedPlant, Plant, PlantError, PlantFactory
from .loader import PluginFactory, load_plant, plant_source_file
from .preisach import PreisachPlant, hysteron_thresholds, preisach_plant
from .run import run_with_plant
from .simulated import SWITCHES, ModelPlant, model_plant
from .wrappers import Delayed, Noisy, Quantised, ThermalExpansion, compose, layer

__all__ = ["MEASUREMENT_KEYS", "Plant", "PlantFactory", "PlantError", "CheckedPlant",
           "ModelPlant", "model_plant", "SWITCHES", "PreisachPlant", "preisach_plant",
           "hysteron_thresholds", "Delayed", "Noisy", "Quantised",
           "ThermalExpansion", "compose", "layer", "load_plant", "PluginFactory",
           "run_with_plant", "plant_source_file"]

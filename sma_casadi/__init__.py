"""sma-casadi: Shape Memory Alloy wire actuators on CasADi.

The model (:mod:`sma_casadi.model`), parameters and presets
(:mod:`sma_casadi.parameters`), open-loop simulation (:mod:`sma_casadi.simulator`),
controllers (:mod:`sma_casadi.controllers`) and the protocol the closed loop
drives them through (:mod:`sma_casadi.protocols`), closed-loop runs
(:mod:`sma_casadi.closedloop`), benchmarks (:mod:`sma_casadi.bench`),
self-sensing (:mod:`sma_casadi.estimation`) and the CSV data contract
(:mod:`sma_casadi.data`).
"""

from .data import DataError, ExperimentLog, read_log, write_csv
from .model import ModelSettings, SMAModel
from .parameters import (
    PRESETS,
    ParameterError,
    Parameters,
    load_parameters,
    preset,
    resolve_parameters,
    save_parameters,
)
from .simulator import SimulationResult, simulate

#: The package version, its one source (pyproject.toml reads it).
__version__ = "0.1.0"

__all__ = ["DataError", "ExperimentLog", "read_log", "write_csv", "ModelSettings", "SMAModel",
           "PRESETS", "ParameterError", "Parameters", "load_parameters", "preset",
           "resolve_parameters", "save_parameters", "SimulationResult", "simulate"]

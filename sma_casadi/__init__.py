"""sma-casadi: Shape Memory Alloy wire actuators on CasADi.

The model (:mod:`sma_casadi.model`), parameters and presets
(:mod:`sma_casadi.parameters`), open-loop simulation (:mod:`sma_casadi.simulator`),
controllers (:mod:`sma_casadi.controllers`) and the protocol the closed loop
drives them through (:mod:`sma_casadi.protocols`), closed-loop runs
(:mod:`sma_casadi.closedloop`), benchmarks (:mod:`sma_casadi.bench`),
self-sensing (:mod:`sma_casadi.estimation`) and the CSV data contract
(:mod:`sma_casadi.data`).
"""

from importlib import import_module

#: The package version, its one source (pyproject.toml reads it).
__version__ = "0.1.0"

#: Public name -> the module that defines it. Imported on first use (PEP 562), so that
#: ``import sma_casadi.cli`` loads no numpy before the command line has set its
#: BLAS thread count (:mod:`sma_casadi.cli`).
_EXPORTS = {
    "DataError": "data", "ColumnWarning": "data", "ExperimentLog": "data", "read_log": "data",
    "write_csv": "data",
    "ModelSettings": "model", "SMAModel": "model",
    "PRESETS": "parameters", "ParameterError": "parameters", "Parameters": "parameters",
    "load_parameters": "parameters", "preset": "parameters",
    "resolve_parameters": "parameters", "save_parameters": "parameters",
    "SimulationResult": "simulator", "simulate": "simulator",
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sma_casadi' has no attribute {name!r}")
    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_EXPORTS])

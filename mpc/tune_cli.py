"""Former home of ``sma-casadi tune``; the command now lives in :mod:`sma_casadi.cli.tune`."""

from sma_casadi.cli.tune import DEFAULT_REFERENCE, configure, run, settings_from_args

__all__ = ["configure", "run", "settings_from_args", "DEFAULT_REFERENCE"]

"""Former home of ``sma-casadi codegen``; the command now lives in :mod:`sma_casadi.cli.codegen`."""

from sma_casadi.cli.codegen import configure, run

__all__ = ["configure", "run"]

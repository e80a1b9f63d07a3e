"""Former home of ``sma-casadi simulate``; now :mod:`sma_casadi.cli.simulate`."""

from sma_casadi.cli.simulate import configure, run

__all__ = ["configure", "run"]

"""Former home of ``sma-casadi bench``; now :mod:`sma_casadi.cli.bench`."""

from sma_casadi.cli.bench import configure, run

__all__ = ["configure", "run"]

"""Former home of ``sma-casadi fit``; the command now lives in :mod:`sma_casadi.cli.fit`.

Kept so that ``from identification.cli import parse_assignments, parse_bounds`` (used
by ``experiments/synthetic_logs.py``) and ``configure``/``run`` keep working.
"""

from sma_casadi.cli.fit import configure, run
from sma_casadi.cli.options import parse_assignments, parse_bounds

__all__ = ["configure", "run", "parse_assignments", "parse_bounds"]

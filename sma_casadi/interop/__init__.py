"""Bridges to the libraries users already work in: pandas, python-control, do-mpc.

Each adapter lives in its own module and imports its library only when called;
without it, the call fails with one line naming the extra to install
(``pip install sma-casadi[interop]``). Importing this package needs none of them.

- :func:`log_from_dataframe` — a pandas DataFrame with the CSV contract's columns
  → the :class:`~sma_casadi.data.ExperimentLog` the CSV reader returns, with the
  same validation and error messages (:mod:`sma_casadi.interop.dataframes`).
- :func:`to_control` — a discrete python-control ``NonlinearIOSystem`` of the wire,
  and :func:`linearize` / :func:`operating_point` for one-sided linear models on
  either branch of the hysteresis (:mod:`sma_casadi.interop.python_control`).
- :func:`to_dompc_model` — a set-up ``do_mpc.model.Model`` of the wire
  (:mod:`sma_casadi.interop.dompc`).

Results go the other way with ``to_dataframe()`` (:mod:`sma_casadi.frames`).
"""

from .dataframes import log_from_dataframe
from .dompc import to_dompc_model
from .python_control import linearize, operating_point, to_control

__all__ = ["log_from_dataframe", "to_control", "linearize", "operating_point",
           "to_dompc_model"]

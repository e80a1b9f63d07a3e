"""pandas DataFrames of results, and the lazy import of optional libraries.

The runtime core needs only casadi, numpy and matplotlib; pandas, python-control
and do-mpc are the ``interop`` extra (``pip install sma-casadi[interop]``) and are
imported when a function that needs them is called, never at import time.

Every result with named signals has ``to_dataframe()``, with the CSV
contract's column names (units in the names): :class:`DataFrameMixin` for the
results that have ``columns()`` (simulation, closed loop, estimation),
:func:`bench_rows_frame` for a benchmark's rows and :func:`parameter_frame` for
a fit's estimates.
"""

from __future__ import annotations

import importlib
import math
import sys

import numpy as np

__all__ = ["optional_import", "is_dataframe", "dataframe_table", "DataFrameMixin",
           "bench_rows_frame", "parameter_frame", "EXTRA", "DEFAULT_FRAME_NAME"]

#: The optional extra that brings pandas, python-control and do-mpc.
EXTRA = "interop"
#: The source name of a DataFrame without a name (in errors and as the log's name).
DEFAULT_FRAME_NAME = "dataframe"


def optional_import(module: str, feature: str, extra: str = EXTRA):
    """Import an optional library, or fail with one line naming the extra to install.

    Parameters
    ----------
    module : str
        Import name (``"pandas"``, ``"control"``, ``"do_mpc"``).
    feature : str
        What needs it, for the message (e.g. ``"to_dataframe()"``).
    extra : str
        The ``pyproject.toml`` extra that installs it.

    Returns
    -------
    module
        The imported module.

    Raises
    ------
    ImportError
        ``<feature> needs <module>: pip install sma-casadi[<extra>]``.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(f"{feature} needs {module}: pip install sma-casadi[{extra}]"
                          ) from None


def is_dataframe(obj) -> bool:
    """Whether ``obj`` is a pandas DataFrame, without importing pandas.

    Parameters
    ----------
    obj : object

    Returns
    -------
    bool
        False whenever pandas has not been imported (no object can be a DataFrame then).
    """
    pandas = sys.modules.get("pandas")
    return pandas is not None and isinstance(obj, pandas.DataFrame)


def dataframe_table(frame, index_columns=(), name: str | None = None):
    """A DataFrame as the table :func:`sma_casadi.data.log_from_table` validates.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per sample.
    index_columns : collection of str
        Column names that a named index stands for (``df.set_index("time_s")``):
        such an index becomes the first column.
    name : str, optional
        The source's name; default ``frame.attrs["name"]`` or :data:`DEFAULT_FRAME_NAME`.

    Returns
    -------
    (source, header, rows, meta)
        The name; the column names (stripped text); ``(index label, cells)`` per row,
        missing cells (NaN, None, ``pd.NA``, ``NaT``) as NaN; ``attrs`` as text.

    Raises
    ------
    ImportError
        Without pandas.
    """
    pd = _pandas("a log from a DataFrame")
    source = str(name or frame.attrs.get("name") or DEFAULT_FRAME_NAME)
    if frame.index.name in index_columns and frame.index.name not in frame.columns:
        frame = frame.reset_index()
    header = [str(c).strip() for c in frame.columns]
    meta = {str(k): str(v) for k, v in frame.attrs.items()}
    cells = []
    for position in range(frame.shape[1]):
        column = frame.iloc[:, position]
        values = column.to_numpy(dtype=object, copy=True)
        values[np.asarray(pd.isna(column), dtype=bool)] = math.nan
        cells.append(values)
    rows = zip(frame.index, zip(*cells, strict=True), strict=True)
    return source, header, rows, meta


def _pandas(feature: str):
    return optional_import("pandas", feature)


class DataFrameMixin:
    """``to_dataframe()`` for results whose ``columns()`` names their signals."""

    def to_dataframe(self):
        """The signals as a DataFrame, one column per ``columns()`` entry (CSV names).

        Returns
        -------
        pandas.DataFrame
            Columns in the order of :meth:`columns` (the order ``to_csv`` writes),
            a default integer index.

        Raises
        ------
        ImportError
            Without pandas (``pip install sma-casadi[interop]``).
        """
        pd = _pandas(f"{type(self).__name__}.to_dataframe()")
        return pd.DataFrame(self.columns())


def bench_rows_frame(result):
    """A benchmark's rows as a DataFrame, one row per (controller, frequency).

    Parameters
    ----------
    result : sma_casadi.bench.BenchResult
        Its ``rows`` (:class:`~sma_casadi.bench.BenchRow`).

    Returns
    -------
    pandas.DataFrame
        The BENCH.json row keys as columns, ``solve_time_ms`` flattened into
        ``solve_time_median_ms``, ``solve_time_p99_ms``, ``solve_time_max_ms``.
    """
    pd = _pandas("BenchResult.to_dataframe()")
    records = []
    for row in result.rows:
        record = dict(row.to_dict())
        for key, value in record.pop("solve_time_ms").items():
            record[f"solve_time_{key}_ms"] = value
        records.append(record)
    return pd.DataFrame.from_records(records)


def parameter_frame(result):
    """A fit's estimated parameters as a DataFrame indexed by parameter name.

    Parameters
    ----------
    result : identification.FitResult
        Its ``estimate``, ``start``, ``values``, ``std``, ``ci95()`` and ``at_bound``.

    Returns
    -------
    pandas.DataFrame
        Columns ``value, std, ci95_low, ci95_high, start, at_bound`` (SI units,
        temperatures in °C, as in parameter files); NaN where the data cannot
        determine a parameter.
    """
    pd = _pandas("FitResult.to_dataframe()")
    ci = result.ci95()
    rows = {}
    for name in result.estimate:
        low, high = ci[name] if ci[name] is not None else (math.nan, math.nan)
        rows[name] = {"value": float(result.values[name]), "std": float(result.std[name]),
                      "ci95_low": float(low), "ci95_high": float(high),
                      "start": float(result.start[name]),
                      "at_bound": bool(result.at_bound[name])}
    frame = pd.DataFrame.from_dict(rows, orient="index",
                                   columns=["value", "std", "ci95_low", "ci95_high", "start",
                                            "at_bound"])
    frame.index.name = "parameter"
    return frame

"""pandas DataFrames as experiment logs, validated exactly as CSV files are."""

from __future__ import annotations

import math

import numpy as np

from ..data import KNOWN_COLUMNS, ExperimentLog, log_from_table
from ..errors import InputError
from ..frames import is_dataframe, optional_import

__all__ = ["log_from_dataframe", "DEFAULT_NAME"]

#: The source name of a DataFrame without a ``name`` (in errors and as the log's name).
DEFAULT_NAME = "dataframe"


def log_from_dataframe(frame, supply: float | None = None, name: str | None = None,
                       require_measurement: bool = False) -> ExperimentLog:
    """The :class:`~sma_casadi.data.ExperimentLog` of a DataFrame with the CSV contract's columns.

    The same checks and one-line :class:`~sma_casadi.data.DataError` messages as
    :func:`~sma_casadi.data.read_log` (both call
    :func:`~sma_casadi.data.log_from_table`): required columns, duplicate
    columns, numbers, strictly increasing time, the input in every row, duty in
    [0, 1] with a supply. A row is named by its index label, a missing cell is
    NaN / None / ``pd.NA``, and text cells are parsed as the CSV reader parses them.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per sample; columns ``time_s``, ``voltage_V`` (or ``duty``) and
        the measured channels (``position_mm``, ``temperature_C``, …). A
        ``time_s`` index (``df.set_index("time_s")``) counts as the column.
        ``frame.attrs`` plays the role of the ``# key: value`` comment lines
        (e.g. ``frame.attrs["supply_V"] = 24``).
    supply : float, optional
        PWM supply voltage [V] for a ``duty`` column; overrides ``attrs["supply_V"]``.
    name : str, optional
        Names the log (``log.name``, the fit's experiment label) and its errors;
        default ``frame.attrs["name"]`` or ``"dataframe"``.
    require_measurement : bool
        Raise if no measured channel is present (what ``fit`` requires).

    Returns
    -------
    ExperimentLog
        ``path`` is ``Path(name)``.

    Raises
    ------
    DataError
        One line naming the DataFrame, row and column.
    InputError
        If ``frame`` is not a DataFrame.
    ImportError
        Without pandas (``pip install sma-casadi[interop]``).
    """
    pd = optional_import("pandas", "log_from_dataframe()")
    if not is_dataframe(frame):
        raise InputError(f"log_from_dataframe: expected a pandas DataFrame, got "
                         f"{type(frame).__name__}")
    source = str(name or frame.attrs.get("name") or DEFAULT_NAME)
    if frame.index.name in KNOWN_COLUMNS and frame.index.name not in frame.columns:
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
    return log_from_table(source, header, rows, meta, supply=supply,
                          require_measurement=require_measurement)

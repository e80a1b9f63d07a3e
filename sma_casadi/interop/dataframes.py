"""pandas DataFrames as experiment logs, validated exactly as CSV files are."""

from __future__ import annotations

from ..data import ExperimentLog

__all__ = ["log_from_dataframe"]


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
    return ExperimentLog.from_dataframe(frame, supply=supply, name=name,
                                        require_measurement=require_measurement)

"""Experiment logs: the CSV data contract of DESIGN.md, and atomic file writing.

One file per experiment, one row per sample, a header row with units in the
column names, ``#`` comment lines (``# key: value``) allowed before the header:
``# supply_V: 24`` (the PWM supply of a ``duty`` column) and
``# initial_temperature_C: 31.5`` (the wire's temperature at the first sample,
:attr:`ExperimentLog.initial_temperature`) are understood.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ColumnWarning, InputError, did_you_mean
from .frames import dataframe_table, is_dataframe, optional_import

__all__ = ["DataError", "ExperimentLog", "read_log", "load_logs", "log_from_table", "write_csv",
           "atomic_write", "atomic_write_text", "new_file_mode", "write_error", "write_json",
           "non_finite_key", "finite_document", "json_text", "unknown_columns_message",
           "ColumnWarning", "MEASUREMENT_COLUMNS", "KNOWN_COLUMNS"]

#: Measured channels a log may carry, in the order the fit uses them.
MEASUREMENT_COLUMNS = ("temperature_C", "resistance_ohm", "position_mm", "current_A")
KNOWN_COLUMNS = ("time_s", "voltage_V", "duty", "martensite_fraction", *MEASUREMENT_COLUMNS)
#: Columns of the project's own outputs that a log read back from them carries and the
#: reader does not use (a bench trajectory's reference): ignored without a warning.
OUTPUT_ONLY_COLUMNS = ("reference_mm",)
#: ``# key: value`` comments the reader interprets (each may appear once in a log).
READ_COMMENTS = ("initial_temperature_C", "supply_V")


class DataError(InputError):
    """Bad input data; ``str(err)`` is one line naming the file, row and column.

    Parameters
    ----------
    path : str or Path
        The file.
    message : str
        What is wrong, one line.
    row : int, optional
        Line number in the file (1-based, comment lines counted).
    column : str, optional
        Column name.
    """

    def __init__(self, path, message: str, row: int | None = None, column: str | None = None):
        where = str(path)
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column {column}"
        super().__init__(f"{where}: {message}")


@dataclass
class ExperimentLog:
    """One experiment read from a CSV log.

    Attributes
    ----------
    path : Path
        Where it was read from.
    time : ndarray
        Sample times [s], strictly increasing.
    voltage : ndarray
        Heating-equivalent voltage [V] held from ``time[k]`` to ``time[k+1]``;
        from a ``duty`` column this is ``supply·√duty`` (same mean power).
    channels : dict of str to ndarray
        Measured channels present (``temperature_C``, ``position_mm``, …), NaN where a
        cell was empty.
    meta : dict of str to str
        ``# key: value`` comment lines.
    ignored_columns : list of str
        Columns not read: those not in the contract (a :class:`ColumnWarning` when
        the log is read, :func:`unknown_columns_message`) and, with both
        ``voltage_V`` and ``duty``, ``duty`` (``voltage_V`` is the input; giving a
        supply too is an error).
    initial_temperature : float or None
        The wire's temperature at the first sample [°C] from a
        ``# initial_temperature_C: 31.5`` comment line, None without one.
    """

    path: Path
    time: np.ndarray
    voltage: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    ignored_columns: list[str] = field(default_factory=list)
    initial_temperature: float | None = None

    @property
    def n_samples(self) -> int:
        """Number of rows."""
        return len(self.time)

    @property
    def name(self) -> str:
        """File stem, used to label per-experiment results."""
        return self.path.stem

    def first_measured(self, channel: str) -> float | None:
        """The first finite sample of a measured channel (a log's measured start).

        Parameters
        ----------
        channel : str
            E.g. ``"temperature_C"``.

        Returns
        -------
        float or None
            None when the log lacks the channel or has no finite sample of it.
        """
        values = self.channels.get(channel)
        if values is None:
            return None
        finite = np.flatnonzero(np.isfinite(values))
        return float(values[finite[0]]) if len(finite) else None

    def start_temperature(self) -> tuple[float, str] | None:
        """The wire's temperature at the first sample the log gives, and where from.

        The one rule of ``simulate``, ``fit``, validation and ``estimate``: the
        ``# initial_temperature_C:`` comment (:attr:`initial_temperature`), else the
        first measured ``temperature_C`` sample; None without either (callers then
        start at the ambient).

        Returns
        -------
        (float, str) or None
            T0 [°C] and its source, ``"initial_temperature_C"`` or
            ``"first temperature_C sample"``.
        """
        if self.initial_temperature is not None:
            return float(self.initial_temperature), "initial_temperature_C"
        first = self.first_measured("temperature_C")
        return None if first is None else (first, "first temperature_C sample")

    @classmethod
    def from_dataframe(cls, frame, supply: float | None = None, name: str | None = None,
                       require_measurement: bool = False) -> ExperimentLog:
        """A log from a pandas DataFrame, validated as the CSV reader validates files.

        See :func:`sma_casadi.interop.log_from_dataframe` (needs pandas:
        ``pip install sma-casadi[interop]``).

        Parameters
        ----------
        frame : pandas.DataFrame
            The CSV contract's columns, one row per sample; ``frame.attrs`` holds
            what a file's ``# key: value`` lines would (e.g. ``supply_V``).
        supply : float, optional
            PWM supply voltage [V] for a ``duty`` column.
        name : str, optional
            The log's name, used in errors (default ``attrs["name"]`` or ``dataframe``).
        require_measurement : bool
            Raise if no measured channel is present.

        Returns
        -------
        ExperimentLog

        Raises
        ------
        InputError
            If ``frame`` is not a pandas DataFrame; :class:`DataError` for its content.

        Warns
        -----
        ColumnWarning
            For columns outside the contract (a misspelled ``postion_mm``), not read.
        """
        if not is_dataframe(frame):
            optional_import("pandas", "ExperimentLog.from_dataframe()")
            raise InputError(f"a log from a DataFrame: expected a pandas DataFrame, got "
                             f"{type(frame).__name__}")
        source, header, rows, meta = dataframe_table(frame, KNOWN_COLUMNS, name)
        return log_from_table(source, header, rows, meta, supply=supply,
                              require_measurement=require_measurement, from_dataframe=True)


def _parse_float(text, path, row, column: str) -> float:
    """A cell as a float: text (a CSV field) or a number (a DataFrame cell); NaN if empty."""
    if text is None:
        return math.nan
    if not isinstance(text, str):
        try:
            value = float(text)
        except (TypeError, ValueError):
            value = None
        text = str(text)
    else:
        text = text.strip()
        if text == "":
            return math.nan
        try:
            value = float(text)
        except ValueError:
            value = None
    if value is None:
        raise DataError(path, f"{text!r} is not a number", row, column)
    if math.isinf(value):
        raise DataError(path, f"{text!r} is not a finite number", row, column)
    return value


def read_log(path: str | Path, supply: float | None = None,
             require_measurement: bool = False) -> ExperimentLog:
    """Read an experiment log following the CSV data contract.

    Parameters
    ----------
    path : str, Path or pandas.DataFrame
        The CSV file, or a DataFrame with the same columns
        (:meth:`ExperimentLog.from_dataframe`).
    supply : float, optional
        PWM supply voltage [V] for logs with a ``duty`` column; overrides a
        ``# supply_V:`` comment line.
    require_measurement : bool
        Raise if no measured channel (temperature, resistance, position, current) is present.

    Returns
    -------
    ExperimentLog

    Raises
    ------
    DataError
        With a one-line message naming the file, row and column.

    Warns
    -----
    ColumnWarning
        For columns outside the contract (a misspelled ``postion_mm``), not read:
        one line naming them, with the known name a typo probably meant.
    """
    if is_dataframe(path):
        return ExperimentLog.from_dataframe(path, supply, require_measurement=require_measurement)
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file not found")
    try:
        # utf-8-sig: spreadsheets often start CSV files with a byte-order mark.
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise DataError(path, "not a text (UTF-8) CSV file") from None
    lines = text.splitlines()
    meta: dict[str, str] = {}
    meta_line: dict[str, int] = {}
    header_row = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith("#"):
            key, sep, value = stripped.lstrip("#").partition(":")
            key = key.strip()
            if sep and key in READ_COMMENTS and key in meta:
                raise DataError(path, f"a second '# {key}:' comment ({value.strip()!r}; line "
                                f"{meta_line[key]} gives {meta[key]!r}): keep one", i + 1)
            if sep:
                meta[key], meta_line[key] = value.strip(), i + 1
            continue
        if stripped == "":
            continue
        header_row = i
        break
    if header_row is None:
        raise DataError(path, "empty file: expected a header row with time_s and voltage_V")
    reader = csv.reader(io.StringIO("\n".join(lines[header_row:])))
    header = [h.strip() for h in next(reader)]
    header_line = header_row + 1

    def rows():
        for offset, fields_ in enumerate(reader, start=1):
            row = header_line + offset
            if not fields_ or all(f.strip() == "" for f in fields_):
                continue
            if fields_[0].lstrip().startswith("#"):
                continue
            if len(fields_) != len(header):
                # Name the first column without a cell, or the first cell without a column.
                column = (header[len(fields_)] if len(fields_) < len(header)
                          else f"{len(header) + 1} (not in the header)")
                raise DataError(path, f"expected {len(header)} fields, found {len(fields_)}",
                                row, column)
            yield row, fields_

    return log_from_table(path, header, rows(), meta, supply=supply,
                          require_measurement=require_measurement, header_line=header_line)


def unknown_columns_message(source, ignored) -> str | None:
    """The one line naming a log's columns outside the contract, or None when it has none.

    ``LOG: ignored column(s) postion_mm (did you mean position_mm?); known: time_s, ...``:
    what :func:`read_log` warns (:class:`ColumnWarning`) and the CLI prints after
    ``warning:``. Known columns that are not used (``duty`` beside ``voltage_V``)
    are not named.

    Parameters
    ----------
    source : str or Path
        The log (its file or DataFrame name).
    ignored : sequence of str
        Its ignored columns (:attr:`ExperimentLog.ignored_columns`).

    Returns
    -------
    str or None
    """
    unknown = [c for c in ignored if c not in KNOWN_COLUMNS + OUTPUT_ONLY_COLUMNS]
    if not unknown:
        return None
    names = ", ".join(f"{c}{did_you_mean(c, KNOWN_COLUMNS)}" for c in unknown)
    return f"{source}: ignored column(s) {names}; known: {', '.join(KNOWN_COLUMNS)}"


def _meta_name(key: str, from_dataframe: bool) -> str:
    """How a ``# key: value`` entry is named in errors: ``key comment`` or ``attrs['key']``."""
    return f"attrs[{key!r}]" if from_dataframe else f"{key} comment"


def log_from_table(source, header, rows, meta: dict, supply: float | None = None,
                   require_measurement: bool = False, header_line: int | None = None,
                   from_dataframe: bool = False) -> ExperimentLog:
    """Validate a table of cells against the data contract and build its log.

    The one home of the contract's column and row checks, shared by the CSV
    reader (:func:`read_log`) and the DataFrame adapter
    (:func:`sma_casadi.interop.log_from_dataframe`).

    Parameters
    ----------
    source : str or Path
        Where the table comes from, named by every error (the file, or a DataFrame's name).
    header : list of str
        Column names, stripped.
    rows : iterable of (row, cells)
        Each data row with its label (the file's line number, or the DataFrame's
        index label) and one cell per column: text (empty = missing) or a number
        (NaN = missing).
    meta : dict of str to str
        ``# key: value`` comment lines (a DataFrame's ``attrs``).
    supply : float, optional
        PWM supply voltage [V] for a ``duty`` column; overrides ``meta["supply_V"]``.
    require_measurement : bool
        Raise if no measured channel is present.
    header_line : int, optional
        The header's line number, named by header errors (None: none named).
    from_dataframe : bool
        The table is a DataFrame's: errors name ``attrs["supply_V"]`` and the
        ``supply`` argument instead of comment lines and ``--supply``.

    Returns
    -------
    ExperimentLog
        With ``path = Path(source)``.

    Raises
    ------
    DataError
        With a one-line message naming the source, row and column.

    Warns
    -----
    ColumnWarning
        Once the table is valid, for columns outside the contract
        (:func:`unknown_columns_message`).
    """
    path = source
    if "time_s" not in header:
        hint = ("; its one cell holds spaces, tabs or semicolons: the columns are "
                "comma-separated (temperature_C, strain or position_mm without time_s "
                "for a quasi-static loop)"
                if len(header) == 1 and any(c in header[0] for c in " \t;") else "")
        raise DataError(path, "required column missing (header has: "
                        + ", ".join(header) + ")" + hint, header_line, "time_s")
    if "voltage_V" not in header and "duty" not in header:
        raise DataError(path, "required column missing (or give duty with a supply)",
                        header_line, "voltage_V")
    for name in header:
        if header.count(name) > 1:
            raise DataError(path, "column appears twice", header_line, name)
    used = [h for h in header if h in KNOWN_COLUMNS]
    ignored = [h for h in header if h not in KNOWN_COLUMNS]
    values: dict[str, list[float]] = {h: [] for h in used}
    row_numbers = []
    for row, fields_ in rows:
        for name, cell in zip(header, fields_, strict=True):
            if name in values:
                values[name].append(_parse_float(cell, path, row, name))
        row_numbers.append(row)
    if not row_numbers:
        raise DataError(path, "header only: no data rows",
                        None if header_line is None else header_line + 1)
    time = np.asarray(values["time_s"])
    for k, t in enumerate(time):
        if math.isnan(t):
            raise DataError(path, "time is missing or NaN", row_numbers[k], "time_s")
        if k and t <= time[k - 1]:
            raise DataError(path, f"time must be strictly increasing ({t} after {time[k - 1]})",
                            row_numbers[k], "time_s")
    input_column = "voltage_V" if "voltage_V" in values else "duty"
    if input_column == "voltage_V" and "duty" in values:
        # Documented precedence: the voltage column is the input, duty is ignored (and
        # listed); a supply given too would be silently unused, so it is refused.
        if supply is not None:
            given = "supply=" if from_dataframe else "--supply"
            raise DataError(path, "both voltage_V and duty: voltage_V is the input, so the "
                            f"supply ({given}) would be unused; drop one column or the supply",
                            header_line, "duty")
        ignored = [*ignored, "duty"]
    raw_input = np.asarray(values[input_column])
    for k, u in enumerate(raw_input):
        if math.isnan(u):
            raise DataError(path, "the input is required in every row", row_numbers[k],
                            input_column)
        if input_column == "duty" and not 0.0 <= u <= 1.0:
            raise DataError(path, f"duty {u} outside [0, 1]", row_numbers[k], "duty")
    if input_column == "duty":
        if supply is None:
            if "supply_V" not in meta:
                how = ("set frame.attrs['supply_V'] = 24 or pass supply=24" if from_dataframe
                       else "add a '# supply_V: 24' line or pass --supply")
                raise DataError(path, f"duty given but no supply voltage: {how}",
                                header_line, "duty")
            try:
                supply = float(meta["supply_V"])
            except ValueError:
                supply = math.nan
            if not (math.isfinite(supply) and supply > 0):
                raise DataError(path, f"{_meta_name('supply_V', from_dataframe)} "
                                f"{meta['supply_V']!r}: expected a positive finite number [V]")
        voltage = supply * np.sqrt(raw_input)
    else:
        voltage = raw_input
    channels = {name: np.asarray(values[name]) for name in MEASUREMENT_COLUMNS if name in values}
    if require_measurement and not any(np.isfinite(c).any() for c in channels.values()):
        raise DataError(path, "no measured channel: need one of " + ", ".join(MEASUREMENT_COLUMNS),
                        header_line)
    log = ExperimentLog(path=Path(path), time=time, voltage=voltage, channels=channels,
                        meta=meta, ignored_columns=ignored,
                        initial_temperature=_initial_temperature(path, meta, header_line,
                                                                 from_dataframe))
    message = unknown_columns_message(path, ignored)
    if message is not None:
        warnings.warn(message, ColumnWarning, stacklevel=_caller_stacklevel())
    return log


#: Top-level packages of the project: a warning points past their frames.
_PROJECT_PACKAGES = ("sma_casadi", "identification", "mpc")


def _caller_stacklevel() -> int:
    """The ``stacklevel`` (from the calling function) of the first frame outside the project.

    So a warning names the user's line that read the log, not the reader's internals.
    """
    frame, level = sys._getframe(1), 1
    while frame is not None and _module_package(frame) in _PROJECT_PACKAGES:
        frame, level = frame.f_back, level + 1
    return level


def _module_package(frame) -> str:
    """The top-level package of a frame's module (``sma_casadi`` for ``sma_casadi.data``)."""
    return str(frame.f_globals.get("__name__", "")).partition(".")[0]


def _initial_temperature(path, meta: dict, header_line,
                         from_dataframe: bool = False) -> float | None:
    """The ``# initial_temperature_C:`` comment (``attrs`` entry) as a float (None without)."""
    text = meta.get("initial_temperature_C")
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < -273.15:
        raise DataError(path, f"{_meta_name('initial_temperature_C', from_dataframe)} "
                        f"{text!r} is not a temperature (a finite number of °C)",
                        None if header_line is None else 1)
    return value


def load_logs(logs, supply: float | None = None) -> list[ExperimentLog]:
    """Read logs given as paths (or pass :class:`ExperimentLog` objects through).

    Each path is read with ``read_log(path, supply, require_measurement=True)``.

    Parameters
    ----------
    logs : str, Path, ExperimentLog, pandas.DataFrame or iterable of them
        One log or several (a DataFrame is read like a CSV file).
    supply : float, optional
        PWM supply voltage [V] for logs with a ``duty`` column.

    Returns
    -------
    list of ExperimentLog
    """
    if isinstance(logs, str | Path | ExperimentLog) or is_dataframe(logs):
        logs = [logs]
    out = []
    for log in logs:
        out.append(log if isinstance(log, ExperimentLog)
                   else read_log(log, supply=supply, require_measurement=True))
    return out


def atomic_write(path: str | Path, write) -> Path:
    """Write ``path`` through a temporary sibling and a rename (never half-written).

    The one writer of the package's files: text (:func:`atomic_write_text`) and
    figures (:func:`sma_casadi.graphics.save_figure`) go through it. An error of the
    file system that names no file (a full disk fails the write or the close, not the
    open) is raised naming ``path``.

    Parameters
    ----------
    path : str or Path
        The destination; missing directories are created.
    write : callable
        ``write(temporary: str)`` writes the whole content to that path.

    Returns
    -------
    Path

    Raises
    ------
    OSError
        What the file system raised, naming ``path`` when it named no file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A short prefix: a legal 255-character name must still leave room for the suffixes.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name[:64]}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, new_file_mode(path))
        os.replace(tmp, path)
    except OSError as err:
        if err.filename is None:
            raise OSError(err.errno, err.strerror or str(err), str(path)) from None
        raise
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write text to ``path`` through a temporary file and a rename (:func:`atomic_write`).

    Parameters
    ----------
    path : str or Path
    text : str

    Returns
    -------
    Path
    """
    def write(temporary):
        with open(temporary, "w") as handle:
            handle.write(text)

    return atomic_write(path, write)


def new_file_mode(path: str | Path) -> int:
    """Permissions for a file written through a temporary file.

    ``mkstemp`` creates files readable by their owner only; an output file should
    get the mode an ordinary ``open(path, "w")`` would give it.

    Parameters
    ----------
    path : str or Path
        The destination; if it exists, its current mode is kept.

    Returns
    -------
    int
    """
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def write_error(err: OSError):
    """An :class:`InputError` for an output file that cannot be written.

    Parameters
    ----------
    err : OSError
        What the file system said.

    Returns
    -------
    InputError
        One line: ``cannot write <file>: <reason>``.
    """
    where = err.filename if err.filename is not None else "output file"
    return InputError(f"cannot write {where}: {err.strerror or err}")


def write_csv(path: str | Path, columns: dict[str, np.ndarray], comments: dict | None = None,
              ) -> Path:
    """Write named columns as a contract CSV (atomically).

    Parameters
    ----------
    path : str or Path
    columns : dict of str to array
        Equal-length columns, written in the given order; NaN becomes an empty cell,
        ±infinity is refused (:class:`InputError`).
    comments : dict, optional
        Written first as ``# key: value`` lines.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If the columns have different lengths.
    InputError
        If a column holds a non-finite value (naming the column and the row).
    """
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float).ravel() for n in names]
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        raise ValueError(f"columns have different lengths: {sorted(lengths)}")
    for name, array in zip(names, arrays, strict=True):
        if np.isinf(array).any():
            row = int(np.argmax(np.isinf(array)))
            raise InputError(f"cannot write {path}: column {name}, data row {row + 1}: "
                             f"non-finite value {array[row]}")
    out = io.StringIO()
    for key, value in (comments or {}).items():
        out.write(f"# {key}: {value}\n")
    out.write(",".join(names) + "\n")
    for row in zip(*arrays, strict=True):
        out.write(",".join("" if math.isnan(v) else repr(float(v)) for v in row) + "\n")
    return atomic_write_text(path, out.getvalue())


def write_json(path: str | Path, document) -> Path:
    """Write a JSON document atomically, refusing NaN and infinity (JSON has neither).

    Parameters
    ----------
    path : str or Path
    document : object
        Dicts, lists, strings, finite numbers, booleans and None.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        One line naming the file, if ``document`` holds a non-finite number.
    """
    where = non_finite_key(document)
    if where is not None:
        raise InputError(f"cannot write {path}: non-finite value at {where}")
    return atomic_write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")


def finite_or_none(value) -> float | None:
    """A number for a JSON document: ``float(value)``, or None when it is None, NaN or ±inf.

    Parameters
    ----------
    value : float or None

    Returns
    -------
    float or None

    Examples
    --------
    >>> finite_or_none(2), finite_or_none(float("nan")), finite_or_none(None)
    (2.0, None, None)
    """
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def non_finite_key(document) -> str | None:
    """Where a JSON-like document holds NaN or ±infinity (``"rows[0].rmse_mm"``), or None.

    Parameters
    ----------
    document : object
        Dicts, lists and scalars.

    Returns
    -------
    str or None
    """
    stack = [(document, "")]
    while stack:
        item, key = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return f"{key or 'top level'} ({item})"
        if isinstance(item, dict):
            stack.extend((v, f"{key}.{k}" if key else str(k)) for k, v in item.items())
        elif isinstance(item, (list, tuple)):
            stack.extend((v, f"{key}[{i}]") for i, v in enumerate(item))
    return None


def finite_document(document):
    """A copy of a JSON-like document with every NaN and ±infinity as None (JSON's null).

    For result documents of scripts, where a number that is not finite (a failed
    run's RMSE, the std of an undetermined parameter) means "none"; the contract
    files go through :func:`write_json`, which refuses them instead.

    Parameters
    ----------
    document : object
        Dicts, lists, tuples and scalars (numpy scalars and arrays as their values).

    Returns
    -------
    object
        The same structure (tuples and arrays as lists), every float finite or None.

    Examples
    --------
    >>> finite_document({"rmse_mm": float("nan"), "rows": [1.0, float("inf"), "x"]})
    {'rmse_mm': None, 'rows': [1.0, None, 'x']}
    """
    if isinstance(document, dict):
        return {k: finite_document(v) for k, v in document.items()}
    if isinstance(document, (list, tuple)):
        return [finite_document(v) for v in document]
    if isinstance(document, np.ndarray):
        return finite_document(document.tolist())
    if isinstance(document, (float, np.floating)):
        return finite_or_none(document)
    if isinstance(document, np.integer):
        return int(document)
    if isinstance(document, np.bool_):
        return bool(document)
    return document


def json_text(document, indent: int | None = 2) -> str:
    """Strict JSON text of a document, non-finite numbers as null, with a final newline.

    Parameters
    ----------
    document : object
        As :func:`finite_document` takes it.
    indent : int or None
        As :func:`json.dumps`'s.

    Returns
    -------
    str
        Text every JSON parser reads (no ``NaN`` or ``Infinity`` tokens).
    """
    return json.dumps(finite_document(document), indent=indent, allow_nan=False) + "\n"

"""Options shared by the subcommands, and the one validation layer for numeric options.

- model parameters: ``--preset`` (choices: the presets), ``--params``, ``--set``;
- controller limits: ``--vmax``, ``--tmax``, ``--sample-time`` → one
  :class:`~sma_casadi.controllers.ControllerLimits` (:func:`limits_from_args`);
- the iteration limit, ``--max-iter`` in every subcommand (:func:`add_iteration_option`);
- numbers: :func:`number` is the ``type=`` of every numeric option: finite, in its
  range, or a one-line usage error naming the option and the range;
- bounded work: :func:`check_work` refuses a run of more than :data:`MAX_SAMPLES`
  samples (or integration steps) up front, naming the options that set it.
  The bound can be raised with the environment variable ``SMA_CASADI_MAX_SAMPLES``
  (the three live in :mod:`sma_casadi.limits`, also used by the integrators).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from ..errors import InputError
from ..limits import MAX_SAMPLES, check_work, max_samples

__all__ = ["Parser", "HelpFormatter", "add_parameter_options", "parameters_from_args",
           "add_limit_options", "limits_from_args", "add_iteration_option", "number",
           "integer", "MAX_SAMPLES", "MAX_VOLTAGE", "max_samples", "check_work",
           "integration_steps", "check_log", "log_start_temperature", "notice_ignored_columns",
           "parse_assignments", "parse_bounds", "parse_list", "check_needs"]

#: Largest voltage any option or log may ask for [V], whatever the wire: 25× the paper's
#: 10 V supply. The wire's own bound is tighter: :func:`sma_casadi.stepsize.check_voltage`
#: refuses a voltage whose steady state would pass 1300 °C (198.6 V on ``paper``,
#: 62.8 V on ``flexinol_381um``), and the RK4 step shortens where the power needs it.
MAX_VOLTAGE = 250.0


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default and accepted range after its help; the epilog kept as written."""

    def _get_help_string(self, action):
        help_ = action.help or ""
        notes = []
        default = action.default
        if ("(default" not in help_ and default not in (None, False, [], argparse.SUPPRESS)
                and action.option_strings and action.nargs != 0):
            notes.append(f"default: {default}")
        expected = getattr(action.type, "expected", None)
        if expected:
            notes.append(expected.removeprefix("a ").removeprefix("an "))
        notes = "; ".join(notes).replace("%", "%%")   # the help is a %-format string
        return f"{help_} ({notes})" if notes else help_


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are :class:`InputError` (one line, exit 2).

    Parameters
    ----------
    *args, **kwargs
        As :class:`argparse.ArgumentParser`.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        """Raise the usage error as an :class:`InputError`.

        Parameters
        ----------
        message : str

        Raises
        ------
        InputError
            Always: ``"<prog>: <message>"`` instead of argparse's exit.
        """
        raise InputError(f"{self.prog}: {message}")


# ---------------------------------------------------------------------- numbers


def _range_text(lo, hi, lo_open, hi_open, unit):
    unit = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{unit}"
    if lo is not None:
        return f"{'>' if lo_open else '≥'} {lo:g}{unit}"
    if hi is not None:
        return f"{'<' if hi_open else '≤'} {hi:g}{unit}"
    return ""


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, unit=""):
    """An argparse ``type=``: a finite float in a range, else a one-line usage error.

    Parameters
    ----------
    lo, hi : float, optional
        Bounds (None: unbounded on that side).
    lo_open, hi_open : bool
        Exclude the bound itself.
    unit : str
        For the message.

    Returns
    -------
    callable
        ``str -> float``; raises :class:`argparse.ArgumentTypeError` (argparse adds
        the option's name).
    """
    if lo == 0 and lo_open:
        expected = " ".join(filter(None, ["a positive finite number",
                                          _range_text(None, hi, False, hi_open, unit)]))
    else:
        expected = " ".join(filter(None, ["a finite number",
                                          _range_text(lo, hi, lo_open, hi_open, unit)]))

    def convert(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}") from None
        bad = (not math.isfinite(value)
               or (lo is not None and (value <= lo if lo_open else value < lo))
               or (hi is not None and (value >= hi if hi_open else value > hi)))
        if bad:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}")
        return value

    convert.__name__ = "number"
    convert.expected = expected
    return convert


def integer(lo=None, hi=None):
    """An argparse ``type=``: an integer in ``[lo, hi]``, else a one-line usage error.

    Parameters
    ----------
    lo, hi : int, optional

    Returns
    -------
    callable
    """
    expected = " ".join(filter(None, ["an integer", _range_text(lo, hi, False, False, "")]))

    def convert(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}")
        return value

    convert.__name__ = "integer"
    convert.expected = expected
    return convert


def integration_steps(time, max_step: float) -> float:
    """RK4 steps a simulation on the grid ``time`` takes with steps ≤ ``max_step``.

    Parameters
    ----------
    time : array_like
    max_step : float

    Returns
    -------
    float
    """
    from ..stepsize import step_count

    return float(step_count(np.diff(np.asarray(time, dtype=float)), max_step).sum())


def check_log(log, max_step: float) -> None:
    """Bounded work and a bounded input for a log: its RK4 steps and its voltage.

    Parameters
    ----------
    log : ExperimentLog
    max_step : float
        The integrator's longest step [s].

    Raises
    ------
    InputError
    """
    voltage = np.abs(np.asarray(log.voltage, dtype=float))
    if len(voltage) and not voltage.max() <= MAX_VOLTAGE:
        k = int(np.argmax(~(voltage <= MAX_VOLTAGE)))
        raise InputError(f"{log.path}: voltage {log.voltage[k]:g} V at time {log.time[k]:g} s"
                         f" outside ±{MAX_VOLTAGE:g} V")
    steps = integration_steps(log.time, max_step)
    check_work(steps, f"{log.path}: {log.time[-1] - log.time[0]:.3g} s at RK4 steps ≤ "
               f"{max_step:g} s", "split the log or remove its long gaps")


def log_start_temperature(args, log) -> tuple[float, str] | None:
    """A log's initial temperature for ``simulate`` and ``estimate``, and where from.

    The order of ``fit``'s validation: ``--initial-temperature``, else the log's
    ``# initial_temperature_C:`` comment, else the ``--params`` FIT.json's estimated
    T0 of a log of the same name, else the log's first ``temperature_C`` sample
    (:meth:`~sma_casadi.data.ExperimentLog.start_temperature`).

    Parameters
    ----------
    args : argparse.Namespace
        Its ``initial_temperature`` and ``params``.
    log : ExperimentLog

    Returns
    -------
    (float, str) or None
        T0 [°C] and its source for the summary line; None: none given (callers start
        at the ambient).

    Raises
    ------
    ParameterError
        A FIT.json whose estimated initial temperature is not a number.
    """
    from ..parameters import fit_initial_temperatures

    if args.initial_temperature is not None:
        return float(args.initial_temperature), "--initial-temperature"
    start = log.start_temperature()
    if start is not None and log.initial_temperature is not None:
        return start[0], f"{log.path} {start[1]}"
    fitted = fit_initial_temperatures(args.params).get(log.name) if args.params else None
    if fitted is not None:
        return fitted, f"{args.params}: the fit's estimate for {log.name}"
    return None if start is None else (start[0], f"{log.path} {start[1]}")


def notice_ignored_columns(log, quiet: bool = False) -> None:
    """Report, on stderr, the columns of a log that are not read.

    A column whose name is not in the contract (:data:`~sma_casadi.data.KNOWN_COLUMNS`,
    often a typo such as ``postion_mm``) is a warning printed even with ``quiet``:
    ``warning: LOG: ignored column(s) postion_mm (did you mean position_mm?); known:
    ...``, the line of :func:`~sma_casadi.data.unknown_columns_message` (the library's
    :class:`~sma_casadi.data.ColumnWarning`, which :func:`sma_casadi.cli.main`
    silences so that the line is printed once). A known column that is not used
    (``duty`` beside ``voltage_V``) is a notice, ``notice: LOG: ignored column(s)
    duty``, which ``quiet`` hides. Neither is an error: a command that fails after
    it still prints one ``error:`` line.

    Parameters
    ----------
    log : ExperimentLog
    quiet : bool
        Hide the notice of known columns (never the warning of unknown ones).
    """
    from ..data import KNOWN_COLUMNS, unknown_columns_message

    message = unknown_columns_message(log.path, log.ignored_columns)
    if message is not None:
        print(f"warning: {message}", file=sys.stderr)
    unused = [c for c in log.ignored_columns if c in KNOWN_COLUMNS]
    if unused and not quiet:
        print(f"notice: {log.path}: ignored column(s) {', '.join(unused)}", file=sys.stderr)


# ---------------------------------------------------------------------- option pairs


def _given(args, option: str) -> bool:
    """Whether ``option`` (``--name``) was given: its value is not its unset default."""
    return getattr(args, option.lstrip("-").replace("-", "_"), None) not in (None, False, [])


def check_needs(args, needs) -> None:
    """Refuse an option given without the option it refines (it would be ignored).

    Each subcommand declares its pairs in ``NEEDS``; the command line checks them
    after parsing, before the subcommand runs. An option whose default is a real
    value (not None, False or an empty list) cannot be told apart from one given
    and does not belong here.

    Parameters
    ----------
    args : argparse.Namespace
    needs : iterable of (str, str or tuple of str)
        ``(option, parent)``: ``option`` needs ``parent`` (or one of several).

    Raises
    ------
    InputError
        ``--profile-plot needs --profile`` (one line).
    """
    for option, parents in needs:
        parents = (parents,) if isinstance(parents, str) else tuple(parents)
        if _given(args, option) and not any(_given(args, p) for p in parents):
            raise InputError(f"{option} needs {' or '.join(parents)}")


# ---------------------------------------------------------------------- shared groups


def add_parameter_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset`` (a choice of the presets), ``--params`` and repeatable ``--set``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    from ..parameters import PRESETS

    group = parser.add_argument_group("model parameters")
    group.add_argument("--preset", default="paper", choices=sorted(PRESETS),
                       help="built-in preset")
    group.add_argument("--params", metavar="FILE", help="TOML/JSON file of canonical names")
    group.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="NAME=VALUE", help="override one parameter (repeatable)")


def parameters_from_args(args):
    """The validated :class:`Parameters` the ``--preset/--params/--set`` options describe.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    Parameters
    """
    from ..parameters import resolve_parameters

    return resolve_parameters(args.preset, args.params, args.overrides)


def add_limit_options(parser: argparse.ArgumentParser, sample_time: bool = True) -> None:
    """Add ``--vmax``, ``--tmax`` and (optionally) ``--sample-time``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    sample_time : bool
        Also ``--sample-time`` (the controller period).
    """
    group = parser.add_argument_group("controller limits")
    group.add_argument("--vmax", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                       default=10.0, help="supply voltage [V]")
    group.add_argument("--tmax", type=number(-273.15, 1000.0, lo_open=True, unit="°C"),
                       default=90.0, help="temperature limit [°C] (above the ambient)")
    if sample_time:
        group.add_argument("--sample-time", type=number(1e-5, 1.0, unit="s"), default=0.01,
                           help="controller period [s]")


def limits_from_args(args, params):
    """The :class:`ControllerLimits` of ``--vmax/--tmax/--sample-time`` and the model.

    Parameters
    ----------
    args : argparse.Namespace
        With ``vmax``, ``tmax`` and optionally ``sample_time``.
    params : Parameters
        Gives the ambient temperature (``--tmax`` must exceed it).

    Returns
    -------
    ControllerLimits

    Raises
    ------
    InputError
        If ``--tmax`` does not exceed the model's ambient temperature.
    """
    from ..controllers import ControllerLimits

    if not args.tmax > params.ambient_temperature:
        raise InputError(f"--tmax {args.tmax}: must exceed the ambient temperature "
                         f"({params.ambient_temperature} °C)")
    from ..stepsize import check_voltage

    check_voltage(params, args.vmax, "--vmax")
    extra = {"sample_time": args.sample_time} if hasattr(args, "sample_time") else {}
    return ControllerLimits.for_parameters(params, vmax=args.vmax, tmax=args.tmax, **extra)


def add_iteration_option(parser, default, help: str, hidden_alias: str | None = None,
                         lo: int = 1) -> None:
    """Add the iteration limit, ``--max-iter`` (one name in every subcommand).

    Parameters
    ----------
    parser : argparse.ArgumentParser or argument group
    default : int or None
    help : str
    hidden_alias : str, optional
        An older spelling still accepted (not shown in ``--help``).
    lo : int
        Smallest value accepted.
    """
    kind = integer(lo, 10**6)
    parser.add_argument("--max-iter", dest="max_iter", type=kind, default=default, help=help)
    if hidden_alias:
        parser.add_argument(hidden_alias, dest="max_iter", type=kind, default=argparse.SUPPRESS,
                            help=argparse.SUPPRESS)


# ---------------------------------------------------------------------- small parsers


def parse_assignments(items, option: str) -> dict:
    """Parse ``["a=1,b=2", "c=3"]`` into ``{"a": 1.0, "b": 2.0, "c": 3.0}``.

    Parameters
    ----------
    items : iterable of str
    option : str
        Option name for error messages.

    Returns
    -------
    dict of str to float

    Raises
    ------
    InputError
        One line naming ``option`` for an item that is not ``NAME=NUMBER``, whose
        number is not finite, or whose name an earlier item gave (which one counts?).
    """
    out = {}
    for item in items or []:
        for part in item.split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            if sep and name.strip() in out:
                raise InputError(f"{option} {part.strip()!r}: {name.strip()} given twice "
                                 f"(also ={out[name.strip()]:g}); give it once")
            try:
                if not sep or not name.strip():
                    raise ValueError
                out[name.strip()] = float(value)
            except ValueError:
                raise InputError(f"{option} {part!r}: expected NAME=NUMBER") from None
            if not math.isfinite(out[name.strip()]):
                raise InputError(f"{option} {part!r}: the value must be finite")
    return out


def parse_bounds(items) -> dict:
    """Parse ``["h0=10:100", "mu_plus=60:90"]`` into ``{"h0": (10.0, 100.0), ...}``.

    Parameters
    ----------
    items : iterable of str

    Returns
    -------
    dict of str to (float, float)

    Raises
    ------
    InputError
        For an item that is not ``NAME=LO:HI`` or a name given twice.
    """
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if sep and name.strip() in out:
            raise InputError(f"--bounds {item!r}: {name.strip()} given twice; give it once")
        lo, sep2, hi = value.partition(":")
        try:
            if not (sep and sep2 and name.strip()):
                raise ValueError
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise InputError(f"--bounds {item!r}: expected NAME=LO:HI") from None
    return out


def parse_list(text: str, convert, option: str) -> list:
    """Parse a comma-separated list (``"a,b"``), converting each item.

    Parameters
    ----------
    text : str
    convert : callable
        ``str -> value``; a ValueError (or ArgumentTypeError) names the option.
    option : str

    Returns
    -------
    list

    Raises
    ------
    InputError
        One line naming ``option`` for an empty list or an item ``convert`` refuses.
    """
    try:
        values = [convert(v.strip()) for v in text.split(",") if v.strip()]
    except (ValueError, argparse.ArgumentTypeError) as err:
        detail = f": {err}" if isinstance(err, argparse.ArgumentTypeError) else \
            ": expected a comma-separated list"
        raise InputError(f"{option} {text!r}{detail}") from None
    if not values:
        raise InputError(f"{option} {text!r}: empty list")
    return values

"""``sma-casadi simulate``: replay a log's voltage or a step profile through the model.

``--compare`` (with ``--input``) puts the log's measured channels next to the
simulation: overlaid in the ``--plot`` figure, RMSE and bias (mean of measured −
simulated) per channel printed and, with ``--out-compare``, written as JSON;
``--baseline-offset`` first removes each channel's offset taken from the samples
before the input first changes (a sensor zero is not a prediction). The
run starts at ``--initial-temperature``, else at the log's
``# initial_temperature_C:`` comment, else at a ``--params`` FIT.json's estimated
T0 of a log of the same name, else (a log with a ``temperature_C`` column) at its
first measured temperature (the order of ``fit``'s validation), on the major
heating curve there (a wire heated from cold); without any of these at the
ambient, fully martensitic. The summary line names where T0 came from, the
ambient included.
"""

from __future__ import annotations

import sys

import numpy as np

from ..errors import InputError
from .options import (
    MAX_VOLTAGE,
    check_log,
    check_work,
    log_start_temperature,
    notice_ignored_columns,
    number,
    parameters_from_args,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ()

EXAMPLES = """\
examples:
  sma-casadi simulate --steps 0:0,1:5,6:0 --duration 8 --out sim.csv --plot sim.png
  sma-casadi simulate --input rig.csv --supply 24 --set h0=45 --out replay.csv
  sma-casadi simulate --input rig.csv --params fitted.toml --compare --plot cmp.png \\
      --out-compare cmp.json --initial-temperature 41 --out replay.csv
"""

#: Sample time of a --steps profile [s] when --dt is not given.
DEFAULT_DT = 0.01

#: Options that mean nothing without another (checked before :func:`run`).
NEEDS = (
    ("--compare", "--input"), ("--out-compare", "--compare"),
    ("--baseline-offset", "--compare"), ("--supply", "--input"),
    ("--duration", "--steps"), ("--dt", "--steps"),
)


def configure(parser):
    """Add the options of ``simulate``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", metavar="LOG.csv",
                        help="replay the voltage_V (or duty) column of a log on its own grid")
    source.add_argument("--steps", action="append", metavar="T:V,...",
                        help="voltage breakpoints, e.g. 0:0,1:5,6:0 (repeatable: the lists are "
                        "joined)")
    parser.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                        help="simulated time with --steps [s]")
    parser.add_argument("--dt", type=number(0, lo_open=True, unit="s"),
                        help=f"sample time with --steps [s] (default {DEFAULT_DT:g})")
    parser.add_argument("--supply", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                        help="PWM supply [V] for logs with duty")
    parser.add_argument("--initial-temperature", type=number(-273.15, 1300.0, unit="°C"),
                        metavar="T0",
                        help="start at T0 [°C] on the major heating curve (default: the log's"
                        " '# initial_temperature_C:' comment, else a --params FIT.json's "
                        "estimate for a log of the same name, else its first temperature_C "
                        "sample, as fit's validation does, else the ambient)")
    parser.add_argument("--compare", action="store_true",
                        help="with --input: overlay the log's measured channels in --plot and "
                        "print the RMSE per channel")
    parser.add_argument("--baseline-offset", action="store_true",
                        help="with --compare: remove each channel's offset, the mean of measured"
                        " − simulated over the samples before the input first changes")
    parser.add_argument("--out-compare", metavar="CMP.json",
                        help="with --compare: also write the RMSE per channel as JSON")
    parser.add_argument("--out", required=True, metavar="SIM.csv", help="output CSV")
    parser.add_argument("--plot", metavar="SIM.png", help="also save a figure")


def _comparison(log, columns, baseline: bool = False) -> dict:
    """RMSE, bias (mean of measured − simulated) and samples per measured channel.

    With ``baseline``, each channel's offset over the samples before the input first
    changes is removed first (and reported as ``offset``).
    """
    from ..data import MEASUREMENT_COLUMNS

    changes = np.flatnonzero(np.diff(log.voltage) != 0)
    lead = int(changes[0]) + 1 if len(changes) else len(log.voltage)
    out = {}
    for name in MEASUREMENT_COLUMNS:
        measured = log.channels.get(name)
        if measured is None:
            continue
        ok = np.isfinite(measured)
        if not ok.any():
            continue
        entry = {}
        if baseline:
            before = ok.copy()
            before[lead:] = False
            if not before.any():
                raise InputError(f"simulate --baseline-offset: {log.path}: no {name} sample "
                                 "before the input first changes")
            entry["offset"] = float(np.mean(measured[before] - columns[name][before]))
            measured = measured - entry["offset"]
        error = measured[ok] - columns[name][ok]
        out[name] = {"rmse": float(np.sqrt(np.mean(error**2))), "bias": float(np.mean(error)),
                     "samples": int(ok.sum()), **entry}
    return out


def _compare_figure(columns, log, comparison, title):
    """Voltage, then each simulated channel with the measured one overlaid, then ξ."""
    from ..graphics import plot_signals

    time = columns["time_s"]
    panels = [("voltage [V]", {"voltage": columns["voltage_V"]}, "steps")]
    units = {"temperature_C": "temperature [°C]", "position_mm": "position [mm]",
             "resistance_ohm": "resistance [Ω]", "current_A": "current [A]"}
    for name, label in units.items():
        measured = log.channels.get(name)
        has = measured is not None and np.isfinite(measured).any()
        if name in ("temperature_C", "position_mm") or has:
            series = {"simulated": columns[name]}
            if has:
                ok = np.isfinite(measured)
                offset = comparison[name].get("offset", 0.0)
                key = "measured − baseline offset" if "offset" in comparison[name] else "measured"
                series[key] = (log.time[ok], measured[ok] - offset)
            panels.append((label, series, None))
    panels.append(("martensite fraction [-]", {"ξ (simulated)": columns["martensite_fraction"]},
                   None))
    return plot_signals(time, panels, title=title)


def _initial_state(args, log, params):
    """(x0, where it came from) or (None, None) for the default cold start."""
    from ..model import SMAModel

    if args.initial_temperature is not None:
        source, t0 = "--initial-temperature", args.initial_temperature
    elif log is not None and (start := log_start_temperature(args, log)) is not None:
        t0, source = start
    else:
        return None, None
    return SMAModel().heating_curve_state(params, t0), source


def _profile(args, max_step):
    from ..data import read_log
    from ..simulator import parse_steps, step_profile

    if args.input:
        log = read_log(args.input, supply=args.supply)
        notice_ignored_columns(log)
        check_log(log, max_step)
        return log.time, log.voltage, log
    if args.duration is None:
        raise InputError("simulate: --steps needs --duration S")
    dt = DEFAULT_DT if args.dt is None else args.dt
    if dt > args.duration:
        raise InputError(f"--dt {dt:g} s: longer than --duration {args.duration:g} s (the "
                         "profile would have one sample)")
    check_work(args.duration / dt + 1, f"--duration {args.duration:g} s at --dt "
               f"{dt:g} s", "lower --duration or raise --dt")
    check_work(args.duration / min(dt, max_step), f"--duration {args.duration:g} s at "
               f"RK4 steps ≤ {min(dt, max_step):g} s", "lower --duration")
    steps = ",".join(args.steps)
    try:
        points = parse_steps(steps)
    except ValueError as err:
        raise InputError(str(err)) from None
    if any(abs(v) > MAX_VOLTAGE for _, v in points):
        raise InputError(f"--steps {steps!r}: voltages must be within ±{MAX_VOLTAGE:g} V")
    try:
        time, voltage = step_profile(points, args.duration, dt)
    except ValueError as err:
        raise InputError(str(err)) from None
    late = [t for t, _ in points if t > time[-1] + 1e-12]
    if late:
        print(f"warning: --steps breakpoint(s) at {', '.join(f'{t:g}' for t in late)} s: past "
              f"--duration {args.duration:g} s, not simulated", file=sys.stderr)
    return time, voltage, None


def run(args) -> int:
    """Run ``simulate``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit status (0).

    Raises
    ------
    InputError
        For bad input (the model's errors included), a simulation that diverged
        (nothing written), or ``--compare`` with a log that has no measured channel
        (the command exits 2).
    """
    from ..model import ModelSettings
    from ..simulator import simulate

    params = parameters_from_args(args)
    with Outputs({"--input": args.input, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        plot = outputs.figure(args.plot, "--plot") if args.plot else None
        out_compare = outputs.file(args.out_compare, "--out-compare") if args.out_compare else None
        time, voltage, log = _profile(args, ModelSettings().max_step)
        x0, source = _initial_state(args, log, params)
        try:
            result = simulate(params, time, voltage, x0=x0)
        except ValueError as err:
            raise InputError(f"simulate: {err}") from None
        columns = result.columns()
        for name in ("temperature_C", "position_mm", "martensite_fraction"):
            bad = ~np.isfinite(columns[name])
            if name == "temperature_C":
                bad |= columns[name] < -273.15   # below absolute zero: an unstable step
            if bad.any():
                raise InputError(f"simulate: the model diverged ({name} not finite or not "
                                 f"physical from t = {columns['time_s'][np.argmax(bad)]:g} s);"
                                 " nothing written")
        comparison = _comparison(log, columns, args.baseline_offset) if args.compare else None
        if args.compare and not comparison:
            raise InputError(f"simulate --compare: {args.input} has no measured channel")
        result.to_csv(out)
        if out_compare is not None:
            from ..data import write_json

            write_json(out_compare, {"log": str(args.input), "initial_state": {
                "source": source or "ambient, martensitic",
                "temperature_C": float(columns["temperature_C"][0]),
                "martensite_fraction": float(columns["martensite_fraction"][0])},
                "channels": comparison})
        if plot is not None:
            from ..graphics import save_figure

            figure = (_compare_figure(columns, log, comparison,
                                      f"{args.input}: measured vs simulated")
                      if args.compare else result.plot())
            save_figure(figure, plot)
        outputs.commit()
    # The summary is computed from the columns written.
    temperature, position = columns["temperature_C"], columns["position_mm"]
    print(f"simulated {columns['time_s'][-1] - columns['time_s'][0]:.3g} s "
          f"({len(columns['time_s'])} samples): max temperature {temperature.max():.1f} °C, "
          f"position {position.min():.2f}..{position.max():.2f} mm -> {args.out}")
    if source is not None:
        print(f"initial temperature {columns['temperature_C'][0]:.4g} °C (from {source})")
    elif log is not None:
        print(f"initial temperature {columns['temperature_C'][0]:.4g} °C (the model's ambient, "
              "martensitic: the log gives none)")
    if comparison:
        units = {"temperature_C": "°C", "position_mm": "mm", "resistance_ohm": "Ω",
                 "current_A": "A"}
        print("compare: " + ", ".join(
            f"{name} rmse {entry['rmse']:.4g} {units[name]} (bias {entry['bias']:+.3g}"
            + (f", baseline offset {entry['offset']:+.4g}" if "offset" in entry else "")
            + f", {entry['samples']} samples)" for name, entry in comparison.items()))
    return 0

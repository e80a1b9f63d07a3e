"""``sma-casadi simulate``: replay a log's voltage or a step profile through the model."""

from __future__ import annotations

import sys

import numpy as np

from ..errors import InputError
from .options import MAX_VOLTAGE, check_log, check_work, number, parameters_from_args
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ()

EXAMPLES = """\
examples:
  sma-casadi simulate --steps 0:0,1:5,6:0 --duration 8 --out sim.csv --plot sim.png
  sma-casadi simulate --input rig.csv --supply 24 --set h0=45 --out replay.csv
"""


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
    source.add_argument("--steps", metavar="T:V,...", help="voltage breakpoints, e.g. 0:0,1:5,6:0")
    parser.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                        help="simulated time with --steps [s]")
    parser.add_argument("--dt", type=number(0, lo_open=True, unit="s"), default=0.01,
                        help="sample time with --steps [s]")
    parser.add_argument("--supply", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                        help="PWM supply [V] for logs with duty")
    parser.add_argument("--out", required=True, metavar="SIM.csv", help="output CSV")
    parser.add_argument("--plot", metavar="SIM.png", help="also save a figure")


def _profile(args, max_step):
    from ..data import read_log
    from ..simulator import parse_steps, step_profile

    if args.input:
        log = read_log(args.input, supply=args.supply)
        if log.ignored_columns:
            print(f"notice: {log.path}: ignored column(s) {', '.join(log.ignored_columns)}",
                  file=sys.stderr)
        check_log(log, max_step)
        return log.time, log.voltage
    if args.duration is None:
        raise InputError("simulate: --steps needs --duration S")
    check_work(args.duration / args.dt + 1, f"--duration {args.duration:g} s at --dt "
               f"{args.dt:g} s", "lower --duration or raise --dt")
    check_work(args.duration / min(args.dt, max_step), f"--duration {args.duration:g} s at "
               f"RK4 steps ≤ {min(args.dt, max_step):g} s", "lower --duration")
    try:
        points = parse_steps(args.steps)
    except ValueError as err:
        raise InputError(str(err)) from None
    if any(abs(v) > MAX_VOLTAGE for _, v in points):
        raise InputError(f"--steps {args.steps!r}: voltages must be within ±{MAX_VOLTAGE:g} V")
    try:
        return step_profile(points, args.duration, args.dt)
    except ValueError as err:
        raise InputError(str(err)) from None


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
    """
    from ..model import ModelSettings
    from ..simulator import simulate

    params = parameters_from_args(args)
    with Outputs({"--input": args.input, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        plot = outputs.file(args.plot, "--plot") if args.plot else None
        time, voltage = _profile(args, ModelSettings().max_step)
        result = simulate(params, time, voltage)
        columns = result.columns()
        for name in ("temperature_C", "position_mm", "martensite_fraction"):
            bad = ~np.isfinite(columns[name])
            if name == "temperature_C":
                bad |= columns[name] < -273.15   # below absolute zero: an unstable step
            if bad.any():
                raise InputError(f"simulate: the model diverged ({name} not finite or not "
                                 f"physical from t = {columns['time_s'][np.argmax(bad)]:g} s);"
                                 " nothing written")
        result.to_csv(out)
        if plot is not None:
            from ..graphics import save_figure

            save_figure(result.plot(), plot)
        outputs.commit()
    # The summary is computed from the columns written.
    temperature, position = columns["temperature_C"], columns["position_mm"]
    print(f"simulated {columns['time_s'][-1] - columns['time_s'][0]:.3g} s "
          f"({len(columns['time_s'])} samples): max temperature {temperature.max():.1f} °C, "
          f"position {position.min():.2f}..{position.max():.2f} mm -> {args.out}")
    return 0

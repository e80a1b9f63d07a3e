"""``sma-casadi simulate``: replay a log's voltage or a step profile through the model."""

from __future__ import annotations

from ..cli import parameters_from_args
from ..data import read_log, write_error
from ..errors import InputError
from ..simulator import parse_steps, simulate, step_profile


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
    parser.add_argument("--duration", type=float, help="simulated time with --steps [s]")
    parser.add_argument("--dt", type=float, default=0.01, help="sample time with --steps [s]")
    parser.add_argument("--supply", type=float, help="PWM supply [V] for logs with duty")
    parser.add_argument("--out", required=True, metavar="SIM.csv", help="output CSV")
    parser.add_argument("--plot", metavar="SIM.png", help="also save a figure")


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
    params = parameters_from_args(args)
    if args.input:
        log = read_log(args.input, supply=args.supply)
        time, voltage = log.time, log.voltage
    else:
        if args.duration is None:
            raise InputError("simulate: --steps needs --duration S")
        try:
            time, voltage = step_profile(parse_steps(args.steps), args.duration, args.dt)
        except ValueError as err:
            raise InputError(str(err)) from None
    result = simulate(params, time, voltage)
    # Render first, then write: a failure leaves neither output behind.
    figure = result.plot() if args.plot else None
    written = []
    try:
        written.append(result.to_csv(args.out))
        if figure is not None:
            from ..graphics import save_figure

            written.append(save_figure(figure, args.plot))
    except OSError as err:
        for path in written:
            path.unlink(missing_ok=True)
        raise write_error(err) from None
    print(f"simulated {result.time[-1] - result.time[0]:.3g} s ({len(result.time)} samples): "
          f"max temperature {result.temperature.max():.1f} °C, "
          f"position {result.position.min():.2f}..{result.position.max():.2f} mm -> {args.out}")
    return 0

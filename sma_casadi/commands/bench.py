"""``sma-casadi bench``: controllers on sinusoid tracking, BENCH.json and trajectories."""

from __future__ import annotations

import math

from ..bench import CONTROLLERS, BenchSettings, run_benchmark
from ..cli import parameters_from_args
from ..controllers import load_gains
from ..data import write_error
from ..errors import InputError


def _list(text, convert, option):
    try:
        values = [convert(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{option} {text!r}: expected a comma-separated list") from None
    if not values:
        raise InputError(f"{option} {text!r}: empty list")
    return values


def configure(parser):
    """Add the options of ``bench``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    parser.add_argument("--controllers", default="pid,cascade",
                        help=f"comma-separated, from: {', '.join(CONTROLLERS)}")
    parser.add_argument("--freqs", default="0.005,0.01,0.02", help="reference frequencies [Hz]")
    parser.add_argument("--gains", action="append", default=[], metavar="GAINS.json",
                        help="tuned gains for pid or cascade (repeatable)")
    parser.add_argument("--vmax", type=float, default=10.0, help="supply voltage [V]")
    parser.add_argument("--tmax", type=float, default=90.0, help="temperature limit [°C]")
    parser.add_argument("--sample-time", type=float, default=0.01, help="controller period [s]")
    parser.add_argument("--duration", type=float, help="per run [s] (default 2 periods, ≥ 20 s)")
    parser.add_argument("--out", required=True, metavar="BENCH.json")
    parser.add_argument("--trajectories", metavar="DIR", help="write <controller>_<freq>.csv")
    parser.add_argument("--plot-dir", metavar="DIR", help="write tracking and RMSE figures")
    parser.add_argument("--jit", action="store_true",
                        help="compile PID/cascade simulations with the C compiler")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    """Run ``bench``.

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
    controllers = _list(args.controllers, str, "--controllers")
    for name in controllers:
        if name not in CONTROLLERS:
            raise InputError(f"--controllers: unknown controller {name!r}; "
                             f"available: {', '.join(CONTROLLERS)}")
    freqs = _list(args.freqs, float, "--freqs")
    if any(not math.isfinite(f) or f <= 0 for f in freqs):
        raise InputError(f"--freqs {args.freqs!r}: frequencies must be positive")
    if not args.vmax > 0:
        raise InputError(f"--vmax {args.vmax}: must be positive")
    if not args.tmax > params.ambient_temperature:
        raise InputError(f"--tmax {args.tmax}: must exceed the ambient temperature "
                         f"({params.ambient_temperature} °C)")
    if not args.sample_time > 0 or (args.duration is not None and not args.duration > 0):
        raise InputError("--sample-time and --duration must be positive")
    gains = {}
    for path in args.gains:
        kind, value = load_gains(path)
        gains[kind] = value
    settings = BenchSettings(controllers=tuple(controllers), freqs=tuple(freqs),
                             sample_time=args.sample_time, vmax=args.vmax, tmax=args.tmax,
                             duration=args.duration, jit=args.jit)
    if not args.quiet:
        print(f"bench: {len(controllers)} controller(s) × {len(freqs)} frequencies")
    result = run_benchmark(settings, params, gains=gains,
                           progress=None if args.quiet else print)
    try:
        if args.trajectories:
            result.write_trajectories(args.trajectories)
        if args.plot_dir:
            result.plot(args.plot_dir)
        result.write(args.out)   # last: BENCH.json exists only if everything was written
    except OSError as err:
        raise write_error(err) from None
    print(result.table())
    print(f"-> {args.out}")
    return 0

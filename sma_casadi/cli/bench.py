"""``sma-casadi bench``: controllers on sinusoid tracking, BENCH.json and trajectories."""

from __future__ import annotations

import sys

from ..errors import InputError
from .options import (
    add_limit_options,
    check_work,
    limits_from_args,
    number,
    parameters_from_args,
    parse_list,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ()

EXAMPLES = """\
examples:
  sma-casadi bench --controllers pid,cascade,nmpc --freqs 0.05,0.5 --out bench.json \\
      --trajectories traj --plot-dir figures
  sma-casadi bench --controllers cascade --gains gains_cascade.json --freqs 0.2 --out b.json
"""


def configure(parser):
    """Add the options of ``bench``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    from ..bench import CONTROLLERS

    parser.add_argument("--controllers", default="pid,cascade",
                        help=f"comma-separated, from: {', '.join(CONTROLLERS)}")
    parser.add_argument("--freqs", default="0.005,0.01,0.02",
                        help="reference frequencies [Hz], below the Nyquist frequency of "
                        "--sample-time")
    parser.add_argument("--gains", action="append", default=[], metavar="GAINS.json",
                        help="tuned gains for pid or cascade (repeatable)")
    add_limit_options(parser)
    parser.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                        help="per run [s] (default 2 periods, ≥ 20 s)")
    parser.add_argument("--out", required=True, metavar="BENCH.json")
    parser.add_argument("--trajectories", metavar="DIR", help="write <controller>_<freq>.csv")
    parser.add_argument("--plot-dir", metavar="DIR", help="write tracking and RMSE figures")
    parser.add_argument("--jit", action="store_true",
                        help="compile PID/cascade simulations with the C compiler")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _check_runs(args, controllers, freqs) -> None:
    from ..reference import Sine

    nyquist = 0.5 / args.sample_time
    for f in freqs:
        if not f < nyquist:
            raise InputError(f"--freqs {f:g} Hz: at or above the Nyquist frequency "
                             f"{nyquist:g} Hz of --sample-time {args.sample_time:g} s "
                             "(lower the frequency or the sample time)")
    total = 0.0
    for f in freqs:
        duration = args.duration if args.duration is not None else Sine(f).default_duration()
        samples = duration / args.sample_time
        if samples < 2:
            raise InputError(f"--duration {duration:g} s: shorter than two samples of "
                             f"--sample-time {args.sample_time:g} s")
        what = (f"--duration {duration:g} s" if args.duration is not None
                else f"--freqs {f:g} Hz (2 periods, {duration:g} s)")
        check_work(samples, f"{what} at --sample-time {args.sample_time:g} s",
                   "raise the frequency, lower --duration or raise --sample-time")
        total += samples * len(controllers)
    check_work(total, f"{len(controllers)} controller(s) × {len(freqs)} frequencies",
               "run fewer controllers or frequencies")


def _gains(args, controllers) -> dict:
    from ..controllers import load_gains

    gains = {}
    for path in args.gains:
        kind, value = load_gains(path)
        users = [c for c in controllers if c == kind or c.removesuffix("_selfsensing") == kind]
        if not users:
            raise InputError(f"--gains {path}: gains for {kind!r}, but no controller in "
                             f"--controllers {','.join(controllers)} uses them")
        if kind in gains:
            raise InputError(f"--gains {path}: a second gains file for {kind!r}")
        gains[kind] = value
    return gains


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
    from ..bench import CONTROLLERS, BenchSettings, run_benchmark

    params = parameters_from_args(args)
    controllers = parse_list(args.controllers, str, "--controllers")
    for name in controllers:
        if name not in CONTROLLERS:
            raise InputError(f"--controllers: unknown controller {name!r}; "
                             f"available: {', '.join(CONTROLLERS)}")
    freqs = parse_list(args.freqs, number(0, lo_open=True, unit="Hz"), "--freqs")
    limits = limits_from_args(args, params)
    _check_runs(args, controllers, freqs)
    with Outputs({"--gains": args.gains, "--params": args.params}) as outputs:
        gains = _gains(args, controllers)
        out = outputs.file(args.out, "--out")
        trajectories = (outputs.directory(args.trajectories, "--trajectories")
                        if args.trajectories else None)
        plot_dir = outputs.directory(args.plot_dir, "--plot-dir") if args.plot_dir else None
        settings = BenchSettings(controllers=tuple(controllers), freqs=tuple(freqs),
                                 sample_time=limits.sample_time, vmax=limits.vmax,
                                 tmax=limits.tmax, duration=args.duration, jit=args.jit)
        if not args.quiet:
            print(f"bench: {len(controllers)} controller(s) × {len(freqs)} frequencies")
        result = run_benchmark(settings, params, gains=gains,
                               progress=None if args.quiet else print)
        if trajectories is not None:
            result.write_trajectories(trajectories)
        if plot_dir is not None:
            result.plot(plot_dir)
        result.write(out)
        outputs.commit()
    print(result.table())
    print(f"-> {args.out}")
    sys.stdout.flush()
    return 0

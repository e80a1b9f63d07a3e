"""``sma-casadi tune``: PID / cascade autotuning by trajectory optimisation, GAINS.json.

Thin layer over :func:`mpc.tuning.tune_gains`: parse, tune, print a summary,
write GAINS.json (and the before/after figure) only once the tuned gains have
passed the exact re-simulation.
"""

from __future__ import annotations

import math
import sys

from sma_casadi.cli import parameters_from_args
from sma_casadi.controllers import load_gains
from sma_casadi.errors import InputError
from sma_casadi.reference import parse_reference

from .tuning import (
    CONTROLLER_KINDS,
    HESSIANS,
    SOLVERS,
    TuningFailed,
    TuningSettings,
    tune_gains,
)

DEFAULT_REFERENCE = "sine:0.2"


def configure(parser):
    """Add the options of ``tune``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    parser.add_argument("--controller", required=True, metavar="pid|cascade",
                        help="controller to tune")
    parser.add_argument("--reference", action="append", default=[], metavar="SPEC",
                        help="tuning reference, sine:FREQ_HZ[:OFFSET:AMPLITUDE] or "
                             "step:FINAL_MM[@TIME_S]; repeatable, the objective sums them "
                             f"(default {DEFAULT_REFERENCE})")
    parser.add_argument("--vmax", type=float, default=10.0, help="supply voltage [V]")
    parser.add_argument("--tmax", type=float, default=90.0, help="temperature limit [°C]")
    parser.add_argument("--duration", type=float,
                        help="length of each tuning run [s] (default 2 periods, ≥ 20 s)")
    parser.add_argument("--robust", type=float, default=0.0, metavar="PCT",
                        help="also tune on wires with h0 and μ± off by ±PCT %% (default 0)")
    parser.add_argument("--objective", choices=("ise", "iae"), default="ise",
                        help="tracking error measure (default ise)")
    parser.add_argument("--effort-weight", type=float, default=0.01,
                        help="weight of mean (v/vmax)² (default 0.01)")
    parser.add_argument("--start", metavar="GAINS.json",
                        help="start from these gains instead of the SIMC rule")
    parser.add_argument("--max-iter", type=int, default=60,
                        help="iterations per round (default 60)")
    parser.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0],
                        help=f"optimiser (default {SOLVERS[0]}; see docs/tuning.md)")
    parser.add_argument("--hessian", choices=HESSIANS, default=HESSIANS[0],
                        help=f"Ipopt's Hessian (default {HESSIANS[0]}; "
                             "Levenberg–Marquardt always uses Gauss–Newton)")
    parser.add_argument("--substeps", type=int, default=1,
                        help="plant RK4 steps per sample inside the optimisation (default 1)")
    parser.add_argument("--out", required=True, metavar="GAINS.json")
    parser.add_argument("--plot", metavar="FILE.png", help="before/after tracking and temperature")
    parser.add_argument("--quiet", action="store_true", help="no Ipopt output or progress lines")


def settings_from_args(args, params) -> TuningSettings:
    """The :class:`TuningSettings` the options describe (validated).

    Parameters
    ----------
    args : argparse.Namespace
    params : Parameters
        The model (tmax is checked against its ambient temperature).
    """
    references = tuple(parse_reference(spec) for spec in args.reference) or (
        parse_reference(DEFAULT_REFERENCE),)
    for name in ("vmax", "tmax", "robust", "effort_weight"):
        if not math.isfinite(getattr(args, name)):
            raise InputError(f"--{name.replace('_', '-')}: must be a finite number")
    if args.robust < 0 or args.robust >= 100:
        raise InputError(f"--robust {args.robust:g}: expected a percentage in [0, 100)")
    if args.effort_weight < 0:
        raise InputError(f"--effort-weight {args.effort_weight:g}: must be ≥ 0")
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration {args.duration:g}: must be positive")
    if args.max_iter < 1 or args.substeps < 1:
        raise InputError("--max-iter and --substeps must be ≥ 1")
    settings = TuningSettings(references=references, duration=args.duration, vmax=args.vmax,
                              tmax=args.tmax, objective=args.objective,
                              effort_weight=args.effort_weight, robust=args.robust / 100.0,
                              substeps=args.substeps, max_iter=args.max_iter,
                              solver=args.solver, hessian=args.hessian,
                              verbose=not args.quiet)
    return settings.validate(params)


def run(args) -> int:
    """Run ``tune``; returns the exit status (1 if the tuning failed).

    Bad input raises :class:`InputError` (the CLI prints it and exits 2).

    Parameters
    ----------
    args : argparse.Namespace
    """
    if args.controller not in CONTROLLER_KINDS:
        raise InputError(f"--controller {args.controller!r}: expected pid or cascade")
    params = parameters_from_args(args)
    settings = settings_from_args(args, params)
    initial, start = None, None
    if args.start:
        kind, initial = load_gains(args.start)
        if kind != args.controller:
            raise InputError(f"{args.start}: gains for {kind!r}, not {args.controller!r}")
        start = f"file:{args.start}"
    try:
        result = tune_gains(args.controller, params, settings, initial_gains=initial,
                            start=start, progress=None if args.quiet else print)
    except TuningFailed as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if args.plot:
        result.plot(args.plot)
    result.save(args.out)
    print(result.summary())
    print(f"-> {args.out}" + (f", {args.plot}" if args.plot else ""))
    return 0


__all__ = ["configure", "run", "settings_from_args"]

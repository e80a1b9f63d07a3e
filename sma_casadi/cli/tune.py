"""``sma-casadi tune``: PID / cascade autotuning by trajectory optimisation, GAINS.json.

Thin layer over :func:`mpc.tuning.tune_gains`: parse, tune, print a summary,
write GAINS.json (and the before/after figure) only once the tuned gains have
passed the exact re-simulation.
"""

from __future__ import annotations

import sys

from ..errors import InputError
from .options import (
    add_iteration_option,
    add_limit_options,
    check_work,
    integer,
    max_samples,
    number,
    parameters_from_args,
)
from .outputs import Outputs

DEFAULT_REFERENCE = "sine:0.2"
#: The tuning problem is a symbolic trajectory: a tenth of the simulation bound.
TUNING_SAMPLES_FRACTION = 0.1

#: Packages imported when this subcommand is configured or run.
REQUIRES = ("mpc.tuning",)

EXAMPLES = """\
examples:
  sma-casadi tune --controller pid --reference sine:0.2 --out gains_pid.json --plot tune.png
  sma-casadi tune --controller cascade --reference sine:0.1 --reference step:6@1 \\
      --robust 10 --out gains_cascade.json
"""


def configure(parser):
    """Add the options of ``tune``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    from mpc.tuning import HESSIANS, SOLVERS

    parser.add_argument("--controller", required=True, choices=("pid", "cascade"),
                        help="controller to tune")
    parser.add_argument("--reference", action="append", default=[], metavar="SPEC",
                        help="tuning reference, sine:FREQ_HZ[:OFFSET:AMPLITUDE] or "
                             "step:FINAL_MM[@TIME_S]; repeatable, the objective sums them "
                             f"(default {DEFAULT_REFERENCE})")
    add_limit_options(parser, sample_time=False)
    parser.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                        help="length of each tuning run [s] (default 2 periods, ≥ 20 s)")
    parser.add_argument("--robust", type=number(0, 100, hi_open=True, unit="%"), default=0.0,
                        metavar="PCT", help="also tune on wires with h0 and μ± off by ±PCT %%")
    parser.add_argument("--objective", choices=("ise", "iae"), default="ise",
                        help="tracking error measure")
    parser.add_argument("--effort-weight", type=number(0, 1e6), default=0.01,
                        help="weight of mean (v/vmax)²")
    parser.add_argument("--start", metavar="GAINS.json",
                        help="start from these gains instead of the SIMC rule")
    add_iteration_option(parser, 60, "iterations per round")
    parser.add_argument("--solver", choices=SOLVERS, default=SOLVERS[0],
                        help="optimiser (see docs/tuning.md)")
    parser.add_argument("--hessian", choices=HESSIANS, default=HESSIANS[0],
                        help="Ipopt's Hessian (Levenberg–Marquardt always uses Gauss–Newton)")
    parser.add_argument("--substeps", type=integer(1, 100), default=1,
                        help="plant RK4 steps per sample inside the optimisation")
    parser.add_argument("--out", required=True, metavar="GAINS.json")
    parser.add_argument("--plot", metavar="FILE.png", help="before/after tracking and temperature")
    parser.add_argument("--quiet", action="store_true", help="no Ipopt output or progress lines")


def settings_from_args(args, params):
    """The :class:`~mpc.tuning.TuningSettings` the options describe (validated).

    Parameters
    ----------
    args : argparse.Namespace
    params : Parameters
        The model (tmax is checked against its ambient temperature).

    Returns
    -------
    TuningSettings
    """
    from mpc.tuning import TuningSettings

    from ..reference import parse_reference

    references = tuple(parse_reference(spec) for spec in args.reference) or (
        parse_reference(DEFAULT_REFERENCE),)
    settings = TuningSettings(references=references, duration=args.duration, vmax=args.vmax,
                              tmax=args.tmax, objective=args.objective,
                              effort_weight=args.effort_weight, robust=args.robust / 100.0,
                              substeps=args.substeps, max_iter=args.max_iter,
                              solver=args.solver, hessian=args.hessian,
                              verbose=not args.quiet)
    variants = 5 if args.robust > 0 else 1
    samples = sum((args.duration or r.default_duration()) / settings.sample_time
                  for r in references) * variants * args.substeps
    check_work(samples, f"tuning {len(references)} reference(s) × {variants} wire(s) over "
               f"{'--duration ' if args.duration else ''}"
               f"{args.duration or max(r.default_duration() for r in references):g} s",
               "lower --duration, --substeps or --robust, or use fewer references",
               limit=int(max_samples() * TUNING_SAMPLES_FRACTION))
    return settings.validate(params)


def run(args) -> int:
    """Run ``tune``.

    Bad input raises :class:`InputError` (the CLI prints it and exits 2).

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        Exit status (0, or 1 if the tuning failed).

    Raises
    ------
    InputError
        If ``--start`` holds gains of another kind of controller, or for other bad input
        (the command exits 2).
    """
    from mpc.tuning import TuningFailed, tune_gains

    from ..controllers import load_gains

    params = parameters_from_args(args)
    settings = settings_from_args(args, params)
    initial, start = None, None
    with Outputs({"--start": args.start, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        plot = outputs.figure(args.plot, "--plot") if args.plot else None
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
        if plot is not None:
            result.plot(plot)
        result.save(out)
        outputs.commit()
    print(result.summary())
    print(f"-> {args.out}" + (f", {args.plot}" if args.plot else ""))
    return 0


__all__ = ["configure", "run", "settings_from_args", "EXAMPLES"]

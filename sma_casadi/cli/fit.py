"""``sma-casadi fit``: fit parameters to CSV logs (a thin layer over :func:`identification.fit`)."""

from __future__ import annotations

import sys
from pathlib import Path

from .options import (
    MAX_VOLTAGE,
    add_iteration_option,
    check_log,
    integer,
    number,
    parameters_from_args,
    parse_assignments,
    parse_bounds,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ("identification",)

EXAMPLES = """\
examples:
  sma-casadi fit steps.csv prbs.csv --estimate h0,h2,mu_plus --out fit.json --plot fit.png \\
      --params-out wire.toml
  sma-casadi fit rig*.csv --estimate h0,mu_plus --offsets position_mm --starts 4 \\
      --validate held_out.csv --profile h0 --out fit.json
  sma-casadi fit loop_50MPa.csv loop_150MPa.csv \\
      --estimate mu_plus,sigma_plus,mu_minus,sigma_minus,clausius_clapeyron \\
      --out loops.json --plot loops.png --params-out curves.toml
"""


def configure(parser) -> None:
    """Add the options of ``fit``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    parser.add_argument("logs", nargs="+", metavar="LOG.csv",
                        help="experiment logs fitted together, or quasi-static loop files "
                        "(temperature_C and strain or position_mm, no time_s)")
    parser.add_argument("--estimate", required=True, metavar="NAMES",
                        help="comma-separated canonical names to estimate, e.g. h0,h2,mu_plus")
    parser.add_argument("--channels", metavar="NAMES",
                        help="measured channels to fit (default: all present), e.g. "
                        "temperature_C,position_mm")
    parser.add_argument("--sigma", action="append", default=[], metavar="CHANNEL=STD",
                        help="noise std of a channel (repeatable); others are estimated from the"
                        " residuals")
    parser.add_argument("--offsets", metavar="CHANNELS",
                        help="channels with one offset per experiment (nuisance), e.g. "
                        "position_mm")
    parser.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                        help="bounds of an estimated parameter (repeatable)")
    parser.add_argument("--supply", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                        help="PWM supply [V] for logs with duty")
    parser.add_argument("--starts", type=integer(1, 1000), default=1, help="number of starts")
    parser.add_argument("--seed", type=integer(0), default=0, help="multi-start seed")
    add_iteration_option(parser, 100, "iterations per start", hidden_alias="--max-iterations",
                         lo=0)
    parser.add_argument("--max-step", type=number(0, lo_open=True, unit="s"),
                        help="largest RK4 step [s] (default 0.001)")
    parser.add_argument("--multiple-shooting", type=number(0, lo_open=True, unit="s"),
                        metavar="SEGMENT_S",
                        help="multiple shooting with segments of this length [s] (Ipopt)")
    parser.add_argument("--no-jit", action="store_true",
                        help="do not compile the model to C (slower, same result)")
    parser.add_argument("--validate", nargs="+", default=[], metavar="LOG.csv",
                        help="held-out logs: report the prediction RMSE per channel and plot")
    parser.add_argument("--validate-plot", metavar="FILE.png",
                        help="validation figure (default: next to --plot or --out)")
    parser.add_argument("--profile", metavar="NAMES",
                        help="profile likelihood of these estimated parameters (and plot)")
    parser.add_argument("--profile-plot", metavar="FILE.png",
                        help="profile figure (default: next to --plot or --out; with several "
                        "names, the name is appended)")
    parser.add_argument("--out", required=True, metavar="FIT.json", help="fit result (JSON)")
    parser.add_argument("--plot", metavar="FIT.png",
                        help="measured vs fitted signals and residuals")
    parser.add_argument("--params-out", metavar="FILE.toml",
                        help="full parameter set for --params of any command")
    parser.add_argument("--fit-initial-temperature", action="store_true",
                        help="estimate T0 per experiment (started at the first measured sample)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def _derived(path_opt, args, suffix: str) -> Path:
    if path_opt:
        return Path(path_opt)
    anchor = Path(args.plot or args.out)
    return anchor.with_name(f"{anchor.stem}_{suffix}.png")


def _figure_paths(args, profiles) -> list:
    """(option, target) of every figure, in the order they are written."""
    paths = []
    if args.validate:
        paths.append(("--validate-plot", _derived(args.validate_plot, args, "validation")))
    for name in profiles:
        path = _derived(args.profile_plot, args, f"profile_{name}")
        if args.profile_plot and len(profiles) > 1:
            path = path.with_name(f"{path.stem}_{name}{path.suffix}")
        paths.append(("--profile-plot", path))
    if args.plot:
        paths.append(("--plot", Path(args.plot)))
    return paths


def run(args) -> int:
    """Run ``fit``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit status (0 ok, 1 solver failure; bad input raises).
    """
    from .loops import loop_files, run_loops

    if loop_files(args.logs):   # quasi-static loops: no time column
        return run_loops(args)
    from identification import fit
    from identification.fit import load_logs
    from identification.problem import FitInputError, parse_names
    from identification.settings import FitSettings
    from sma_casadi.model import ModelSettings

    base = parameters_from_args(args)
    estimate = parse_names(args.estimate)
    settings = FitSettings(
        channels=parse_names(args.channels, "--channels") if args.channels else None,
        sigma=parse_assignments(args.sigma, "--sigma"),
        offsets=parse_names(args.offsets, "--offsets") if args.offsets else [],
        bounds=parse_bounds(args.bounds),
        initial_temperature="estimate" if args.fit_initial_temperature else "first",
        starts=args.starts, seed=args.seed,
        max_iterations=args.max_iter, max_step=args.max_step,
        multiple_shooting=args.multiple_shooting, jit=False if args.no_jit else None,
        verbose=not args.quiet)
    profiles = parse_names(args.profile, "--profile") if args.profile else []
    bad = [p for p in profiles if p not in estimate]
    if bad:
        raise FitInputError(f"--profile: {', '.join(bad)} not estimated")
    with Outputs({"LOG.csv": args.logs, "--validate": args.validate,
                  "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        params_out = outputs.file(args.params_out, "--params-out") if args.params_out else None
        figure_paths = [(outputs.file(path, option), path)
                        for option, path in _figure_paths(args, profiles)]
        logs = load_logs(args.logs, args.supply)
        held_out = load_logs(args.validate, args.supply) if args.validate else []
        max_step = args.max_step or ModelSettings().max_step
        for log in logs + held_out:
            check_log(log, max_step)
            if log.ignored_columns and not args.quiet:
                print(f"notice: {log.path}: ignored column(s) {', '.join(log.ignored_columns)}",
                      file=sys.stderr)
        result = fit(logs, estimate, base=base, settings=settings)
        if not result.ok:
            result.save(out)
            outputs.commit(only=[out])   # FIT.json records the failure; nothing else
            print(result.summary())
            print(f"error: {args.out}: fit failed: {result.message}", file=sys.stderr)
            return 1
        figures = []
        if held_out:
            figures.append(result.validate(held_out).plot())
        for name in profiles:
            figures.append(result.profile(name).plot())
        if args.plot:
            figures.append(result.plot())
        from sma_casadi.graphics import save_figure

        result.save(out)
        if params_out is not None:
            result.save_parameters(params_out)
        for fig, (staged, _) in zip(figures, figure_paths, strict=True):
            save_figure(fig, staged)
        outputs.commit()
    print(result.summary())
    written = [args.out] + ([args.params_out] if args.params_out else []) + [
        str(p) for _, p in figure_paths]
    print("wrote " + ", ".join(written))
    return 0

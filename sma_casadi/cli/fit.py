"""``sma-casadi fit``: fit parameters to CSV logs (a thin layer over :func:`identification.fit`)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from .options import (
    MAX_VOLTAGE,
    add_iteration_option,
    check_log,
    integer,
    notice_ignored_columns,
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
  sma-casadi fit wires/*.csv --each --estimate h0,mu_plus --jobs 2 --out wires.json \\
      --table wires.csv
  sma-casadi fit loop_50MPa.csv loop_150MPa.csv \\
      --estimate mu_plus,sigma_plus,mu_minus,sigma_minus,clausius_clapeyron \\
      --out loops.json --plot loops.png --params-out curves.toml
"""

#: Options that mean nothing without another (checked before :func:`run`).
NEEDS = (
    ("--validate-plot", "--validate"), ("--validate-offsets", "--validate"),
    ("--profile-plot", "--profile"), ("--group", "--each"), ("--table", "--each"),
    ("--seed", "--starts"),
    ("--initial-temperature-bounds", ("--fit-initial-temperature",
                                      "--shared-initial-temperature")),
)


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
    parser.add_argument("--estimate", required=True, action="append", metavar="NAMES",
                        help="comma-separated canonical names to estimate, e.g. h0,h2,mu_plus "
                        "(repeatable)")
    parser.add_argument("--channels", action="append", metavar="NAMES",
                        help="measured channels to fit (default: all present), e.g. "
                        "temperature_C,position_mm (repeatable)")
    parser.add_argument("--sigma", action="append", default=[], metavar="CHANNEL=STD",
                        help="noise std of a channel (repeatable); others are estimated from the"
                        " residuals")
    parser.add_argument("--offsets", action="append", metavar="CHANNELS",
                        help="channels with one offset per experiment (nuisance), e.g. "
                        "position_mm (repeatable)")
    parser.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                        help="bounds of an estimated parameter (repeatable)")
    parser.add_argument("--supply", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                        help="PWM supply [V] for logs with duty")
    parser.add_argument("--starts", type=integer(1, 1000),
                        help="number of starts (default 1)")
    parser.add_argument("--seed", type=integer(0),
                        help="seed of the multi-start's start points (default 0)")
    add_iteration_option(parser, 100, "iterations per start", hidden_alias="--max-iterations",
                         lo=0)
    parser.add_argument("--max-step", type=number(0, lo_open=True, unit="s"),
                        help="largest RK4 step [s] (default: min(sample time, thermal time "
                        "constant / 20, the stability bound at the logs' largest voltage))")
    parser.add_argument("--multiple-shooting", type=number(0, lo_open=True, unit="s"),
                        metavar="SEGMENT_S",
                        help="multiple shooting with segments of this length [s] (Ipopt)")
    parser.add_argument("--no-jit", action="store_true",
                        help="do not compile the model to C (slower, same result)")
    parser.add_argument("--validate", nargs="+", action="extend", default=[], metavar="LOG.csv",
                        help="held-out logs: report the prediction RMSE per channel and plot "
                        "(repeatable: --validate B.csv C.csv or --validate B.csv --validate "
                        "C.csv)")
    parser.add_argument("--validate-offsets", choices=("baseline", "fit"),
                        help="offsets of held-out logs: from each log's own baseline (its "
                        "samples before the input first changes; default) or least squares over"
                        " the whole log (optimistic)")
    parser.add_argument("--validate-plot", metavar="FILE.png",
                        help="validation figure (default: next to --plot or --out)")
    parser.add_argument("--profile", action="append", metavar="NAMES",
                        help="profile likelihood of these estimated parameters (and plot; "
                        "repeatable)")
    parser.add_argument("--profile-plot", metavar="FILE.png",
                        help="profile figure (default: next to --plot or --out; with several "
                        "names, the name is appended)")
    parser.add_argument("--out", required=True, metavar="FIT.json", help="fit result (JSON)")
    parser.add_argument("--plot", metavar="FIT.png",
                        help="measured vs fitted signals and residuals")
    parser.add_argument("--params-out", metavar="FILE.toml",
                        help="full parameter set for --params of any command")
    parser.add_argument("--fit-initial-temperature", action="store_true",
                        help="estimate T0 per log without a given T0 (within "
                        "--initial-temperature-bounds)")
    parser.add_argument("--shared-initial-temperature", action="store_true",
                        help="estimate one T0 shared by the logs without a given T0")
    parser.add_argument("--initial-temperature", action="append", default=[],
                        metavar="LOG=T",
                        help="given T0 [°C] of a log (its file stem; repeatable), for fitted "
                        "and held-out logs; overrides a '# initial_temperature_C:' comment")
    parser.add_argument("--initial-temperature-bounds", metavar="LO:HI",
                        help="bounds of an estimated T0 [°C] (default ambient − 5 : ambient + 60)")
    parser.add_argument("--each", action="store_true",
                        help="one fit per log (or per --group); --out is the summary JSON")
    parser.add_argument("--group", action="append", default=[], metavar="GLOB",
                        help="with --each: logs whose file name matches GLOB are fitted "
                        "together (repeatable)")
    parser.add_argument("--jobs", type=integer(1, 1024), metavar="N",
                        help="worker processes: with --each, for the fits (default: the number "
                        "of cores); else for the --starts (default 1: inline)")
    parser.add_argument("--table", metavar="FILE.csv",
                        help="with --each: the summary table as CSV (default: next to --out)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def _t0_bounds(text):
    """``"LO:HI"`` → (lo, hi) [°C], or None."""
    if text is None:
        return None
    from identification.inputs import FitInputError

    lo, sep, hi = text.partition(":")
    try:
        if not sep:
            raise ValueError
        bounds = (float(lo), float(hi))
    except ValueError:
        raise FitInputError(f"--initial-temperature-bounds {text!r}: expected LO:HI "
                            "in °C") from None
    if not bounds[0] < bounds[1]:
        raise FitInputError(f"--initial-temperature-bounds {text!r}: LO must be below HI")
    return bounds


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


def _check_log_lists(logs, validate) -> None:
    """Refuse a log given twice (it would weigh twice) or held out and fitted at once."""
    from ..errors import InputError

    seen = {}
    for path in logs:
        key = Path(path).resolve()
        if key in seen:
            raise InputError(f"LOG.csv {path}: given twice (as {seen[key]}); the fit would "
                             "weigh it twice")
        seen[key] = path
    held = {}
    for path in validate:
        key = Path(path).resolve()
        if key in seen:
            raise InputError(f"--validate {path}: also a fitted log ({seen[key]}); a "
                             "validation needs a log the fit did not see")
        if key in held:
            raise InputError(f"--validate {path}: given twice (as {held[key]})")
        held[key] = path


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

    Raises
    ------
    FitInputError
        For options that exclude each other, a ``--profile`` of a parameter not
        estimated, an ``--initial-temperature`` of an unknown log, or other bad input
        (the command exits 2).
    InputError
        A log given twice, or both fitted and held out (``--validate``).
    """
    from .loops import loop_files, run_loops

    _check_log_lists(args.logs, args.validate)
    if loop_files(args.logs):   # quasi-static loops: no time column
        return run_loops(args)
    from identification import fit
    from identification.fit import load_logs
    from identification.problem import FitInputError, parse_names
    from identification.settings import FitSettings
    from identification.stepchoice import auto_max_step

    base = parameters_from_args(args)
    estimate = parse_names(args.estimate)
    if args.fit_initial_temperature and args.shared_initial_temperature:
        raise FitInputError("--fit-initial-temperature and --shared-initial-temperature "
                            "exclude each other")
    mode = ("estimate" if args.fit_initial_temperature
            else "shared" if args.shared_initial_temperature else "first")
    given_t0 = parse_assignments(args.initial_temperature, "--initial-temperature")
    settings = FitSettings(
        channels=parse_names(args.channels, "--channels") if args.channels else None,
        sigma=parse_assignments(args.sigma, "--sigma"),
        offsets=parse_names(args.offsets, "--offsets") if args.offsets else [],
        bounds=parse_bounds(args.bounds),
        initial_temperature=mode,
        initial_temperatures=given_t0,
        initial_temperature_bounds=_t0_bounds(args.initial_temperature_bounds),
        starts=args.starts or 1, seed=args.seed or 0, jobs=1 if args.each else (args.jobs or 1),
        max_iterations=args.max_iter, max_step=args.max_step,
        multiple_shooting=args.multiple_shooting, jit=False if args.no_jit else None,
        verbose=not args.quiet)
    profiles = parse_names(args.profile, "--profile") if args.profile else []
    bad = [p for p in profiles if p not in estimate]
    if bad:
        raise FitInputError(f"--profile: {', '.join(bad)} not estimated")
    if args.each:
        from .fit_each import run_each

        return run_each(args, estimate, base, settings)
    names = {Path(p).stem for p in args.logs + args.validate}
    unknown = [n for n in given_t0 if n not in names]
    if unknown:
        raise FitInputError(f"--initial-temperature: no log named {', '.join(unknown)}")
    with Outputs({"LOG.csv": args.logs, "--validate": args.validate,
                  "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        params_out = outputs.file(args.params_out, "--params-out") if args.params_out else None
        figure_paths = [(outputs.figure(path, option), path)
                        for option, path in _figure_paths(args, profiles)]
        logs = load_logs(args.logs, args.supply)
        held_out = load_logs(args.validate, args.supply) if args.validate else []
        max_step = args.max_step or auto_max_step(base, [lg.time for lg in logs + held_out],
                                                  [lg.voltage for lg in logs + held_out])
        for log in logs + held_out:
            check_log(log, max_step)
            notice_ignored_columns(log, args.quiet)
        fit_names = {lg.name for lg in logs}
        result = fit(logs, estimate, base=base,
                     settings=replace(settings, initial_temperatures={
                         k: v for k, v in given_t0.items() if k in fit_names}))
        if not result.ok:
            result.save(out)
            outputs.commit(only=[out])   # FIT.json records the failure; nothing else
            print(result.summary())
            print(f"error: {args.out}: fit failed: {result.message}", file=sys.stderr)
            return 1
        figures = []
        if held_out:
            held_names = {lg.name for lg in held_out}
            figures.append(result.validate(
                held_out, offsets=args.validate_offsets or "baseline",
                initial_temperatures={k: v for k, v in given_t0.items() if k in held_names},
            ).plot())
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

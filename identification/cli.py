"""``sma-casadi fit``: fit parameters to CSV logs (a thin layer over :func:`identification.fit`)."""

from __future__ import annotations

import sys
from pathlib import Path

from .problem import FitInputError, parse_names
from .settings import FitSettings

__all__ = ["configure", "run", "parse_assignments", "parse_bounds"]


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
    """
    out = {}
    for item in items or []:
        for part in item.split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            try:
                if not sep or not name.strip():
                    raise ValueError
                out[name.strip()] = float(value)
            except ValueError:
                raise FitInputError(f"{option} {part!r}: expected NAME=NUMBER") from None
    return out


def parse_bounds(items) -> dict:
    """Parse ``["h0=10:100", "mu_plus=60:90"]`` into ``{"h0": (10.0, 100.0), ...}``.

    Parameters
    ----------
    items : iterable of str

    Returns
    -------
    dict of str to (float, float)
    """
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        lo, sep2, hi = value.partition(":")
        try:
            if not (sep and sep2 and name.strip()):
                raise ValueError
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise FitInputError(f"--bounds {item!r}: expected NAME=LO:HI") from None
    return out


def configure(parser) -> None:
    """Add the options of ``fit``."""
    parser.add_argument("logs", nargs="+", metavar="LOG.csv",
                        help="experiment logs fitted together")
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
    parser.add_argument("--supply", type=float, help="PWM supply [V] for logs with duty")
    parser.add_argument("--starts", type=int, default=1, help="number of starts (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="multi-start seed (default 0)")
    parser.add_argument("--max-iterations", type=int, default=100,
                        help="iterations per start (default 100)")
    parser.add_argument("--max-step", type=float, help="largest RK4 step [s] (default 0.001)")
    parser.add_argument("--multiple-shooting", type=float, metavar="SEGMENT_S",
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


def run(args) -> int:
    """Run ``fit``; returns the exit status (0 ok, 1 solver failure, 2 bad input)."""
    from sma_casadi.cli import parameters_from_args

    from . import fit
    from .fit import load_logs

    base = parameters_from_args(args)
    estimate = parse_names(args.estimate)
    if args.starts < 1:
        raise FitInputError(f"--starts must be at least 1, got {args.starts}")
    if args.max_iterations < 0:
        raise FitInputError("--max-iterations must not be negative")
    settings = FitSettings(
        channels=parse_names(args.channels, "--channels") if args.channels else None,
        sigma=parse_assignments(args.sigma, "--sigma"),
        offsets=parse_names(args.offsets, "--offsets") if args.offsets else [],
        bounds=parse_bounds(args.bounds),
        initial_temperature="estimate" if args.fit_initial_temperature else "first",
        starts=args.starts, seed=args.seed,
        max_iterations=args.max_iterations, max_step=args.max_step,
        multiple_shooting=args.multiple_shooting, jit=False if args.no_jit else None,
        verbose=not args.quiet)
    if args.max_step is not None and not args.max_step > 0:
        raise FitInputError("--max-step must be positive")
    if args.multiple_shooting is not None and not args.multiple_shooting > 0:
        raise FitInputError("--multiple-shooting: the segment length must be positive")
    profiles = parse_names(args.profile, "--profile") if args.profile else []
    bad = [p for p in profiles if p not in estimate]
    if bad:
        raise FitInputError(f"--profile: {', '.join(bad)} not estimated")
    logs = load_logs(args.logs, args.supply)
    held_out = load_logs(args.validate, args.supply) if args.validate else []
    for log in logs + held_out:
        if log.ignored_columns and not args.quiet:
            print(f"notice: {log.path}: ignored column(s) {', '.join(log.ignored_columns)}",
                  file=sys.stderr)
    result = fit(logs, estimate, base=base, settings=settings)
    if not result.ok:
        result.save(args.out)
        print(result.summary())
        print(f"error: {args.out}: fit failed: {result.message}", file=sys.stderr)
        return 1
    figures = []
    if held_out:
        validation = result.validate(held_out)
        figures.append((validation.plot(), _derived(args.validate_plot, args, "validation")))
    for name in profiles:
        prof = result.profile(name)
        path = _derived(args.profile_plot, args, f"profile_{name}")
        if args.profile_plot and len(profiles) > 1:
            path = path.with_name(f"{path.stem}_{name}{path.suffix}")
        figures.append((prof.plot(), path))
    if args.plot:
        figures.append((result.plot(), Path(args.plot)))
    # everything computed: write the outputs
    from sma_casadi.graphics import save_figure

    result.save(args.out)
    if args.params_out:
        result.save_parameters(args.params_out)
    for fig, path in figures:
        save_figure(fig, path)
    print(result.summary())
    written = [args.out] + ([args.params_out] if args.params_out else []) + [
        str(p) for _, p in figures]
    print("wrote " + ", ".join(written))
    return 0


"""``sma-casadi codegen``: C code of a controller for embedded targets (see :mod:`mpc.codegen`)."""

from __future__ import annotations

import math
import sys

from sma_casadi.cli import parameters_from_args
from sma_casadi.controllers import ControllerLimits, load_gains
from sma_casadi.errors import InputError

from .codegen import (
    CONTROLLER_KINDS,
    NMPC_VARIANTS,
    CodegenSettings,
    CompilerError,
    build_harness,
    find_c_compiler,
    generate_controller_code,
)


def configure(parser):
    """Add the options of ``codegen``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    parser.add_argument("--controller", required=True, choices=CONTROLLER_KINDS)
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--gains", metavar="GAINS.json",
                        help="gains to bake in (pid, cascade); default: the SIMC rule on the model")
    parser.add_argument("--vmax", type=float, default=10.0, help="supply voltage [V]")
    parser.add_argument("--tmax", type=float, default=90.0, help="temperature limit [°C]")
    parser.add_argument("--sample-time", type=float, default=0.01, help="controller period [s]")
    nmpc = parser.add_argument_group("nmpc (defaults: mpc.nmpc.NMPCSettings)")
    nmpc.add_argument("--horizon", type=int, help="control intervals N")
    nmpc.add_argument("--interval", type=float, help="length of one control interval [s]")
    nmpc.add_argument("--solver", choices=NMPC_VARIANTS,
                      help="rti (default): the real-time iteration the Python NMPC runs "
                      "(needs daqp); sqp: the older sqpmethod + qrqp variant")
    nmpc.add_argument("--max-iter", type=int, help="SQP iterations per sample (--solver sqp)")
    parser.add_argument("--prefix", help="C symbol and file prefix (default sma_<controller>)")
    parser.add_argument("--real", choices=("double", "float"), default="double",
                        help="floating-point type of the generated arithmetic")
    parser.add_argument("--no-harness", action="store_true",
                        help="only the controller sources, no example harness or Makefile")
    parser.add_argument("--build", action="store_true",
                        help="also compile the harness with the system C compiler")


def _limits(args, params) -> ControllerLimits:
    for option, value in (("--vmax", args.vmax), ("--sample-time", args.sample_time)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{option} {value}: must be positive")
    if not args.tmax > params.ambient_temperature:
        raise InputError(f"--tmax {args.tmax}: must exceed the ambient temperature "
                         f"({params.ambient_temperature} °C)")
    return ControllerLimits(sample_time=args.sample_time, vmax=args.vmax, tmax=args.tmax,
                            ambient_temperature=params.ambient_temperature)


def _nmpc_settings(args):
    given = {name: getattr(args, name) for name in ("horizon", "interval", "max_iter")
             if getattr(args, name) is not None}
    if args.controller != "nmpc":
        if given or args.solver:
            option = next(iter(given), "solver")
            raise InputError(f"--{option.replace('_', '-')}: only for nmpc")
        return None
    if "max_iter" in given and args.solver != "sqp":
        raise InputError("--max-iter: only with --solver sqp (rti makes one QP per sample)")
    if any(not (math.isfinite(v) and v > 0) for v in given.values()):
        raise InputError("--horizon, --interval and --max-iter must be positive")
    try:
        from .nmpc import NMPCSettings
    except ModuleNotFoundError:
        raise InputError("nmpc code generation needs mpc.nmpc, which is not available") from None
    return NMPCSettings(**given)


def run(args) -> int:
    """Run ``codegen``; returns the exit status.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options of :func:`configure` and the model-parameter options.
    """
    params = parameters_from_args(args)
    limits = _limits(args, params)
    gains = None
    if args.gains:
        if args.controller == "nmpc":
            raise InputError("--gains: only for pid and cascade")
        kind, gains = load_gains(args.gains)
        if kind != args.controller:
            raise InputError(f"{args.gains}: gains of a {kind!r} controller, "
                             f"not {args.controller!r}")
    if args.build and args.no_harness:
        raise InputError("--build needs the harness (drop --no-harness)")
    if args.build and find_c_compiler() is None:
        raise InputError("--build: no C compiler found (set CC or install cc)")
    settings = CodegenSettings(prefix=args.prefix, real_type=args.real,
                               harness=not args.no_harness)
    code = generate_controller_code(args.controller, args.out, params, limits, gains, settings,
                                    _nmpc_settings(args), args.solver or "rti")
    print(code.summary())
    if args.build:
        try:
            executable = build_harness(code)
        except CompilerError as err:
            print(err, file=sys.stderr)
            raise InputError("--build: the C compiler failed (its output is above)") from None
        print(f"built {executable}")
    elif "makefile" in code.files:
        print(f"build the example: make -C {code.directory}")
    return 0

"""``sma-casadi codegen``: C code of a controller for embedded targets (see :mod:`mpc.codegen`)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from ..errors import InputError
from .options import (
    add_iteration_option,
    add_limit_options,
    integer,
    limits_from_args,
    number,
    parameters_from_args,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ("mpc.codegen",)

EXAMPLES = """\
examples:
  sma-casadi codegen --controller cascade --gains gains_cascade.json --out firmware/ --build
  sma-casadi codegen --controller nmpc --horizon 20 --interval 0.05 --out firmware/
"""


def configure(parser):
    """Add the options of ``codegen``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    from mpc.codegen import CONTROLLER_KINDS, NMPC_VARIANTS

    parser.add_argument("--controller", required=True, choices=CONTROLLER_KINDS)
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--gains", metavar="GAINS.json",
                        help="gains to bake in (pid, cascade); default: the SIMC rule on the model")
    add_limit_options(parser)
    nmpc = parser.add_argument_group("nmpc (defaults: mpc.nmpc.NMPCSettings)")
    nmpc.add_argument("--horizon", type=integer(1, 10000), help="control intervals N")
    nmpc.add_argument("--interval", type=number(0, 60.0, lo_open=True, unit="s"),
                      help="length of one control interval [s]")
    nmpc.add_argument("--solver", choices=NMPC_VARIANTS,
                      help="rti (default): the real-time iteration the Python NMPC runs "
                      "(needs daqp); sqp: the older sqpmethod + qrqp variant")
    add_iteration_option(nmpc, None, "SQP iterations per sample (--solver sqp)")
    parser.add_argument("--prefix", help="C symbol and file prefix (default sma_<controller>)")
    parser.add_argument("--real", choices=("double", "float"), default="double",
                        help="floating-point type of the generated arithmetic")
    parser.add_argument("--no-harness", action="store_true",
                        help="only the controller sources, no example harness or Makefile")
    parser.add_argument("--build", action="store_true",
                        help="also compile the harness with the system C compiler")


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
    try:
        from mpc.nmpc import NMPCSettings
    except ModuleNotFoundError:
        raise InputError("nmpc code generation needs mpc.nmpc, which is not available") from None
    return NMPCSettings(**given)


def run(args) -> int:
    """Run ``codegen``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options of :func:`configure` and the model-parameter options.

    Returns
    -------
    int
        Exit status (0).

    Raises
    ------
    InputError
        For options that do not fit together (``--gains`` of another kind, ``--build``
        without the harness), no C compiler, or a failed build (the command exits 2).
    """
    from mpc.codegen import (
        CodegenSettings,
        CompilerError,
        build_harness,
        find_c_compiler,
        generate_controller_code,
    )

    from ..controllers import load_gains

    params = parameters_from_args(args)
    limits = limits_from_args(args, params)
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
    nmpc_settings = _nmpc_settings(args)
    with Outputs({"--gains": args.gains, "--params": args.params}) as outputs:
        staged = outputs.directory(args.out, "--out")
        code = generate_controller_code(args.controller, staged, params, limits, gains,
                                        settings, nmpc_settings, args.solver or "rti")
        executable = None
        if args.build:
            try:
                executable = build_harness(code)
            except CompilerError as err:
                print(err, file=sys.stderr)
                raise InputError("--build: the C compiler failed (its output is above)") from None
        outputs.commit()
    target = Path(args.out)
    code = dataclasses.replace(code, directory=target,
                               files={role: target / path.name
                                      for role, path in code.files.items()})
    print(code.summary())
    if executable is not None:
        print(f"built {target / executable.name}")
    elif "makefile" in code.files:
        print(f"build the example: make -C {code.directory}")
    return 0

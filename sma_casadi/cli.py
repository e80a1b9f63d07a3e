"""The ``sma-casadi`` command line: parse, call the library, print a summary, write files.

Each subcommand lives in the module named in :data:`COMMANDS`, which defines
``configure(parser)`` and ``run(args) -> int``; modules are imported only when
their subcommand runs, so ``sma-casadi simulate`` never loads the optimal-control code.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from .errors import InputError

__all__ = ["main", "COMMANDS", "add_parameter_options", "parameters_from_args"]

#: subcommand -> (module, one-line help)
COMMANDS = {
    "simulate": ("sma_casadi.commands.simulate", "simulate an open-loop voltage profile"),
    "bench": ("sma_casadi.commands.bench", "benchmark controllers on sinusoid tracking"),
    "fit": ("identification.cli", "fit parameters to CSV logs"),
    "tune": ("mpc.tune_cli", "autotune PID or cascade gains by trajectory optimisation"),
    "estimate": ("sma_casadi.commands.estimate", "self-sensing: estimate T, ξ, position from v, i"),
    "codegen": ("mpc.codegen_cli", "generate C code of a controller"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def add_parameter_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset``, ``--params`` and repeatable ``--set NAME=VALUE``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    group = parser.add_argument_group("model parameters")
    group.add_argument("--preset", default="paper", help="built-in preset (default: paper)")
    group.add_argument("--params", metavar="FILE", help="TOML/JSON file of canonical names")
    group.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="NAME=VALUE", help="override one parameter (repeatable)")


def parameters_from_args(args):
    """The validated :class:`Parameters` the ``--preset/--params/--set`` options describe.

    Parameters
    ----------
    args : argparse.Namespace
    """
    from .parameters import resolve_parameters

    return resolve_parameters(args.preset, args.params, args.overrides)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (every subcommand configured)."""
    parser = _Parser(prog="sma-casadi", description="SMA wire actuators on CasADi: simulate, "
                     "fit, tune, bench, estimate, codegen. `sma-casadi COMMAND --help` for each.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"sma-casadi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module, help_) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as err:
            # Skip a subcommand whose package is not installed, not one that is broken.
            if err.name is None or not module.startswith(err.name):
                raise
            continue
        cmd = sub.add_parser(name, help=help_, description=help_)
        add_parameter_options(cmd)
        mod.configure(cmd)
        cmd.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    """Entry point of the console script.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 2 bad input, 130 interrupted.
    """
    original_format = warnings.formatwarning
    warnings.formatwarning = lambda msg, cat, *a, **k: f"warning: {msg}\n"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            args = build_parser().parse_args(argv)
            return int(args._run(args) or 0)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        print(f"error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = original_format


if __name__ == "__main__":
    sys.exit(main())

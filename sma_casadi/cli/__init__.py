"""The ``sma-casadi`` command line: parse, call the library, print a summary, write files.

One module per subcommand (:data:`COMMANDS`), each with ``configure(parser)``,
``run(args) -> int``, ``EXAMPLES`` (the ``--help`` epilog), ``REQUIRES`` (the
packages it imports when configured or run) and optionally ``NEEDS`` (options
that mean nothing without another, refused by :func:`.options.check_needs`
before ``run``: ``--profile-plot needs --profile``); the shared options
live in :mod:`.options`, the output transaction in :mod:`.outputs`, the
interruption handling in :mod:`.signals`. Only the subcommand that runs is
configured and imported, so ``sma-casadi simulate`` never loads ``identification``
or ``mpc``.

Exit status: 0 success, 1 a solver failed, 2 bad input (one line on stderr),
130 interrupted (Ctrl-C), 143 terminated (SIGTERM, 129 SIGHUP); in every case but 0 no output
file is changed.
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings

# BLAS on one thread unless the user says otherwise: the commands' matrices are small,
# and BLAS threads fight the fit's own threads and every other job of a shared machine
# (measured: docs/identification.md, "Speed"). Set before numpy is first imported
# (the package's names load lazily for this).
for _variable in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

from ..errors import ColumnWarning, InputError  # noqa: E402
from . import signals  # noqa: E402
from .options import (  # noqa: E402
    Parser,
    add_parameter_options,
    check_needs,
    parameters_from_args,
)

__all__ = ["main", "console_main", "build_parser", "COMMANDS", "add_parameter_options",
           "parameters_from_args"]

#: subcommand -> (module, one-line help)
COMMANDS = {
    "simulate": ("sma_casadi.cli.simulate", "simulate an open-loop voltage profile"),
    "bench": ("sma_casadi.cli.bench", "benchmark controllers on sinusoid tracking"),
    "fit": ("sma_casadi.cli.fit", "fit parameters to CSV logs"),
    "tune": ("sma_casadi.cli.tune", "autotune PID or cascade gains by trajectory optimisation"),
    "estimate": ("sma_casadi.cli.estimate", "self-sensing: estimate T, ξ, position from v, i"),
    "codegen": ("sma_casadi.cli.codegen", "generate C code of a controller"),
}

_EPILOG = """\
exit status: 0 ok, 1 solver failure, 2 bad input, 130 interrupted; on any failure no
output file changes. Runs are limited to 10^7 samples (SMA_CASADI_MAX_SAMPLES).
"""


def _selected(argv) -> str | None:
    """The subcommand named in ``argv`` (the first word that is one), if any."""
    for word in argv:
        if word in COMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(command: str | None = None) -> Parser:
    """The argument parser.

    Parameters
    ----------
    command : str, optional
        Configure only this subcommand (the others are listed but not imported);
        default: every subcommand.

    Returns
    -------
    argparse.ArgumentParser
    """
    from .. import __version__

    parser = Parser(prog="sma-casadi", epilog=_EPILOG, description="SMA wire actuators on "
                    "CasADi: simulate, fit, tune, bench, estimate, codegen. "
                    "`sma-casadi COMMAND --help` for each.")
    parser.add_argument("--version", action="version", version=f"sma-casadi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name, (module, help_) in COMMANDS.items():
        if command is not None and name != command:
            sub.add_parser(name, help=help_, add_help=False)
            continue
        mod = importlib.import_module(module)
        try:
            for package in getattr(mod, "REQUIRES", ()):
                importlib.import_module(package)
        except ModuleNotFoundError as err:
            # A subcommand whose package is not installed is left out, a broken one is not.
            if err.name is None or err.name.split(".")[0] not in ("identification", "mpc"):
                raise
            continue
        cmd = sub.add_parser(name, help=help_, description=help_,
                             epilog=getattr(mod, "EXAMPLES", None))
        add_parameter_options(cmd)
        mod.configure(cmd)
        cmd.set_defaults(_run=mod.run, _needs=getattr(mod, "NEEDS", ()))
    return parser


def _run(argv) -> int:
    args = build_parser(_selected(argv)).parse_args(argv)
    if not hasattr(args, "_run"):
        raise InputError(f"sma-casadi {args.command}: not available (its package is missing)")
    check_needs(args, args._needs)
    return int(args._run(args) or 0)


def main(argv=None) -> int:
    """Entry point of the console script.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 1 solver failure, 2 bad input, 130 interrupted,
        143 terminated.
    """
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    original_format = warnings.formatwarning
    warnings.formatwarning = lambda msg, cat, *a, **k: f"warning: {msg}\n"
    try:
        with signals.handling(), warnings.catch_warnings():
            warnings.simplefilter("default")
            # The commands print a log's unknown columns themselves, once, with the
            # notice of its unused ones (options.notice_ignored_columns).
            warnings.simplefilter("ignore", ColumnWarning)
            try:
                return _run(argv)
            except Exception as err:
                # A compiler killed by Ctrl-C fails before the interrupt reaches Python.
                signum = signals.interrupt_received()
                if signum is not None:
                    raise signals.interruption(signum) from err
                raise
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        print(f"error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except signals.Terminated as err:
        print("terminated", file=sys.stderr)
        return 128 + err.signum
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = original_format


def console_main() -> int:
    """The console script: :func:`main`, and after an interruption nothing more on stderr.

    After Ctrl-C or SIGTERM the outputs are already rolled back and the one line
    (``interrupted`` / ``terminated``) printed; what remains is the interpreter's
    shutdown, where the threads of a killed worker pool (``--jobs``) may still print
    a traceback of a write to a closed pipe. The standard streams are flushed and
    then pointed at the null device, so that noise cannot follow the one line.

    Returns
    -------
    int
        :func:`main`'s exit status.
    """
    status = main()
    if status in (130, 129, 143):
        sys.stdout.flush()
        sys.stderr.flush()
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
    return status


if __name__ == "__main__":
    sys.exit(console_main())

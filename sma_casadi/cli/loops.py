"""``sma-casadi fit LOOP.csv ...``: quasi-static temperature–strain loops (no time column).

``fit`` hands its arguments here when every file is a loop file
(:func:`identification.loops.is_loop_file`: ``temperature_C`` and ``strain`` or
``position_mm``, no ``time_s``). The major curves (and, with ``stress_MPa`` at two
or more stresses, ``clausius_clapeyron``) are fitted by
:func:`identification.loops.fit_loops`; FIT.json, the ``--params-out`` file and the
``--plot`` figure go through the output transaction like a dynamic fit's.
"""

from __future__ import annotations

import sys

from ..errors import InputError
from .outputs import Outputs

__all__ = ["loop_files", "run_loops", "LOOP_OPTIONS_REFUSED"]

#: Options of ``fit`` that have no meaning for quasi-static loops (attribute, option, default).
LOOP_OPTIONS_REFUSED = (
    ("validate", "--validate", []), ("profile", "--profile", None),
    ("offsets", "--offsets", None), ("channels", "--channels", None),
    ("sigma", "--sigma", []), ("bounds", "--bounds", []), ("supply", "--supply", None),
    ("multiple_shooting", "--multiple-shooting", None),
    ("fit_initial_temperature", "--fit-initial-temperature", False),
    ("max_step", "--max-step", None), ("validate_plot", "--validate-plot", None),
    ("profile_plot", "--profile-plot", None),
)


def loop_files(paths) -> bool:
    """Whether ``fit``'s files are quasi-static loops (all) or time logs (none).

    Parameters
    ----------
    paths : list of str
        The files given to ``fit``.

    Returns
    -------
    bool
        True when every file is a loop file, False when none is.

    Raises
    ------
    InputError
        One line when loop files and time logs are mixed, or a file is missing.
    """
    from pathlib import Path

    from identification.loops import is_loop_file
    from sma_casadi.data import DataError

    for path in paths:   # a file that is not there is neither kind: say so first
        if not Path(path).is_file():
            raise DataError(path, "is a directory" if Path(path).is_dir() else "file not found")
    kinds = {str(p): is_loop_file(p) for p in paths}
    loops = [p for p, k in kinds.items() if k]
    if loops and len(loops) < len(kinds):
        logs = [p for p, k in kinds.items() if not k]
        raise InputError(f"fit: {loops[0]} is a quasi-static loop file (no time_s) but {logs[0]}"
                         " is a time log: fit loops and time logs separately")
    return bool(loops)


def run_loops(args) -> int:
    """Fit the major curves to the loop files of ``fit`` and write its outputs.

    Parameters
    ----------
    args : argparse.Namespace
        ``fit``'s parsed options.

    Returns
    -------
    int
        Exit status (0 ok, 1 solver failure; bad input raises :class:`InputError`).

    Raises
    ------
    InputError
        For an option that does not apply to quasi-static loop files, or fitted curves
        that are not a valid parameter set (nothing written; the command exits 2).
    """
    from identification.loops import fit_loops, read_loop
    from identification.problem import parse_names

    from ..data import write_json
    from ..parameters import ParameterError, save_parameters
    from .options import parameters_from_args

    for attr, option, default in LOOP_OPTIONS_REFUSED:
        if getattr(args, attr, default) not in (default, None):
            raise InputError(f"fit: {option} does not apply to quasi-static loop files")
    if args.starts not in (None, 1):
        raise InputError("fit: --starts does not apply to quasi-static loop files")
    base = parameters_from_args(args)
    estimate = parse_names(args.estimate)
    with Outputs({"LOOP.csv": args.logs, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        params_out = outputs.file(args.params_out, "--params-out") if args.params_out else None
        plot = outputs.file(args.plot, "--plot") if args.plot else None
        loops = [read_loop(path) for path in args.logs]
        result = fit_loops(loops, estimate, base, max_iterations=args.max_iter)
        document = result.to_json()
        if result.status == "failed":
            write_json(out, document)
            outputs.commit(only=[out])
            print(result.summary())
            print(f"error: {args.out}: loop fit failed", file=sys.stderr)
            return 1
        if params_out is not None:
            try:
                result.params.validate()
            except ParameterError as err:
                raise InputError(f"fit: the fitted curves are not a valid parameter set ({err})"
                                 "; nothing written") from None
        write_json(out, document)
        if params_out is not None:
            save_parameters(result.params, params_out)
        if plot is not None:
            from ..graphics import save_figure

            save_figure(result.plot(), plot)
        outputs.commit()
    print(result.summary())
    written = [args.out] + [p for p in (args.params_out, args.plot) if p]
    print("wrote " + ", ".join(written))
    return 0

"""``sma-casadi fit --each``: one fit per log or ``--group``, in parallel, one summary table."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .options import notice_ignored_columns
from .outputs import Outputs

__all__ = ["run_each"]

#: Options of a single fit that mean nothing for a batch.
_SINGLE_ONLY = ("validate", "profile", "plot", "params_out", "validate_plot", "profile_plot")


def run_each(args, estimate, base, settings) -> int:
    """Run ``fit --each``: the groups' fits on the executor seam, then the summary table.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``fit`` options (``--out`` is the summary JSON, ``--table`` the CSV).
    estimate : list of str
        Estimated names.
    base : Parameters
        Fixed values and start of every fit.
    settings : FitSettings
        Settings of every fit.

    Returns
    -------
    int
        0 when every fit converged or stopped at its iteration limit, 1 when one failed.

    Raises
    ------
    FitInputError
        For an option that ``--each`` does not support (the command exits 2).
    """
    from identification.batch import (
        fit_group,
        group_logs,
        group_tasks,
        summary_csv,
        summary_document,
    )
    from identification.inputs import FitInputError
    from sma_casadi.data import atomic_write_text, load_logs, write_json
    from sma_casadi.parallel import make_executor, run_tasks

    for name in _SINGLE_ONLY:
        if getattr(args, name, None):
            raise FitInputError(f"--{name.replace('_', '-')} is not available with --each")
    groups = group_logs(args.logs, args.group)
    for log in load_logs(args.logs, args.supply):   # bad input fails here, before any fit
        notice_ignored_columns(log, args.quiet)
    tasks = group_tasks(groups, estimate, base, settings, args.supply)
    jobs = min(args.jobs or os.cpu_count() or 1, len(tasks))
    table = Path(args.table) if args.table else Path(args.out).with_suffix(".csv")
    with Outputs({"LOG.csv": args.logs, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        csv_path = outputs.file(table, "--table")
        with make_executor(jobs) as executor:
            rows = run_tasks(tasks, fit_group, executor, progress=not args.quiet,
                             desc="fit --each")
        write_json(out, summary_document(rows, estimate, jobs))
        atomic_write_text(csv_path, summary_csv(rows, estimate))
        outputs.commit()
    for row in rows:
        values = ", ".join(f"{n} {p['value']:.6g}" + (f" ± {p['std']:.2g}" if p["std"] else "")
                           for n, p in row["parameters"].items() if p["value"] is not None)
        print(f"{row['group']}: {row['status']}, {values}")
    print(f"wrote {args.out}, {table}")
    failed = [r["group"] for r in rows if r["status"] == "failed"]
    if failed:
        print(f"error: fit failed for {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


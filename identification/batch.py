"""Batch fitting: one fit per log or log group, on the executor seam, one summary table.

``sma-casadi fit --each`` fits every log on its own (or every ``--group`` of logs
together) — a production check of many wires. Each group is one small, picklable
task (:func:`group_tasks`) run by :func:`fit_group` on
:func:`sma_casadi.parallel.run_tasks`, so a process pool (``--jobs N``) or a Dask
cluster runs them in parallel; the compiled model functions are cached per worker
process (:func:`identification.integration.model_functions`). The rows
(:func:`fit_group`'s dicts) make one table: :func:`summary_columns` for the CSV,
:func:`summary_document` for the JSON.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import math
import warnings
from dataclasses import asdict, fields
from pathlib import Path

from sma_casadi.data import ColumnWarning, finite_or_none
from sma_casadi.parameters import Parameters

from .inputs import FitInputError
from .settings import FitSettings

__all__ = ["group_logs", "group_tasks", "fit_group", "summary_columns", "summary_csv",
           "summary_document"]

#: FitSettings fields a batch task carries (plain data; no callables).
_SETTING_FIELDS = tuple(f.name for f in fields(FitSettings)
                        if f.name not in ("progress", "verbose", "model"))


def group_logs(paths, patterns=None) -> dict:
    """Logs grouped for ``--each``: one group per log, or one per ``--group`` pattern.

    Parameters
    ----------
    paths : list of str
        Log files.
    patterns : list of str, optional
        Shell-style globs matched against each log's file name and path
        (``wire_A*``); a log goes to the first pattern that matches.

    Returns
    -------
    dict of str to list of str
        ``{group name: logs}`` in the order given.

    Raises
    ------
    FitInputError
        A pattern matching no log, or a log matching no pattern.
    """
    paths = [str(p) for p in paths]
    if not patterns:
        groups: dict = {}
        for p in paths:
            name, k = Path(p).stem, 2
            while name in groups:
                name, k = f"{Path(p).stem}#{k}", k + 1
            groups[name] = [p]
        return groups
    groups = {pattern: [] for pattern in patterns}
    for p in paths:
        for pattern in patterns:
            if fnmatch.fnmatch(Path(p).name, pattern) or fnmatch.fnmatch(p, pattern):
                groups[pattern].append(p)
                break
        else:
            raise FitInputError(f"--group: {p} matches none of {', '.join(patterns)}")
    empty = [g for g, members in groups.items() if not members]
    if empty:
        raise FitInputError(f"--group {empty[0]}: matches no log")
    return groups


def group_tasks(groups: dict, estimate: list, base: Parameters, settings: FitSettings,
                supply: float | None = None) -> list[dict]:
    """One picklable task per group.

    Parameters
    ----------
    groups : dict of str to list of str
        :func:`group_logs`.
    estimate : list of str
        Estimated names.
    base : Parameters
        Fixed values and start.
    settings : FitSettings
        Settings of every fit (``progress``/``verbose`` dropped; ``model`` must be None).
    supply : float, optional
        PWM supply [V].

    Returns
    -------
    list of dict
        ``{"key", "logs", "estimate", "base", "settings", "supply"}``.
    """
    plain = {k: v for k, v in asdict(settings).items() if k in _SETTING_FIELDS}
    plain["jobs"] = 1                      # the groups run in parallel, not their starts
    plain["threads"] = 1                   # nor their logs (no oversubscription)
    return [{"key": name, "logs": list(logs), "estimate": list(estimate),
             "base": base.to_dict(), "settings": plain, "supply": supply}
            for name, logs in groups.items()]


_num = finite_or_none


def fit_group(task: dict) -> dict:
    """Fit one group (a module-level function, run in a worker).

    The logs' columns outside the contract raise no :class:`~sma_casadi.data.ColumnWarning`
    here, in every worker: read the logs once before (``load_logs``, as ``fit --each``
    does) to hear of them.

    Parameters
    ----------
    task : dict
        From :func:`group_tasks`.

    Returns
    -------
    dict
        ``{"group", "logs", "status", "message", "cost", "iterations", "parameters":
        {name: {"value", "std", "std_robust", "at_bound"}}, "rmse": {channel: rmse},
        "warnings"}`` (JSON-ready).
    """
    from .fit import fit

    settings = FitSettings(**{k: (tuple(v) if k == "initial_temperature_bounds" and v else v)
                              for k, v in task["settings"].items()})
    with warnings.catch_warnings():
        # A log's unknown columns are reported where the logs are first read (fit
        # --each reads them all before it makes the tasks), not again by each worker.
        warnings.simplefilter("ignore", ColumnWarning)
        result = fit(task["logs"], task["estimate"], base=Parameters(**task["base"]),
                     settings=settings, supply=task["supply"])
    return {"group": task["key"], "logs": task["logs"], "status": result.status,
            "message": result.message, "cost": _num(result.cost),
            "iterations": result.iterations,
            "parameters": {n: {"value": _num(result.values[n]), "std": _num(result.std[n]),
                               "std_robust": _num(result.std_robust[n]),
                               "at_bound": bool(result.at_bound[n])} for n in result.estimate},
            "rmse": {c: _num(v) for c, v in result.rmse.items()},
            "warnings": list(result.warnings)}


def summary_columns(rows: list[dict], estimate: list) -> dict:
    """The summary table as CSV columns: group, status, cost, then value/std per parameter.

    Parameters
    ----------
    rows : list of dict
        :func:`fit_group` results.
    estimate : list of str
        Estimated names (column order).

    Returns
    -------
    dict of str to list
        ``group, logs, status, cost, <name>, <name>_std, <name>_std_robust, ...,
        rmse_<channel>``; missing numbers are NaN.
    """
    channels = []
    for row in rows:
        channels += [c for c in row["rmse"] if c not in channels]
    nan = math.nan
    cols = {"group": [r["group"] for r in rows],
            "logs": [";".join(r["logs"]) for r in rows],
            "status": [r["status"] for r in rows],
            "cost": [nan if r["cost"] is None else r["cost"] for r in rows]}
    for n in estimate:
        for suffix, key in (("", "value"), ("_std", "std"), ("_std_robust", "std_robust")):
            cols[n + suffix] = [nan if r["parameters"][n][key] is None
                                else r["parameters"][n][key] for r in rows]
    for c in channels:
        cols[f"rmse_{c}"] = [nan if r["rmse"].get(c) is None else r["rmse"][c] for r in rows]
    return cols


def summary_csv(rows: list[dict], estimate: list) -> str:
    """The summary table as CSV text (:func:`summary_columns`; NaN as an empty cell).

    Parameters
    ----------
    rows : list of dict
        :func:`fit_group` results.
    estimate : list of str
        Estimated names.

    Returns
    -------
    str
    """
    cols = summary_columns(rows, estimate)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(list(cols))
    for k in range(len(rows)):
        writer.writerow(["" if isinstance(v[k], float) and math.isnan(v[k])
                         else (repr(v[k]) if isinstance(v[k], float) else v[k])
                         for v in cols.values()])
    return out.getvalue()


def summary_document(rows: list[dict], estimate: list, jobs: int) -> dict:
    """The summary JSON: ``{"estimate", "jobs", "fits": rows}``.

    Parameters
    ----------
    rows : list of dict
        :func:`fit_group` results.
    estimate : list of str
        Estimated names.
    jobs : int
        Worker processes used (wall times are comparable only at equal counts).

    Returns
    -------
    dict
    """
    return {"estimate": list(estimate), "jobs": int(jobs), "fits": list(rows)}

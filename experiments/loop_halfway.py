"""Half-way temperatures of quasi-static loops, read off the data, against a loop fit.

A check of ``sma-casadi fit LOOP.csv ...`` that needs no model: on each branch of
each loop, the temperature where the signal is half-way between its cold and hot
ends, and (with loops at two or more stresses) the straight line of those
temperatures against the stress, the Clausius–Clapeyron slope seen by eye.
Given FIT.json files of loop fits, it prints the fitted μ± at each loop's stress
(μ± + dT/dσ·σ) beside them.

    python experiments/loop_halfway.py loop_50MPa.csv loop_100MPa.csv \\
        --fit loops.json --out out/halfway.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from identification.loops import read_loop  # noqa: E402
from sma_casadi.data import DataError, json_text  # noqa: E402


def halfway_temperature(temperature, signal, n_end: int = 5) -> dict:
    """Half-way temperature of one branch: where the signal crosses the middle of its ends.

    The cold and hot ends are the means of the branch's ``n_end`` coldest and hottest
    points; the branch is sorted by temperature and the first crossing of the middle
    level, going up in temperature, is interpolated linearly.

    Parameters
    ----------
    temperature, signal : array_like
        The branch's points [°C] and signal (strain or position), any order.
    n_end : int
        Points averaged for each end.

    Returns
    -------
    dict
        ``temperature`` [°C], ``cold`` and ``hot`` end levels.

    Raises
    ------
    ValueError
        Fewer than ``2 n_end`` points, or ends that do not differ.
    """
    t, x = np.asarray(temperature, float), np.asarray(signal, float)
    if len(t) < 2 * n_end:
        raise ValueError(f"{len(t)} points on a branch; the half-way needs {2 * n_end}")
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    cold, hot = float(x[:n_end].mean()), float(x[-n_end:].mean())
    if cold == hot:
        raise ValueError("the branch's cold and hot ends are equal: it does not transform")
    fraction = (x - hot) / (cold - hot)            # 1 at the cold end, 0 at the hot end
    k = int(np.nonzero(fraction <= 0.5)[0][0])
    crossing = float(np.interp(0.5, [fraction[k], fraction[k - 1]], [t[k], t[k - 1]]))
    return {"temperature": crossing, "cold": cold, "hot": hot}


def stress_line(stress_mpa, temperature) -> dict:
    """Least-squares straight line of temperatures against stress.

    Parameters
    ----------
    stress_mpa, temperature : array_like
        One value per loop (at least 2).

    Returns
    -------
    dict
        ``slope`` [°C/MPa], ``slope_std`` (NaN with 2 loops), ``at_zero`` [°C],
        ``max_residual`` [°C].
    """
    s, y = np.asarray(stress_mpa, float), np.asarray(temperature, float)
    design = np.column_stack([s, np.ones_like(s)])
    (slope, at_zero), *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ [slope, at_zero]
    dof = len(y) - 2
    std = (float(np.sqrt(residual @ residual / dof / np.sum((s - s.mean()) ** 2)))
           if dof > 0 else float("nan"))
    return {"slope": float(slope), "slope_std": std, "at_zero": float(at_zero),
            "max_residual": float(np.max(np.abs(residual)))}


def fitted_at_stress(fit: dict, name: str, stress_mpa: float | None) -> float:
    """A loop fit's μ± (``mu_plus``/``mu_minus``) at a stress, shifted by its dT/dσ.

    Parameters
    ----------
    fit : dict
        A FIT.json document of a loop fit.
    name : str
        ``"mu_plus"`` or ``"mu_minus"``.
    stress_mpa : float or None
        The loop's stress.

    Returns
    -------
    float
    """
    value = (fit["parameters"][name]["value"] if name in fit["parameters"]
             else fit["fixed"][name])
    cc = (fit["parameters"]["clausius_clapeyron"]["value"]
          if "clausius_clapeyron" in fit["parameters"]
          else fit.get("fixed", {}).get("clausius_clapeyron", 0.0))
    return value + cc * (stress_mpa or 0.0) * 1e6


def main(argv=None) -> int:
    """Print (and optionally write) the loops' half-way temperatures and their stress line.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("loops", nargs="+", help="loop CSV files (as for sma-casadi fit)")
    parser.add_argument("--fit", action="append", default=[],
                        help="FIT.json of a loop fit to compare (repeatable; each loop is "
                             "compared with the first fit whose loops name it)")
    parser.add_argument("--n-end", type=int, default=5, help="points averaged per end")
    parser.add_argument("--out", help="write the table as JSON")
    args = parser.parse_args(argv)
    try:
        loops = [read_loop(path) for path in args.loops]
        fits = [json.loads(Path(p).read_text()) for p in args.fit]
        rows = []
        for loop in loops:
            row = {"loop": loop.name, "stress_MPa": loop.stress_mpa}
            for branch, key in ((True, "heating"), (False, "cooling")):
                mask = loop.heating == branch
                row[key] = halfway_temperature(loop.temperature[mask], loop.signal[mask],
                                               args.n_end)["temperature"]
            own = [f for f in fits if loop.name in f.get("loops", {})]
            if own:
                fit = own[0]
                row["fit_mu_plus"] = fitted_at_stress(fit, "mu_plus", loop.stress_mpa)
                row["fit_mu_minus"] = fitted_at_stress(fit, "mu_minus", loop.stress_mpa)
            rows.append(row)
    except (DataError, ValueError, OSError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{'loop':<24}{'MPa':>9}{'half-way heat':>15}{'half-way cool':>15}"
          f"{'fit mu+':>10}{'fit mu-':>10}")
    for row in rows:
        stress = "" if row["stress_MPa"] is None else f"{row['stress_MPa']:.2f}"
        fitted = "".join(f"{row[k]:>10.2f}" if k in row else f"{'':>10}"
                         for k in ("fit_mu_plus", "fit_mu_minus"))
        print(f"{row['loop']:<24}{stress:>9}{row['heating']:>15.2f}{row['cooling']:>15.2f}"
              + fitted)
    document = {"loops": rows}
    stresses = [row["stress_MPa"] for row in rows]
    if None not in stresses and len(set(stresses)) >= 2:
        for key in ("heating", "cooling"):
            line = stress_line(stresses, [row[key] for row in rows])
            document[f"{key}_line"] = line
            print(f"{key} half-way vs stress: {line['slope']:.4f} ± {line['slope_std']:.4f} "
                  f"°C/MPa ({1 / line['slope']:.2f} MPa/°C), {line['at_zero']:.2f} °C at "
                  f"0 MPa, largest residual {line['max_residual']:.2f} °C")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json_text(document))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Coverage of the reported 95 % intervals under deliberate model error (issue 14 goal).

The truth has thermal expansion (α = 1e-5 /K on the ``paper`` wire: up to
≈ 0.15 mm of position at 80 °C, several times the 0.02 mm noise); the fit's model
has none. For each of ``--seeds`` noise seeds the same two short logs (steps and
PRBS, 6 s at 100 Hz, temperature and position) are drawn again and h0, μ+, σ+, μ−
are fitted. A parameter's interval *covers* when the truth lies inside it.

Intervals: the Fisher (Wald) ``ci95`` every FIT.json has, and the robust
``ci95_robust`` (sandwich/HAC) when the fit result provides it (the key is read
when present, reported as null otherwise). A control run with no model error
(α = 0 in the truth) shows what the same intervals do when the model is right.

Run (≈ 1–2 min)::

    python experiments/coverage.py --seeds 20 --out out/coverage/coverage.json

Goal (issue 14): ≥ 90 % of seeds covered.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time as _time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from identification import fit  # noqa: E402
from identification.synthetic import write_synthetic_logs  # noqa: E402
from sma_casadi.parameters import preset  # noqa: E402

ESTIMATE = ["h0", "mu_plus", "sigma_plus", "mu_minus"]
TRUTH = preset("paper").replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0)
ALPHA = 1e-5
INTERVALS = ("ci95", "ci95_robust")


def one_seed(truth, seed: int, work: Path) -> dict:
    """Fit one noise draw and say which intervals cover the truth.

    Parameters
    ----------
    truth : Parameters
        The wire that made the logs.
    seed : int
        Noise seed.
    work : Path
        Scratch directory of the logs.

    Returns
    -------
    dict
        ``{name: {"value", "std", interval: [lo, hi] or None, "covered_" + interval:
        bool or None}}`` plus ``status``.
    """
    paths = write_synthetic_logs(truth, work / f"seed{seed}", kinds=("steps", "prbs"),
                                 duration=6.0, seed=1000 * seed + 1)
    base = preset("paper").replace(thermal_expansion=0.0)   # the fit's model: no expansion
    result = fit(paths, ESTIMATE, base=base)
    entries = result.to_json()["parameters"]
    out = {"status": result.status}
    for name in ESTIMATE:
        entry = entries[name]
        row = {"value": entry["value"], "std": entry["std"]}
        target = getattr(truth, name)
        for key in INTERVALS:
            interval = entry.get(key)
            row[key] = interval
            row[f"covered_{key}"] = (None if interval is None or None in interval
                                     else bool(interval[0] <= target <= interval[1]))
        out[name] = row
    return out


def bias_in_std(rows, name: str, truth: float) -> dict:
    """Mean error of one parameter over the seeds, in units of the mean Fisher std.

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.
    name : str
        Parameter.
    truth : float
        Its true value.

    Returns
    -------
    dict
        ``mean_error``, ``in_fisher_std`` (mean error / mean std) and
        ``spread_in_fisher_std`` (std of the estimates over seeds / mean std: ≈ 1 when
        the Fisher std is right about the noise).
    """
    values = [r[name]["value"] for r in rows]
    stds = [r[name]["std"] for r in rows if r[name]["std"]]
    mean_std = sum(stds) / len(stds) if stds else float("nan")
    mean = sum(values) / len(values)
    spread = (sum((v - mean) ** 2 for v in values) / max(len(values) - 1, 1)) ** 0.5
    return {"mean_error": mean - truth, "in_fisher_std": (mean - truth) / mean_std,
            "spread_in_fisher_std": spread / mean_std}


def coverage(rows) -> dict:
    """Fraction of seeds covered per parameter and interval (None when not reported).

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.

    Returns
    -------
    dict
        ``{interval: {name: fraction or None, "all": fraction of (seed, name) pairs}}``.
    """
    out = {}
    for key in INTERVALS:
        per, pooled = {}, []
        for name in ESTIMATE:
            flags = [r[name][f"covered_{key}"] for r in rows]
            known = [f for f in flags if f is not None]
            per[name] = sum(known) / len(known) if known and len(known) == len(flags) else None
            pooled += known if len(known) == len(flags) else []
        per["all"] = sum(pooled) / len(pooled) if pooled else None
        out[key] = per
    return out


def main(argv=None) -> int:
    """Run the coverage experiment (model error and control), print and write JSON.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default="out/coverage/coverage.json")
    parser.add_argument("--no-control", action="store_true",
                        help="skip the control run without model error")
    args = parser.parse_args(argv)
    cases = {"model_error": TRUTH.replace(thermal_expansion=ALPHA)}
    if not args.no_control:
        cases["control"] = TRUTH
    report = {"truth": TRUTH.to_dict(), "thermal_expansion_truth": ALPHA,
              "estimate": ESTIMATE, "seeds": args.seeds, "cases": {}}
    with tempfile.TemporaryDirectory() as scratch:
        for label, truth in cases.items():
            started = _time.perf_counter()
            rows = [one_seed(truth, seed, Path(scratch) / label) for seed in range(args.seeds)]
            cov = coverage(rows)
            bias = {n: bias_in_std(rows, n, getattr(truth, n)) for n in ESTIMATE}
            report["cases"][label] = {"coverage": cov, "bias": bias, "seeds": rows,
                                      "wall_time_s": _time.perf_counter() - started}
            for key, per in cov.items():
                cells = ", ".join(f"{n} {'n/a' if v is None else f'{100 * v:.0f} %'}"
                                  for n, v in per.items())
                print(f"{label:<12} {key:<12} {cells}")
            print(f"{label:<12} {'bias':<12} " + ", ".join(
                f"{n} {b['mean_error']:+.3g} = {b['in_fisher_std']:+.1f} std (spread over seeds"
                f" {b['spread_in_fisher_std']:.2f} std)" for n, b in bias.items()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

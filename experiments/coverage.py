"""Coverage of the reported 95 % intervals under deliberate model error (issue 14 goal).

The truth has thermal expansion (α = 1e-5 /K on the ``paper`` wire: up to
≈ 0.15 mm of position at 80 °C, several times the 0.02 mm noise); the fit's model
has none. For each of ``--seeds`` noise seeds the same two short logs (steps and
PRBS, 6 s at 100 Hz, temperature and position) are drawn again and h0, μ+, σ+, μ−
are fitted. A parameter's interval *covers* when the truth lies inside it.

Intervals (each ``value ± 1.96 std`` of one FIT.json key, null when absent): the
Fisher (Wald) ``ci95``, the block-sandwich ``ci95_robust``, the Gaussian-process
model-discrepancy ``ci95_discrepancy`` (:mod:`identification.discrepancy`, Matérn-3/2,
REML) and ``ci95_discrepancy_gls`` (the GLS covariance under the same discrepancy,
centred on the reported estimate). ``--kernels`` adds the discrepancy interval with
other kernels, computed afterwards from the fit (``ci95_discrepancy_<kernel>``) to
show how much the answer depends on that choice, and ``ci95_discrepancy_untested``
is the default kernel without the likelihood-ratio test (every fitted s kept).
``--temperature-variant`` adds ``ci95_discrepancy_temperature``: an exploratory
variant, not in FIT.json, where δ is a Gaussian process in the *model's
temperature* instead of time, one function shared by the logs (Kennedy–O'Hagan's
discrepancy as a function of the model's input/state; dense, all samples of a
channel in one block). For
every interval the mean width relative to Fisher is reported per parameter. A control
run with no model error (α = 0 in the truth) shows what the same intervals do when
the model is right (its T0 is still the first, noisy, temperature sample).

Run (≈ 5 min, ≈ 15 min with ``--temperature-variant``; one BLAS thread keeps the
dense eigendecompositions fast on a shared machine)::

    OMP_NUM_THREADS=1 python experiments/coverage.py --seeds 20 \
        --kernels exponential,se --temperature-variant --out out/coverage/coverage.json

Goal (issue 14): ≥ 90 % of seeds covered. Measured figures: docs/identification.md,
"Coverage under model error".
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time as _time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from identification import fit  # noqa: E402
from identification.discrepancy import (  # noqa: E402
    KERNELS,
    DiscrepancySettings,
    discrepancy_covariance,
)
from identification.report import discrepancy_report  # noqa: E402
from identification.synthetic import write_synthetic_logs  # noqa: E402
from sma_casadi.data import json_text  # noqa: E402
from sma_casadi.parameters import preset  # noqa: E402

ESTIMATE = ["h0", "mu_plus", "sigma_plus", "mu_minus"]
TRUTH = preset("paper").replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0)
ALPHA = 1e-5
#: interval name → the FIT.json std it is ``value ± 1.96 std`` of
INTERVALS = {"ci95": "std", "ci95_robust": "std_robust", "ci95_discrepancy": "std_discrepancy",
             "ci95_discrepancy_gls": "std_discrepancy_gls"}
Z95 = 1.959963984540054


def extra_kernel_std(result, kernel: str, test_level: float = 0.05) -> dict:
    """Discrepancy std of each estimate with other settings, from the finished fit.

    Parameters
    ----------
    result : FitResult
        A converged fit.
    kernel : str
        One of :data:`identification.discrepancy.KERNELS`.
    test_level : float
        Level of the likelihood-ratio test (0: none).

    Returns
    -------
    dict of str to float
    """
    problem = result.problem
    r, jac = problem.raw_residuals(result.u, jacobian=True)
    jac = jac * problem.weights(result.sigma)[:, None]
    disc = discrepancy_report(problem, result.u, result.sigma, jac, r,
                              DiscrepancySettings(kernel=kernel, test_level=test_level))
    diag = disc.covariance.diagonal()[: problem.n_z]
    return {n: float(d ** 0.5 * s) if d >= 0 else float("nan")
            for n, d, s in zip(ESTIMATE, diag, problem.scale, strict=True)}


def temperature_discrepancy_std(result) -> dict:
    """Discrepancy std with δ a Gaussian process in the model's temperature, shared by logs.

    Parameters
    ----------
    result : FitResult
        A converged fit.

    Returns
    -------
    dict of str to float
    """
    problem = result.problem
    r, jac = problem.raw_residuals(result.u, jacobian=True)
    w = problem.weights(result.sigma)
    rw, jw = r * w, jac * w[:, None]
    states = [p["states"]["temperature_C"] for p in result.predictions()]
    by_channel: dict = {}
    for i, channel, sl in problem.layout:
        idx = problem.experiments[i].measured[channel][0]
        by_channel.setdefault(channel, []).append((states[i][idx], rw[sl], jw[sl]))
    series = [(c, np.concatenate([x[0] for x in parts]), np.concatenate([x[1] for x in parts]),
               np.vstack([x[2] for x in parts])) for c, parts in by_channel.items()]
    block = max(len(s[1]) for s in series)
    disc = discrepancy_covariance(series, DiscrepancySettings(max_block=block))
    diag = disc.covariance.diagonal()[: problem.n_z]
    return {n: float(d ** 0.5 * s) if d >= 0 else float("nan")
            for n, d, s in zip(ESTIMATE, diag, problem.scale, strict=True)}


def one_seed(truth, seed: int, work: Path, kernels=(), temperature: bool = False) -> dict:
    """Fit one noise draw and say which intervals cover the truth.

    Parameters
    ----------
    truth : Parameters
        The wire that made the logs.
    seed : int
        Noise seed.
    work : Path
        Scratch directory of the logs.
    kernels : sequence of str
        Extra discrepancy kernels (``ci95_discrepancy_<kernel>``).
    temperature : bool
        Also the temperature-coordinate variant (``ci95_discrepancy_temperature``).

    Returns
    -------
    dict
        ``{name: {"value", "std", interval: [lo, hi] or None, "covered_" + interval:
        bool or None, "width_" + interval: std / Fisher std}}`` plus ``status`` and
        ``discrepancy`` (the fitted s, ℓ, σ per channel).
    """
    paths = write_synthetic_logs(truth, work / f"seed{seed}", kinds=("steps", "prbs"),
                                 duration=6.0, seed=1000 * seed + 1)
    base = preset("paper").replace(thermal_expansion=0.0)   # the fit's model: no expansion
    result = fit(paths, ESTIMATE, base=base)
    doc = result.to_json()
    entries = {n: dict(e) for n, e in doc["parameters"].items()}
    for kernel in kernels:
        for n, std in extra_kernel_std(result, kernel).items():
            entries[n][f"std_discrepancy_{kernel}"] = std
    for n, std in extra_kernel_std(result, DiscrepancySettings().kernel, 0.0).items():
        entries[n]["std_discrepancy_untested"] = std
    if temperature:
        for n, std in temperature_discrepancy_std(result).items():
            entries[n]["std_discrepancy_temperature"] = std
    out = {"status": result.status, "discrepancy": doc.get("discrepancy")}
    for name in ESTIMATE:
        entry = entries[name]
        row = {"value": entry["value"], "std": entry["std"]}
        target = getattr(truth, name)
        for key, std_key in intervals(kernels, temperature).items():
            std = entry.get(std_key)
            ok = std is not None and entry["value"] is not None and std == std
            interval = [entry["value"] - Z95 * std, entry["value"] + Z95 * std] if ok else None
            row[key] = interval
            row[f"covered_{key}"] = (None if interval is None
                                     else bool(interval[0] <= target <= interval[1]))
            row[f"width_{key}"] = std / entry["std"] if ok and entry["std"] else None
        out[name] = row
    return out


def intervals(kernels=(), temperature: bool = False) -> dict:
    """The intervals measured: :data:`INTERVALS` plus one per extra kernel.

    Parameters
    ----------
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the temperature-coordinate variant is measured.

    Returns
    -------
    dict
        interval name → std key.
    """
    out = dict(INTERVALS, ci95_discrepancy_untested="std_discrepancy_untested")
    out.update({f"ci95_discrepancy_{k}": f"std_discrepancy_{k}" for k in kernels})
    if temperature:
        out["ci95_discrepancy_temperature"] = "std_discrepancy_temperature"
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


def coverage(rows, kernels=(), temperature: bool = False) -> dict:
    """Fraction of seeds covered per parameter and interval (None when not reported).

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the temperature-coordinate variant is measured.

    Returns
    -------
    dict
        ``{interval: {name: fraction or None, "all": fraction of (seed, name) pairs}}``.
    """
    out = {}
    for key in intervals(kernels, temperature):
        per, pooled = {}, []
        for name in ESTIMATE:
            flags = [r[name][f"covered_{key}"] for r in rows]
            known = [f for f in flags if f is not None]
            per[name] = sum(known) / len(known) if known and len(known) == len(flags) else None
            pooled += known if len(known) == len(flags) else []
        per["all"] = sum(pooled) / len(pooled) if pooled else None
        out[key] = per
    return out


def widths(rows, kernels=(), temperature: bool = False) -> dict:
    """Mean width of each interval relative to Fisher, per parameter.

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the temperature-coordinate variant is measured.

    Returns
    -------
    dict
        ``{interval: {name: mean std / Fisher std or None}}``.
    """
    out = {}
    for key in intervals(kernels, temperature):
        per = {}
        for name in ESTIMATE:
            w = [r[name][f"width_{key}"] for r in rows if r[name][f"width_{key}"] is not None]
            per[name] = sum(w) / len(w) if w else None
        out[key] = per
    return out


def kernel_list(text: str) -> tuple:
    """``--kernels`` value: comma-separated names of :data:`KERNELS`.

    Parameters
    ----------
    text : str
        E.g. ``"exponential,se"`` (empty: none).

    Returns
    -------
    tuple of str
    """
    names = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in names if k not in KERNELS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown kernel(s) {', '.join(bad)}; "
                                         f"known: {', '.join(KERNELS)}")
    return names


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
    parser.add_argument("--kernels", type=kernel_list, default=(),
                        help="extra discrepancy kernels to compare, e.g. exponential,se")
    parser.add_argument("--temperature-variant", action="store_true",
                        help="also δ as a process in the model's temperature (exploratory)")
    args = parser.parse_args(argv)
    cases = {"model_error": TRUTH.replace(thermal_expansion=ALPHA)}
    if not args.no_control:
        cases["control"] = TRUTH
    report = {"truth": TRUTH.to_dict(), "thermal_expansion_truth": ALPHA,
              "estimate": ESTIMATE, "seeds": args.seeds, "cases": {}}
    with tempfile.TemporaryDirectory() as scratch:
        for label, truth in cases.items():
            started = _time.perf_counter()
            rows = [one_seed(truth, seed, Path(scratch) / label, args.kernels,
                             args.temperature_variant) for seed in range(args.seeds)]
            cov = coverage(rows, args.kernels, args.temperature_variant)
            width = widths(rows, args.kernels, args.temperature_variant)
            bias = {n: bias_in_std(rows, n, getattr(truth, n)) for n in ESTIMATE}
            report["cases"][label] = {"coverage": cov, "width_vs_fisher": width, "bias": bias,
                                      "seeds": rows,
                                      "wall_time_s": _time.perf_counter() - started}
            for key, per in cov.items():
                cells = ", ".join(f"{n} {'n/a' if v is None else f'{100 * v:.0f} %'}"
                                  for n, v in per.items())
                print(f"{label:<12} {key:<30} {cells}")
                cells = ", ".join(f"{n} {'n/a' if v is None else f'{v:.2f}'}"
                                  for n, v in width[key].items())
                print(f"{label:<12} {'  width/Fisher':<30} {cells}")
            print(f"{label:<12} {'bias':<12} " + ", ".join(
                f"{n} {b['mean_error']:+.3g} = {b['in_fisher_std']:+.1f} std (spread over seeds"
                f" {b['spread_in_fisher_std']:.2f} std)" for n, b in bias.items()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(report, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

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
``--cases`` chooses among the model-error cases of :func:`cases` (thermal expansion
``model_error``, ``load_shift``, ``sensor_delay``, ``convection``) and ``control``.
``--state-variants`` adds ``ci95_discrepancy_state_<variant>``: exploratory, not in
FIT.json, δ a reduced-rank Gaussian process in the model's temperature
(``temperature``) or temperature and martensite fraction (``temperature_fraction``),
one function per channel shared by the logs
(:func:`identification.state_discrepancy.state_discrepancy_covariance`).

Run (≈ 5 min, ≈ 15 min with ``--temperature-variant``; one BLAS thread keeps the
dense eigendecompositions fast on a shared machine)::

    OMP_NUM_THREADS=1 python experiments/coverage.py --seeds 20 \
        --kernels exponential,se --temperature-variant --out out/coverage/coverage.json
    OMP_NUM_THREADS=1 python experiments/coverage.py --seeds 20 --cases load_shift \
        --state-variants temperature,temperature_fraction --out out/coverage/load.json

(the second ≈ 4–7 min per case, load average 4–6).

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
from identification.report import discrepancy_report, state_discrepancy_report  # noqa: E402
from identification.synthetic import PROFILES, synthetic_log, write_synthetic_logs  # noqa: E402
from sma_casadi.data import json_text, write_csv  # noqa: E402
from sma_casadi.parameters import preset  # noqa: E402
from sma_casadi.simulator import simulate  # noqa: E402

ESTIMATE = ["h0", "mu_plus", "sigma_plus", "mu_minus"]
TRUTH = preset("paper").replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0)
ALPHA = 1e-5
#: interval name → the FIT.json std it is ``value ± 1.96 std`` of
INTERVALS = {"ci95": "std", "ci95_robust": "std_robust", "ci95_discrepancy": "std_discrepancy",
             "ci95_discrepancy_gls": "std_discrepancy_gls"}
Z95 = 1.959963984540054
#: the fitted model of every case: the paper wire without any of the optional terms
FIT_BASE = preset("paper").replace(thermal_expansion=0.0)
#: load_shift case: NiTi's Clausius–Clapeyron slope [K/Pa] against a bias spring
#: (preload [N], rate [N/m]) on the paper wire (38 µm, 8 mm stroke): 88–106 MPa
LOAD_SHIFT = {"clausius_clapeyron": 1.0 / 6.5e6, "bias_force": 0.1, "bias_spring_rate": 2.5}
#: convection case: the truth's h2 is 25 % above the fitted model's fixed 0.0029
CONVECTION_H2 = 1.25 * 0.0029
#: sensor_delay case: position logged this many samples late
DELAY_SAMPLES = 1
#: state-coordinate variants (--state-variants): name → coordinates of the model's state
STATE_VARIANTS = {"temperature": ("temperature_C",),
                  "temperature_fraction": ("temperature_C", "martensite_fraction")}


def _load_shift_truth():
    """The load_shift truth: zero-stress μ± chosen so that mid-stroke they are TRUTH's."""
    loaded = TRUTH.replace(**LOAD_SHIFT)
    shift = LOAD_SHIFT["clausius_clapeyron"] * loaded.wire_stress(0.5 * TRUTH.stroke)
    return loaded.replace(mu_plus=TRUTH.mu_plus - shift, mu_minus=TRUTH.mu_minus - shift)


def cases() -> dict:
    """The model-error cases: each a term the fitted model lacks and the truth has.

    Returns
    -------
    dict
        label → ``{"truth": Parameters that make the logs, "delay": samples the
        position is logged late, "target": the fitted model's true value of each
        estimated parameter, "missing": what the fitted model lacks}``. The fitted
        model is always :data:`FIT_BASE`. ``target`` is the truth's own value except
        for μ± in ``load_shift``: the transformation temperatures at the mid-stroke
        stress (the temperatures of half transformation under the spring), a
        convention — a fit without the term has no single "true" μ± there.
    """
    own = {n: getattr(TRUTH, n) for n in ESTIMATE}
    return {
        "model_error": {"truth": TRUTH.replace(thermal_expansion=ALPHA), "delay": 0,
                        "target": own, "missing": f"thermal expansion α = {ALPHA:g} /K"},
        "control": {"truth": TRUTH, "delay": 0, "target": own, "missing": "nothing"},
        "load_shift": {"truth": _load_shift_truth(), "delay": 0, "target": own,
                       "missing": "Clausius–Clapeyron shift under a bias spring "
                                  + ", ".join(f"{k} = {v:g}" for k, v in LOAD_SHIFT.items())},
        "sensor_delay": {"truth": TRUTH, "delay": DELAY_SAMPLES, "target": own,
                         "missing": f"position logged {DELAY_SAMPLES} sample(s) late"},
        "convection": {"truth": TRUTH.replace(h2=CONVECTION_H2), "delay": 0, "target": own,
                       "missing": f"h2 = {CONVECTION_H2:g} in the truth, "
                                  f"{FIT_BASE.h2:g} fixed in the fit"},
    }


def write_logs(truth, out_dir: Path, seed: int, delay: int = 0) -> list:
    """The two logs of one seed (steps and PRBS, 6 s at 100 Hz, T and position).

    Parameters
    ----------
    truth : Parameters
        The wire that makes the logs.
    out_dir : Path
        Directory.
    seed : int
        Noise seed of the first log (the second ``seed + 1``).
    delay : int
        Samples the (noisy) position column is shifted late (the first value repeated).

    Returns
    -------
    list of Path
    """
    if delay == 0:
        return write_synthetic_logs(truth, out_dir, kinds=("steps", "prbs"), duration=6.0,
                                    seed=seed)
    paths = []
    for k, kind in enumerate(("steps", "prbs")):
        time, voltage = PROFILES[kind](dt=0.01, duration=6.0)
        columns, comments = synthetic_log(truth, time, voltage, seed=seed + k)
        x = columns["position_mm"]
        columns["position_mm"] = np.r_[np.full(delay, x[0]), x[:-delay]]
        comments.update(profile=kind, position_delay_samples=delay)
        paths.append(write_csv(Path(out_dir) / f"{kind}.csv", columns, comments))
    return paths


def model_error_size(case: dict) -> dict:
    """RMS of the noise-free missing term per log and channel, truth − fitted model at target.

    Parameters
    ----------
    case : dict
        One of :func:`cases`.

    Returns
    -------
    dict
        ``{kind: {"temperature_C": rms, "position_mm": rms}}`` (before any fit absorbs it).
    """
    fitted = FIT_BASE.replace(**case["target"])
    out = {}
    for kind in ("steps", "prbs"):
        time, voltage = PROFILES[kind](dt=0.01, duration=6.0)
        a, b = simulate(case["truth"], time, voltage), simulate(fitted, time, voltage)
        x = a.position
        if case["delay"]:
            x = np.r_[np.full(case["delay"], x[0]), x[:-case["delay"]]]
        out[kind] = {"temperature_C": float(np.sqrt(np.mean((a.temperature - b.temperature) ** 2))),
                     "position_mm": float(np.sqrt(np.mean((x - b.position) ** 2)))}
    return out


def state_discrepancy_std(result, coordinates) -> dict:
    """Std under a reduced-rank discrepancy δ(state) shared by the logs.

    Parameters
    ----------
    result : FitResult
        A converged fit.
    coordinates : sequence of str
        Model outputs used as coordinates (``temperature_C``, ``martensite_fraction``).

    Returns
    -------
    dict of str to float
    """
    problem = result.problem
    r, jac = problem.raw_residuals(result.u, jacobian=True)
    jac = jac * problem.weights(result.sigma)[:, None]
    disc = state_discrepancy_report(problem, result.u, result.sigma, jac, r,
                                    coordinates=coordinates)
    diag = disc.covariance.diagonal()[: problem.n_z]
    return {n: float(d ** 0.5 * s) if d >= 0 else float("nan")
            for n, d, s in zip(ESTIMATE, diag, problem.scale, strict=True)}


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


def one_seed(truth, seed: int, work: Path, kernels=(), temperature: bool = False,
             delay: int = 0, target: dict | None = None, state_variants=()) -> dict:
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
    delay : int
        Samples the position is logged late (:func:`write_logs`).
    target : dict, optional
        The fitted model's true value per estimated parameter (default ``truth``'s).
    state_variants : sequence of str
        Keys of :data:`STATE_VARIANTS` (``ci95_discrepancy_state_<key>``).

    Returns
    -------
    dict
        ``{name: {"value", "std", interval: [lo, hi] or None, "covered_" + interval:
        bool or None, "width_" + interval: std / Fisher std}}`` plus ``status`` and
        ``discrepancy`` (the fitted s, ℓ, σ per channel).
    """
    paths = write_logs(truth, work / f"seed{seed}", 1000 * seed + 1, delay)
    result = fit(paths, ESTIMATE, base=FIT_BASE)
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
    for variant in state_variants:
        for n, std in state_discrepancy_std(result, STATE_VARIANTS[variant]).items():
            entries[n][f"std_discrepancy_state_{variant}"] = std
    out = {"status": result.status, "discrepancy": doc.get("discrepancy")}
    for name in ESTIMATE:
        entry = entries[name]
        row = {"value": entry["value"], "std": entry["std"]}
        goal = getattr(truth, name) if target is None else target[name]
        for key, std_key in intervals(kernels, temperature, state_variants).items():
            std = entry.get(std_key)
            ok = std is not None and entry["value"] is not None and std == std
            interval = [entry["value"] - Z95 * std, entry["value"] + Z95 * std] if ok else None
            row[key] = interval
            row[f"covered_{key}"] = (None if interval is None
                                     else bool(interval[0] <= goal <= interval[1]))
            row[f"width_{key}"] = std / entry["std"] if ok and entry["std"] else None
        out[name] = row
    return out


def intervals(kernels=(), temperature: bool = False, state_variants=()) -> dict:
    """The intervals measured: :data:`INTERVALS` plus one per extra kernel and variant.

    Parameters
    ----------
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the (dense) temperature-coordinate variant is measured.
    state_variants : sequence of str
        Reduced-rank state-coordinate variants (keys of :data:`STATE_VARIANTS`).

    Returns
    -------
    dict
        interval name → std key.
    """
    out = dict(INTERVALS, ci95_discrepancy_untested="std_discrepancy_untested")
    out.update({f"ci95_discrepancy_{k}": f"std_discrepancy_{k}" for k in kernels})
    if temperature:
        out["ci95_discrepancy_temperature"] = "std_discrepancy_temperature"
    out.update({f"ci95_discrepancy_state_{v}": f"std_discrepancy_state_{v}"
                for v in state_variants})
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


def coverage(rows, kernels=(), temperature: bool = False, state_variants=()) -> dict:
    """Fraction of seeds covered per parameter and interval (None when not reported).

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the temperature-coordinate variant is measured.
    state_variants : sequence of str
        Reduced-rank state-coordinate variants.

    Returns
    -------
    dict
        ``{interval: {name: fraction or None, "all": fraction of (seed, name) pairs}}``.
    """
    out = {}
    for key in intervals(kernels, temperature, state_variants):
        per, pooled = {}, []
        for name in ESTIMATE:
            flags = [r[name][f"covered_{key}"] for r in rows]
            known = [f for f in flags if f is not None]
            per[name] = sum(known) / len(known) if known and len(known) == len(flags) else None
            pooled += known if len(known) == len(flags) else []
        per["all"] = sum(pooled) / len(pooled) if pooled else None
        out[key] = per
    return out


def widths(rows, kernels=(), temperature: bool = False, state_variants=()) -> dict:
    """Mean width of each interval relative to Fisher, per parameter.

    Parameters
    ----------
    rows : list of dict
        :func:`one_seed` results.
    kernels : sequence of str
        Extra discrepancy kernels.
    temperature : bool
        Whether the temperature-coordinate variant is measured.
    state_variants : sequence of str
        Reduced-rank state-coordinate variants.

    Returns
    -------
    dict
        ``{interval: {name: mean std / Fisher std or None}}``.
    """
    out = {}
    for key in intervals(kernels, temperature, state_variants):
        per = {}
        for name in ESTIMATE:
            w = [r[name][f"width_{key}"] for r in rows if r[name][f"width_{key}"] is not None]
            per[name] = sum(w) / len(w) if w else None
        out[key] = per
    return out


def _names(text: str, known, what: str, allow_empty: bool) -> tuple:
    """Comma-separated names of ``known`` (an option's value), else an argparse error."""
    names = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in names if k not in known]
    if bad or not (names or allow_empty):
        raise argparse.ArgumentTypeError(f"unknown {what}(s) {', '.join(bad) or '(none)'}; "
                                         f"known: {', '.join(known)}")
    return names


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
    return _names(text, KERNELS, "kernel", allow_empty=True)


def case_list(text: str) -> tuple:
    """``--cases`` value: comma-separated labels of :func:`cases`.

    Parameters
    ----------
    text : str
        E.g. ``"model_error,sensor_delay"``.

    Returns
    -------
    tuple of str
    """
    return _names(text, tuple(cases()), "case", allow_empty=False)


def variant_list(text: str) -> tuple:
    """``--state-variants`` value: comma-separated keys of :data:`STATE_VARIANTS`.

    Parameters
    ----------
    text : str
        E.g. ``"temperature,temperature_fraction"`` (empty: none).

    Returns
    -------
    tuple of str
    """
    return _names(text, tuple(STATE_VARIANTS), "state variant", allow_empty=True)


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
    parser.add_argument("--cases", type=case_list, default=("model_error", "control"),
                        help="comma-separated cases, of " + ", ".join(cases())
                        + " (default model_error,control)")
    parser.add_argument("--state-variants", type=variant_list, default=(),
                        help="reduced-rank δ(state) variants, of " + ", ".join(STATE_VARIANTS))
    args = parser.parse_args(argv)
    chosen = {k: v for k, v in cases().items() if k in args.cases
              and not (k == "control" and args.no_control)}
    variants = args.state_variants
    report = {"truth": TRUTH.to_dict(), "thermal_expansion_truth": ALPHA,
              "estimate": ESTIMATE, "seeds": args.seeds, "cases": {}}
    with tempfile.TemporaryDirectory() as scratch:
        for label, case in chosen.items():
            started = _time.perf_counter()
            rows = [one_seed(case["truth"], seed, Path(scratch) / label, args.kernels,
                             args.temperature_variant, case["delay"], case["target"], variants)
                    for seed in range(args.seeds)]
            cov = coverage(rows, args.kernels, args.temperature_variant, variants)
            width = widths(rows, args.kernels, args.temperature_variant, variants)
            bias = {n: bias_in_std(rows, n, case["target"][n]) for n in ESTIMATE}
            report["cases"][label] = {"missing": case["missing"],
                                      "target": case["target"],
                                      "model_error_rms": model_error_size(case),
                                      "coverage": cov, "width_vs_fisher": width, "bias": bias,
                                      "seeds": rows,
                                      "wall_time_s": _time.perf_counter() - started}
            for key, per in cov.items():
                cells = ", ".join(f"{n} {'n/a' if v is None else f'{100 * v:.0f} %'}"
                                  for n, v in per.items())
                print(f"{label:<12} {key:<30} {cells}", flush=True)
                cells = ", ".join(f"{n} {'n/a' if v is None else f'{v:.2f}'}"
                                  for n, v in width[key].items())
                print(f"{label:<12} {'  width/Fisher':<30} {cells}", flush=True)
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

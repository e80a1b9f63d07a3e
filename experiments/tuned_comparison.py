"""The paper's PID vs cascade comparison with both controllers tuned by the same optimiser.

For each preset and each reference frequency, both the PID and the cascade are
tuned by :func:`mpc.tuning.tune_gains` on that frequency's sinusoid (4 + 3 sin mm,
from the SIMC rule, tmax 90 °C, 10 V; best of the ``--methods`` tuners, by default
Levenberg–Marquardt and Ipopt with L-BFGS, each controller getting the same
treatment), then both the SIMC and the tuned gains are run on the benchmark's
exact simulation (two periods, ≥ 20 s; RMSE over the last period). Question:
does the cascade's advantage survive when both are tuned equally well?

Tuned gains are never reported worse than the rule's: the tuner only returns
gains that beat the start on its own objective (whole-run ISE + effort), but
the table scores the last period's RMSE; where the tuned (or reused) gains
track worse than the SIMC rule there, the row falls back to the SIMC gains and
the table says so.

From ``--slowest-tuned`` (0.05 Hz) up, each frequency is tuned on exactly its
benchmark run (two periods, ≥ 20 s; 40 s at 0.05 Hz). Below it, the runs last
100–400 s, too long to unroll cheaply, and a truncated horizon only sees the
start-up and the first rise (tried: it trades the last period's tracking for a
faster start-up, e.g. 0.009 → 0.42 mm at 0.005 Hz). So slower frequencies
reuse the gains tuned at ``--slowest-tuned`` (quasi-static tracking: the same
loop traversed more slowly); the table marks them.

    .venv/bin/python experiments/tuned_comparison.py [--quick] [--out out/tuned_comparison]
        [--methods lm,ipopt-lbfgs]

Writes ``results.json``, ``table.md`` and ``rmse_vs_frequency.png`` (and every
tuned GAINS file under ``gains/``).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc.tuning import TuningFailed, TuningSettings, tune_gains
from sma_casadi.bench import machine_info
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import gains_from_dict, make_pid_controller
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_gains

PRESETS = ("paper", "flexinol_381um")
FREQS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
QUICK_FREQS = (0.02, 0.2, 1.0)
CONTROLLERS = ("pid", "cascade")
#: tuners the experiment may use: TuningSettings changes
METHODS = {"lm": {"solver": "levenberg-marquardt"},
           "ipopt-gn": {"solver": "ipopt", "hessian": "gauss-newton"},
           "ipopt-lbfgs": {"solver": "ipopt", "hessian": "limited-memory"}}


def evaluate(kind, gains, params, settings, freq):
    """Benchmark metrics of these gains at this frequency (exact controller)."""
    run = run_closed_loop(make_pid_controller(kind, gains, settings.limits(params)), params,
                          Sine(freq), ClosedLoopSettings(sample_time=settings.sample_time))
    return run.metrics.to_dict()


def _fall_back_if_worse(row, simc, tmax):
    """Keep the SIMC gains where the tuned ones track worse on the benchmark metric.

    Only where the SIMC gains respect tmax: elsewhere the tuned gains (which do)
    are kept, and ``simc_exceeds_tmax`` marks the row.
    """
    row["fallback"] = False
    row["simc_exceeds_tmax"] = row["simc"]["max_temperature_C"] > tmax
    if row["tuned"]["rmse_mm"] > row["simc"]["rmse_mm"] and not row["simc_exceeds_tmax"]:
        row.update(fallback=True, rejected_gains=row["tuned_gains"], tuned_gains=simc.to_dict(),
                   rejected=row["tuned"], tuned=row["simc"])
    return row


def run_case(preset_name, freq, kind, base, cap, gains_dir, progress=print, reuse=None,
             methods=("lm", "ipopt-lbfgs")):
    """Tune one controller at one frequency on one preset; returns a result row.

    ``reuse``: a row tuned at another frequency whose gains are evaluated here instead.
    ``methods``: keys of :data:`METHODS`; the best exact objective of their runs is kept.
    """
    params = preset(preset_name)
    reference = Sine(freq)
    settings = replace(base, references=(reference,),
                       duration=min(reference.default_duration(), cap))
    simc = default_gains(kind, params, settings.limits(params))
    row = {"preset": preset_name, "freq_hz": freq, "controller": kind,
           "tuning_duration_s": settings.duration, "simc": evaluate(kind, simc, params,
                                                                   settings, freq),
           "simc_gains": simc.to_dict()}
    start = time.perf_counter()
    if reuse is not None:
        source = reuse.get("rejected_gains", reuse["tuned_gains"])  # what was tuned there
        gains = gains_from_dict(kind, source)
        row.update(status=reuse["status"], tuned_at_hz=reuse["freq_hz"],
                   tuned_gains=source,
                   tuned=evaluate(kind, gains, params, settings, freq),
                   tuning_duration_s=reuse["tuning_duration_s"])
        row["tuning_time_s"] = 0.0
        _fall_back_if_worse(row, simc, settings.tmax)
        if progress:
            progress(f"  {preset_name:>15s} {freq:>6g} Hz {kind:>8s}: RMSE SIMC "
                     f"{row['simc']['rmse_mm']:.3f} -> tuned@{reuse['freq_hz']:g} Hz "
                     f"{row['tuned']['rmse_mm']:.3f} mm"
                     + (" (worse: SIMC kept)" if row["fallback"] else ""))
        return row
    row["tuned_at_hz"] = freq
    try:
        # best of the tuners' runs (the landscape is rugged and each is a local method;
        # both controllers get the same treatment)
        results = []
        for method in methods:
            try:
                results.append((tune_gains(kind, params, replace(settings, **METHODS[method]),
                                           progress=None), method))
            except TuningFailed as err:
                failure = err
        if not results:
            raise failure
        result, method = min(results, key=lambda r: r[0].objective)
        result.save(gains_dir / f"{preset_name}_{kind}_{freq}.json")
        row.update(status="tuned", tuned_gains=result.gains.to_dict(),
                   tuned=evaluate(kind, result.gains, params, settings, freq),
                   tuning_objective=result.objective,
                   tuning_initial_objective=result.initial_objective,
                   method=method, solver_status=result.status,
                   iterations=result.iterations)
    except TuningFailed as err:
        # keep the start: a failed tuning must not count as tuned gains
        row.update(status="failed", reason=str(err), tuned_gains=simc.to_dict(),
                   tuned=row["simc"])
    row["tuning_time_s"] = time.perf_counter() - start
    _fall_back_if_worse(row, simc, settings.tmax)
    if progress:
        progress(f"  {preset_name:>15s} {freq:>6g} Hz {kind:>8s}: RMSE SIMC "
                 f"{row['simc']['rmse_mm']:.3f} -> tuned {row['tuned']['rmse_mm']:.3f} mm, "
                 f"max T {row['tuned']['max_temperature_C']:.1f} °C "
                 f"[{row['status']}{', worse: SIMC kept' if row['fallback'] else ''}, "
                 f"{row['tuning_time_s']:.0f} s]")
    return row


def table(rows) -> str:
    """Markdown table: RMSE of both controllers, SIMC and tuned, and the cascade/PID ratio."""
    lines = ["| preset | f [Hz] | PID SIMC | cascade SIMC | ratio SIMC | PID tuned | "
             "cascade tuned | ratio tuned | max T tuned PID / cascade [°C] |",
             "|---|---|---|---|---|---|---|---|---|"]
    by_key = {(r["preset"], r["freq_hz"], r["controller"]): r for r in rows}
    for p in dict.fromkeys(r["preset"] for r in rows):
        for f in sorted({r["freq_hz"] for r in rows if r["preset"] == p}):
            pid, cas = by_key.get((p, f, "pid")), by_key.get((p, f, "cascade"))
            if not (pid and cas):
                continue

            def mark(r):
                if r["status"] == "failed":
                    return " (failed: SIMC)"
                reused = "" if r["tuned_at_hz"] == r["freq_hz"] else " ¹"
                worse = r["tuned"]["rmse_mm"] > r["simc"]["rmse_mm"]
                return reused + (" ²" if r["fallback"] else "") + (
                    " ³" if r.get("simc_exceeds_tmax") and worse else "")

            ps, cs = pid["simc"]["rmse_mm"], cas["simc"]["rmse_mm"]
            pt, ct = pid["tuned"]["rmse_mm"], cas["tuned"]["rmse_mm"]
            lines.append(f"| {p} | {f:g} | {ps:.3f} | {cs:.3f} | {cs / ps:.2f} | "
                         f"{pt:.3f}{mark(pid)} | {ct:.3f}{mark(cas)} | {ct / pt:.2f} | "
                         f"{pid['tuned']['max_temperature_C']:.1f} / "
                         f"{cas['tuned']['max_temperature_C']:.1f} |")
    lines.append("")
    lines.append("RMSE [mm] over the last period of the benchmark run; ratio = cascade / PID "
                 "(< 1: the cascade tracks better). ¹ gains tuned at the slowest tuned "
                 "frequency, evaluated here. ² the tuned gains tracked worse than the SIMC "
                 "rule's here: SIMC kept (its RMSE shown). ³ tuned RMSE above SIMC's, but "
                 "the SIMC gains exceed tmax here and the tuned ones do not: tuned kept.")
    return "\n".join(lines)


def plot(rows, path, slowest=None):
    """RMSE against frequency, SIMC (dashed) and tuned (solid), one panel per preset.

    Frequencies below ``slowest`` (shaded) reuse the gains tuned at ``slowest``.
    """
    from sma_casadi.graphics import pyplot, save_figure

    plt = pyplot()
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    fig, axes = plt.subplots(1, len(presets), figsize=(5.2 * len(presets), 4), squeeze=False)
    for ax, p in zip(axes[0], presets, strict=True):
        for kind, color in zip(CONTROLLERS, ("C0", "C3"), strict=True):
            mine = sorted((r for r in rows if r["preset"] == p and r["controller"] == kind),
                          key=lambda r: r["freq_hz"])
            f = [r["freq_hz"] for r in mine]
            ax.loglog(f, [r["simc"]["rmse_mm"] for r in mine], "--", color=color, marker="o",
                      mfc="none", label=f"{kind} SIMC")
            ax.loglog(f, [r["tuned"]["rmse_mm"] for r in mine], "-", color=color, marker="o",
                      label=f"{kind} tuned")
        lowest = min(r["freq_hz"] for r in rows)
        if slowest is not None and slowest > lowest:
            ax.axvspan(lowest * 0.9, slowest * 0.95, color="0.5", alpha=0.12,
                       label=f"gains tuned at {slowest:g} Hz")
        ax.set(title=p, xlabel="frequency [Hz]", ylabel="RMSE, last period [mm]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    """Run the sweep and write results.json, table.md and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/tuned_comparison")
    parser.add_argument("--quick", action="store_true",
                        help=f"frequencies {QUICK_FREQS}, 20 s tuning horizons")
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--freqs", help="comma-separated [Hz] (default: the full sweep)")
    parser.add_argument("--tune-cap", type=float, default=40.0,
                        help="longest tuning horizon [s] (default 40)")
    parser.add_argument("--slowest-tuned", type=float, default=0.05,
                        help="slower frequencies reuse the gains tuned here [Hz] (default 0.05)")
    parser.add_argument("--restarts", type=int, default=2,
                        help="restarts per tuning run (default 2)")
    parser.add_argument("--methods", default="lm,ipopt-lbfgs",
                        help=f"tuners, best of them kept ({', '.join(METHODS)}; "
                             "default lm,ipopt-lbfgs)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    freqs = tuple(float(f) for f in args.freqs.split(",")) if args.freqs else (
        QUICK_FREQS if args.quick else FREQS)
    cap = min(20.0, args.tune_cap) if args.quick else args.tune_cap
    base = TuningSettings(verbose=False, restarts=args.restarts)
    methods = tuple(args.methods.split(","))
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        parser.error(f"--methods: unknown {', '.join(unknown)}")
    rows, start = [], time.perf_counter()
    slowest = min((f for f in freqs if f >= args.slowest_tuned), default=min(freqs))
    # tune from the slowest tuned frequency up, then evaluate its gains below it
    order = sorted(freqs, key=lambda f: (f < slowest, f if f >= slowest else -f))
    cases = [(p, f, k) for p in args.presets.split(",") for f in order for k in CONTROLLERS]
    print(f"tuned comparison: {len(cases)} cases ({len(freqs)} frequencies, tuned from "
          f"{slowest:g} Hz up)")
    tuned = {}
    for i, (p, f, k) in enumerate(cases, 1):
        print(f"[{i}/{len(cases)}]", end="")
        row = run_case(p, f, k, base, cap, out / "gains", reuse=tuned.get((p, k))
                       if f < slowest else None, methods=methods)
        if f == slowest:
            tuned[(p, k)] = row
        rows.append(row)
    rows.sort(key=lambda r: (r["preset"], r["freq_hz"], r["controller"]))
    record = {"experiment": "tuned_comparison", "machine": machine_info(),
              "settings": {"tune_cap_s": cap, "freqs": list(freqs), "tmax": base.tmax,
                           "vmax": base.vmax, "objective": base.objective,
                           "effort_weight": base.effort_weight, "substeps": base.substeps,
                           "restarts": base.restarts, "slowest_tuned_hz": slowest,
                           "methods": list(methods)},
              "wall_time_s": time.perf_counter() - start, "rows": rows}
    ratios = {}
    for p in dict.fromkeys(r["preset"] for r in rows):
        for which in ("simc", "tuned"):
            rms = {(r["freq_hz"], r["controller"]): r[which]["rmse_mm"] for r in rows
                   if r["preset"] == p}
            ratio = [rms[(f, "cascade")] / rms[(f, "pid")] for f in freqs]
            ratios[f"{p}/{which}"] = {"geometric_mean_ratio": float(np.exp(np.mean(np.log(
                ratio)))), "cascade_better_at": [f for f, q in zip(freqs, ratio, strict=True)
                                                 if q < 1]}
    record["cascade_over_pid"] = ratios
    atomic_write_text(out / "results.json", json_text(record, indent=2))
    atomic_write_text(out / "table.md", table(rows) + "\n")
    plot(rows, out / "rmse_vs_frequency.png", slowest)
    print(table(rows))
    print(json.dumps(ratios, indent=1))
    print(f"-> {out}/results.json, table.md, rmse_vs_frequency.png "
          f"({record['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

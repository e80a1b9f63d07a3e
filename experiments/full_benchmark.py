"""The full controller benchmark: PID, cascade (default and tuned), NMPC and the oracle.

    python experiments/full_benchmark.py                    # everything (~2.5 h in one process)
    python experiments/full_benchmark.py --quick            # 3 frequencies, paper, no mismatch
    python experiments/full_benchmark.py --gains-dir out/tuned --out-dir out/full_benchmark
    python experiments/full_benchmark.py --presets paper --out-dir out/fb_paper &  # ~75 min each
    python experiments/full_benchmark.py --presets flexinol_381um --out-dir out/fb_thick
    python experiments/full_benchmark.py --merge out/fb_paper out/fb_thick  # -> out/full_benchmark

For each preset (``paper``, ``flexinol_381um``) and frequency, every controller
tracks 4 + 3 sin(2π f t) mm from the cold start (Ts = 10 ms, 0–10 V, tmax 90 °C,
two periods or ≥ 20 s, metrics over the last period). Tuned ``pid`` / ``cascade``
rows appear when ``<gains-dir>/<preset>_<controller>.json`` or
``<gains-dir>/<controller>.json`` (GAINS.json) exists. The mismatch run gives
the plant h0 ±10 % and μ± + 2 °C while the controllers keep the nominal model
at ``--mismatch-freqs`` (with ``--mismatch-oracle`` also the oracle, which knows
the true plant: it is the limit, not a controller). The oracle starts from the
best run of the same scenario and tracks the optimised part of the run (the
lead-in before the window and the window); ``oracle_window`` minimises the
window's error alone (``OracleSettings.lead_weight = 0``), a bound on the
metric itself as far as Ipopt finds it, which exploits the window's start (see
:mod:`mpc.oracle`).

Writes ``<out-dir>/full_benchmark.json`` (BENCH.json rows plus ``preset``,
``scenario``, ``cold_solve_ms``), ``full_benchmark.md`` and
``rmse_vs_frequency_<preset>.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mpc.nmpc import NMPCController
from mpc.oracle import OracleController, settings_for_period
from sma_casadi.bench import machine_info, pid_factory, step_time_stats
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits, load_gains
from sma_casadi.data import atomic_write_text
from sma_casadi.graphics import _pyplot, save_figure
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

FREQS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
QUICK_FREQS = (0.2, 1.0, 2.0)


def tuned_gains(gains_dir, preset_name):
    """``{"pid_tuned": gains, "cascade_tuned": gains}`` for the GAINS files that exist."""
    found = {}
    if gains_dir is None:
        return found
    for kind in ("pid", "cascade"):
        for path in (Path(gains_dir) / f"{preset_name}_{kind}.json",
                     Path(gains_dir) / f"{kind}.json"):
            if path.is_file():
                loaded_kind, gains = load_gains(path)
                if loaded_kind == kind:
                    found[f"{kind}_tuned"] = gains
                    break
    return found


def build(name, model_params, plant_params, limits, gains, freq, guess=None):
    """A controller by benchmark name (the oracle knows the true plant and the run,
    and starts from ``guess``, the best controller's voltage on the same run)."""
    if name == "nmpc":
        return NMPCController(model_params, limits)
    if name in ("oracle", "oracle_window"):
        # oracle_window: only the window's error counts (lead_weight 0), the bound on
        # the metric itself, which exploits the window's start (mpc/oracle.py).
        settings = settings_for_period(Sine(freq).period, plant_params,
                                       0.0 if name == "oracle_window" else 1.0)
        return OracleController(plant_params, limits, settings, reference=Sine(freq),
                                guess_voltage=guess)
    kind = name.removesuffix("_tuned")
    return pid_factory(kind, model_params, limits, gains.get(name))


def run_one(name, model_params, plant_params, limits, gains, freq, guess=None):
    """One run: a row dict (BENCH.json keys plus cold solve) and the result."""
    start = time.perf_counter()
    controller = build(name, model_params, plant_params, limits, gains, freq, guess)
    build_time = time.perf_counter() - start
    controller.name = name
    run = run_closed_loop(controller, plant_params, Sine(freq), ClosedLoopSettings())
    if run.solve_times is not None:
        times = run.solve_times[1:]
        cold = float(run.solve_times[0] * 1e3)
    else:  # symbolic PID: time the step function from Python
        controller.reset([run.position[0], run.temperature[0]])
        times = []
        for k in range(min(2000, run.time.size)):
            t0 = time.perf_counter()
            controller.step(run.time[k], [run.position[k], run.temperature[k]],
                            [run.reference[k]])
            times.append(time.perf_counter() - t0)
        cold = float("nan")
    m = run.metrics
    row = {"controller": name, "freq_hz": float(freq), **m.to_dict(),
           "solve_time_ms": step_time_stats(times), "failures": int(run.failures),
           "build_time_s": build_time, "cold_solve_ms": cold}
    if name.startswith("oracle"):
        solution = controller.solution
        row.update(oracle_status=solution.status, oracle_improved=solution.improved,
                   oracle_guess_rmse_mm=solution.guess_rmse_mm,
                   oracle_solve_time_s=controller.solve_time)
    return row, run


def markdown(rows):
    """The rows as a Markdown table."""
    lines = ["| preset | scenario | controller | f [Hz] | RMSE [mm] | max err [mm] | max T [°C] |"
             " energy [J] | step median [ms] | p99 [ms] | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["solve_time_ms"]
        lines.append(f"| {r['preset']} | {r['scenario']} | {r['controller']} | {r['freq_hz']:g} |"
                     f" {r['rmse_mm']:.3f} | {r['max_abs_error_mm']:.3f} |"
                     f" {r['max_temperature_C']:.1f} | {r['energy_J']:.2f} | {t['median']:.3f} |"
                     f" {t['p99']:.3f} | {r['failures']} |")
    return "\n".join(lines) + "\n"


def plot(rows, preset_name, path):
    """RMSE against frequency: one colour per controller, one line style per scenario."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    mine = [r for r in rows if r["preset"] == preset_name]
    controllers = list(dict.fromkeys(r["controller"] for r in mine))
    scenarios = list(dict.fromkeys(r["scenario"] for r in mine))
    styles = ["o-", "x--", "+:", "s-."]
    for i, name in enumerate(controllers):
        for j, scenario in enumerate(scenarios):
            sel = [r for r in mine if r["scenario"] == scenario and r["controller"] == name]
            if not sel:
                continue
            ax.loglog([r["freq_hz"] for r in sel], [r["rmse_mm"] for r in sel],
                      styles[j % len(styles)], color=f"C{i}", lw=2 if j == 0 else 1,
                      alpha=1.0 if j == 0 else 0.6,
                      label=name if j == 0 else f"{name} ({scenario})")
    ax.set(xlabel="reference frequency [Hz]", ylabel="RMSE over the last period [mm]",
           title=f"sinusoid tracking, {preset_name} (solid: nominal plant)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def write(record, out_dir):
    """full_benchmark.json, .md and one figure per preset."""
    out_dir = Path(out_dir)
    rows = record["rows"]
    atomic_write_text(out_dir / "full_benchmark.json", json.dumps(record, indent=2) + "\n")
    atomic_write_text(out_dir / "full_benchmark.md", markdown(rows))
    for preset_name in record["settings"]["presets"]:
        plot(rows, preset_name, out_dir / f"rmse_vs_frequency_{preset_name}.png")


def merge(directories, out_dir):
    """Concatenate the records of runs made per preset (e.g. one process per core)."""
    missing = [str(Path(d) / "full_benchmark.json") for d in directories
               if not (Path(d) / "full_benchmark.json").is_file()]
    if missing:
        print(f"error: --merge: no {missing[0]} (run the benchmark with --out-dir there first)",
              file=sys.stderr)
        return 2
    records = [json.loads((Path(d) / "full_benchmark.json").read_text()) for d in directories]
    merged = dict(records[0])
    merged["settings"] = dict(records[0]["settings"],
                              presets=[p for r in records for p in r["settings"]["presets"]])
    merged["rows"] = [row for r in records for row in r["rows"]]
    merged["parts"] = [{"directory": str(d), "machine": r["machine"]}
                       for d, r in zip(directories, records, strict=True)]
    write(merged, out_dir)
    print(f"merged {len(merged['rows'])} rows -> {out_dir}/full_benchmark.json, .md, .png")
    return 0


def main(argv=None):
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default="out/full_benchmark")
    parser.add_argument("--gains-dir", default="out/tuned")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--freqs", help="comma-separated [Hz] (default: the nine of the issue)")
    parser.add_argument("--controllers", default="pid,cascade,nmpc,oracle,oracle_window")
    parser.add_argument("--quick", action="store_true",
                        help="paper only, 0.2/1/2 Hz, no mismatch run")
    parser.add_argument("--no-mismatch", action="store_true")
    parser.add_argument("--mismatch-freqs", default="0.05,0.2,0.5,1,2",
                        help="frequencies of the mismatch runs [Hz] (the slow ones take long)")
    parser.add_argument("--mismatch-oracle", action="store_true",
                        help="also solve the oracle on the mismatched plants (slow)")
    parser.add_argument("--merge", nargs="+", metavar="DIR",
                        help="only merge the full_benchmark.json of these directories "
                             "(runs of other presets) into --out-dir")
    args = parser.parse_args(argv)
    out_dir = Path(args.out_dir)
    if args.merge:
        return merge(args.merge, out_dir)
    freqs = tuple(float(f) for f in args.freqs.split(",")) if args.freqs else (
        QUICK_FREQS if args.quick else FREQS)
    presets = ["paper"] if args.quick else args.presets.split(",")
    mismatch = not (args.quick or args.no_mismatch)
    rows = []
    for preset_name in presets:
        nominal = preset(preset_name)
        limits = ControllerLimits.for_parameters(nominal)
        gains = tuned_gains(args.gains_dir, preset_name)
        names = args.controllers.split(",")
        names += [g for g in gains if g.removesuffix("_tuned") in names]
        scenarios = {"nominal": nominal}
        if mismatch:
            shift = {"mu_plus": nominal.mu_plus + 2, "mu_minus": nominal.mu_minus + 2}
            scenarios["h0+10%,mu+2C"] = nominal.replace(h0=1.1 * nominal.h0, **shift)
            scenarios["h0-10%,mu+2C"] = nominal.replace(h0=0.9 * nominal.h0, **shift)
        # Every controller runs before the oracle, whose initial guess is the best run
        # (lowest RMSE) of this scenario and frequency.
        names = sorted(names, key=lambda n: n.startswith("oracle"))
        for scenario, plant in scenarios.items():
            guesses = {}
            run_freqs = freqs if scenario == "nominal" else tuple(
                f for f in (float(x) for x in args.mismatch_freqs.split(",")) if f in freqs)
            for name in names:
                if (name.startswith("oracle") and scenario != "nominal"
                        and not args.mismatch_oracle):
                    continue
                for freq in run_freqs:
                    row, run = run_one(name, nominal, plant, limits, gains, freq,
                                       guesses.get(freq, (None, None))[1])
                    best = guesses.get(freq)
                    if not name.startswith("oracle") and (best is None
                                                          or row["rmse_mm"] < best[0]):
                        guesses[freq] = (row["rmse_mm"], run.voltage)
                    row = {"preset": preset_name, "scenario": scenario, **row}
                    rows.append(row)
                    t = row["solve_time_ms"]
                    print(f"{preset_name:>15s} {scenario:>13s} {name:>14s} {freq:6g} Hz  RMSE "
                          f"{row['rmse_mm']:7.3f} mm  max T {row['max_temperature_C']:6.1f} °C  "
                          f"step {t['median']:.3f}/{t['p99']:.3f} ms  failures "
                          f"{row['failures']}", flush=True)
    record = {"settings": {"freqs": list(freqs), "presets": presets, "sample_time": 0.01,
                           "vmax": 10.0, "tmax": 90.0, "mismatch": mismatch,
                           "mismatch_freqs": args.mismatch_freqs},
              "machine": machine_info(), "rows": rows}
    write(record, out_dir)
    nmpc = [r for r in rows if r["controller"] == "nmpc"]
    if nmpc:
        median = np.median([r["solve_time_ms"]["median"] for r in nmpc])
        worst = max(r["solve_time_ms"]["p99"] for r in nmpc)
        print(f"NMPC step median over runs {median:.3f} ms, worst p99 {worst:.3f} ms")
    print(f"wrote {out_dir}/full_benchmark.json, .md and rmse_vs_frequency_*.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

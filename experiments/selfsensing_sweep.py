"""Self-sensing cascade vs the cascade with sensors over a frequency sweep.

Both use the same default gains (SIMC rule) on the same plant; the self-sensing
one sees only the voltage and a resistance reading with 0.15 Ω rms noise, and
never applies less than the 0.5 V sensing voltage. Reports per frequency the
RMSE of each, their ratio, the true maximum temperature and the estimation
errors, and checks the goal at 0.1 Hz (ratio ≤ 1.5, true T ≤ tmax + 2 °C).

    python experiments/selfsensing_sweep.py            # 0.01 … 1 Hz
    python experiments/selfsensing_sweep.py --quick    # 0.1 and 0.5 Hz

Writes ``out/selfsensing/sweep.json``, ``sweep.md`` and ``sweep.png`` (and
``estimate_<f>.png`` per frequency).
"""

from __future__ import annotations

import argparse
import sys
import time as _time
from pathlib import Path

from sma_casadi.bench import machine_info
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits, make_pid_controller
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.estimator import EstimatorSettings, SensingSettings, bench_factory
from sma_casadi.graphics import new_figure, save_figure
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_gains

FREQS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
QUICK_FREQS = (0.1, 0.5)
GOAL_FREQ, GOAL_RATIO, GOAL_MARGIN_C = 0.1, 1.5, 2.0


def run_sweep(freqs, preset_name="paper", sensing=None, estimator=None, out_dir=None,
              progress=print) -> dict:
    """Run both controllers at every frequency; returns the JSON record.

    Parameters
    ----------
    freqs : sequence of float
        Reference frequencies [Hz].
    preset_name : str
        Plant and model preset (the same: no mismatch).
    sensing : SensingSettings, optional
    estimator : EstimatorSettings, optional
    out_dir : Path, optional
        Where to save one estimate figure per frequency.
    progress : callable or None
    """
    params = preset(preset_name)
    limits = ControllerLimits.for_parameters(params)
    sensing = sensing or SensingSettings()
    estimator = estimator or EstimatorSettings()
    gains = default_gains("cascade", params, limits)
    rows = []
    for freq in freqs:
        reference = Sine(freq)
        loop = ClosedLoopSettings(sample_time=limits.sample_time)
        start = _time.perf_counter()
        sensors = run_closed_loop(make_pid_controller("cascade", gains, limits), params,
                                  reference, loop)
        controller = bench_factory("cascade_selfsensing", params, limits, gains, estimator,
                                   sensing)
        selfsensing = run_closed_loop(controller, params, reference, loop)
        truth = {"temperature_C": selfsensing.temperature, "position_mm": selfsensing.position}
        estimates = controller.estimates(truth)
        errors = estimates.errors(skip=1.0)
        a, b = sensors.metrics, selfsensing.metrics
        row = {"freq_hz": float(freq), "rmse_sensors_mm": a.rmse_mm,
               "rmse_selfsensing_mm": b.rmse_mm, "rmse_ratio": b.rmse_mm / a.rmse_mm,
               "max_temperature_sensors_C": a.max_temperature_C,
               "max_temperature_selfsensing_C": b.max_temperature_C,
               "energy_sensors_J": a.energy_J, "energy_selfsensing_J": b.energy_J,
               "estimation": errors,
               "step_median_ms": float(1e3 * sorted(selfsensing.solve_times)[
                   len(selfsensing.solve_times) // 2]),
               "wall_time_s": _time.perf_counter() - start}
        rows.append(row)
        if out_dir is not None:
            estimates.plot(Path(out_dir) / f"estimate_{float(freq)}.png",
                           title=f"self-sensing cascade at {freq:g} Hz")
        if progress:
            progress(f"  {freq:>6g} Hz  RMSE sensors {a.rmse_mm:6.3f}  self-sensing "
                     f"{b.rmse_mm:6.3f} mm  ratio {row['rmse_ratio']:5.2f}  true max T "
                     f"{b.max_temperature_C:5.1f} °C  T est. RMSE "
                     f"{errors['temperature_C']['rmse']:.2f} °C  ({row['wall_time_s']:.1f} s)")
    goal = next((r for r in rows if abs(r["freq_hz"] - GOAL_FREQ) < 1e-12), None)
    record = {"preset": preset_name, "limits": {"vmax": limits.vmax, "tmax": limits.tmax,
                                                "sample_time": limits.sample_time},
              "sensing": sensing.__dict__, "estimator": estimator.__dict__,
              "gains": gains.to_dict(), "machine": machine_info(), "rows": rows}
    if goal is not None:
        record["goal"] = {
            "freq_hz": GOAL_FREQ, "rmse_ratio": goal["rmse_ratio"],
            "max_true_temperature_C": max(r["max_temperature_selfsensing_C"] for r in rows),
            "ratio_met": goal["rmse_ratio"] <= GOAL_RATIO,
            "temperature_met": all(r["max_temperature_selfsensing_C"]
                                   <= limits.tmax + GOAL_MARGIN_C for r in rows)}
    return record


def markdown(record: dict) -> str:
    """The sweep as a Markdown table, plus the goal line."""
    lines = ["| f [Hz] | RMSE sensors [mm] | RMSE self-sensing [mm] | ratio | max T sensors [°C]"
             " | max T self-sensing (true) [°C] | T est. RMSE [°C] | pos. est. RMSE [mm] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        est = r["estimation"]
        lines.append(f"| {r['freq_hz']:g} | {r['rmse_sensors_mm']:.3f} | "
                     f"{r['rmse_selfsensing_mm']:.3f} | {r['rmse_ratio']:.2f} | "
                     f"{r['max_temperature_sensors_C']:.1f} | "
                     f"{r['max_temperature_selfsensing_C']:.1f} | "
                     f"{est['temperature_C']['rmse']:.2f} | {est['position_mm']['rmse']:.3f} |")
    goal = record.get("goal")
    if goal:
        lines.append("")
        lines.append(f"Goal at {goal['freq_hz']:g} Hz: RMSE ratio {goal['rmse_ratio']:.2f} "
                     f"(≤ {GOAL_RATIO}: {'met' if goal['ratio_met'] else 'NOT met'}); "
                     f"max true temperature over the sweep {goal['max_true_temperature_C']:.1f}"
                     f" °C (≤ tmax + {GOAL_MARGIN_C:g}: "
                     f"{'met' if goal['temperature_met'] else 'NOT met'}).")
    return "\n".join(lines) + "\n"


def plot(record: dict, path) -> Path:
    """RMSE of both controllers and their ratio, and the true max temperature, vs frequency."""
    rows = record["rows"]
    f = [r["freq_hz"] for r in rows]
    fig, axes = new_figure(1, 3, for_file=True, figsize=(13, 3.8))
    axes[0].loglog(f, [r["rmse_sensors_mm"] for r in rows], "o-", label="cascade (sensors)")
    axes[0].loglog(f, [r["rmse_selfsensing_mm"] for r in rows], "s-",
                   label="cascade_selfsensing")
    axes[0].set(xlabel="frequency [Hz]", ylabel="RMSE, last period [mm]")
    axes[1].semilogx(f, [r["rmse_ratio"] for r in rows], "o-")
    axes[1].axhline(GOAL_RATIO, color="k", linestyle=":", label=f"goal {GOAL_RATIO}×")
    axes[1].set(xlabel="frequency [Hz]", ylabel="RMSE ratio self-sensing / sensors")
    axes[2].semilogx(f, [r["max_temperature_sensors_C"] for r in rows], "o-", label="sensors")
    axes[2].semilogx(f, [r["max_temperature_selfsensing_C"] for r in rows], "s-",
                     label="self-sensing (true T)")
    tmax = record["limits"]["tmax"]
    axes[2].axhline(tmax + GOAL_MARGIN_C, color="k", linestyle=":", label="tmax + 2 °C")
    axes[2].set(xlabel="frequency [Hz]", ylabel="max temperature [°C]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv=None) -> int:
    """Command line of the experiment."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"only {QUICK_FREQS} Hz")
    parser.add_argument("--freqs", help="comma-separated frequencies [Hz] (overrides --quick)")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--sensing-voltage", type=float, default=SensingSettings().minimum_voltage)
    parser.add_argument("--resistance-noise", type=float,
                        default=SensingSettings().simulated_resistance_noise,
                        help="noise of the simulated reading and of the filter's model [Ω]")
    parser.add_argument("--out-dir", default="out/selfsensing")
    args = parser.parse_args(argv)
    freqs = (tuple(float(f) for f in args.freqs.split(",")) if args.freqs
             else QUICK_FREQS if args.quick else FREQS)
    out_dir = Path(args.out_dir)
    sensing = SensingSettings(minimum_voltage=args.sensing_voltage,
                              simulated_resistance_noise=args.resistance_noise)
    estimator = EstimatorSettings(resistance_noise=max(args.resistance_noise, 1e-3))
    print(f"self-sensing sweep on {args.preset}: {len(freqs)} frequencies")
    record = run_sweep(freqs, args.preset, sensing, estimator, out_dir)
    atomic_write_text(out_dir / "sweep.json", json_text(record, indent=2))
    table = markdown(record)
    atomic_write_text(out_dir / "sweep.md", table)
    plot(record, out_dir / "sweep.png")
    print(table)
    print(f"-> {out_dir}/sweep.json, sweep.md, sweep.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

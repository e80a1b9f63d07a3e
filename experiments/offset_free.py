"""Offset-free NMPC against the default NMPC and the tuned cascade, nominal and mismatched.

    python experiments/offset_free.py --gains-dir out/tuned --out out/offset_free.json
    python experiments/offset_free.py --presets paper --freqs 0.01,0.05,0.2,1 \\
        --scenarios nominal,mismatch_low,mismatch_high --jobs 2 --out out/of_paper.json

Every controller tracks 4 + 3 sin(2π f t) mm from the cold start (Ts = 10 ms, 0–10 V,
tmax 90 °C, two periods or ≥ 20 s, RMSE over the last period, as
``experiments/full_benchmark.py``). The controllers keep the nominal model of the
preset. Scenarios (the plant):

- ``nominal``: the model itself (``run_closed_loop``, the full benchmark's plant);
- ``mismatch_low``: h0 −15 %, μ± −3 °C, σ± ×1.3, thermal expansion
  (α = 1.1e-5 /K over the wire's length) and a one-sample sensor delay
  (``sma_casadi.plants``);
- ``mismatch_high``: h0 +15 %, μ± +3 °C, σ± ×1.3, the same expansion and delay;
- ``params_low``, ``params_high``: the parameters of those two alone (no expansion,
  no delay), to tell the parametric from the structural mismatch.

Controllers: ``nmpc`` (the default settings), ``nmpc_branch`` and ``nmpc_of_branch``
(``nmpc`` and ``nmpc_of`` with the branch-constrained step,
``branch_constraints="fallback"``), ``nmpc_of`` (``offset_free=True``,
told the rig's sensor delay: ``measurement_delay`` 1 in the mismatch scenarios),
``nmpc_of_unaware`` (not told), ``nmpc_of_output`` (the output disturbance d_y,
``output_disturbance=True``, told the delay), ``cascade_tuned``.

``max_true_T_C`` is the plant's true temperature (recorded inside the delay). The
tuned cascade's gains come from ``<gains-dir>/<preset>_cascade.json``
(``sma-casadi tune --preset P --controller cascade --reference sine:0.2 --out G.json``);
without them the row is skipped. Writes the JSON rows and a Markdown table next to
it. ``--detectability`` prints the PBH rank table of docs/nmpc.md instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

SCENARIOS = ("nominal", "mismatch_low", "mismatch_high", "params_low", "params_high")
CONTROLLERS = ("nmpc", "nmpc_branch", "nmpc_of", "nmpc_of_branch", "nmpc_of_unaware",
               "nmpc_of_output", "cascade_tuned")
EXPANSION = 1.1e-5  # NiTi, 1/K


class TrueTemperature:
    """Innermost plant wrapper: records the true temperature of every sample."""

    def __init__(self, plant, record):
        self.plant, self.record = plant, record

    def reset(self):
        m = self.plant.reset()
        self.record.append(m["temperature_C"])
        return m

    def step(self, voltage_V):
        m = self.plant.step(voltage_V)
        self.record.append(m["temperature_C"])
        return m


def plant_parameters(params, scenario):
    """The plant's parameters of a mismatch scenario (h0, μ±, σ±)."""
    sign = -1.0 if scenario.endswith("_low") else 1.0
    return dataclasses.replace(
        params, h0=params.h0 * (1 + 0.15 * sign), mu_plus=params.mu_plus + 3 * sign,
        mu_minus=params.mu_minus + 3 * sign, sigma_plus=params.sigma_plus * 1.3,
        sigma_minus=params.sigma_minus * 1.3)


def make_controller(name, params, limits, gains_dir, preset_name, delay=0):
    """A controller by name (``delay``: the rig's sensor delay, samples); None when the
    tuned gains are missing."""
    from mpc.nmpc import DisturbanceSettings, NMPCController, NMPCSettings
    from sma_casadi.controllers import load_gains, make_pid_controller
    from sma_casadi.protocols import as_stepped_controller

    # *_branch: with the branch-constrained step (branch_constraints="fallback",
    # docs/nmpc.md "Slow references"; off by default).
    free = {"branch_constraints": "fallback"} if name.endswith("_branch") else {}
    if name in ("nmpc", "nmpc_branch"):
        return NMPCController(params, limits, NMPCSettings(**free), name=name)
    if name.startswith("nmpc_of"):
        # nmpc_of: told the rig's sensor delay; nmpc_of_unaware: not told;
        # nmpc_of_output: the output disturbance d_y (ξ from the model), told the delay.
        disturbance = DisturbanceSettings(
            measurement_delay=0 if name == "nmpc_of_unaware" else delay,
            output_disturbance=name == "nmpc_of_output")
        return NMPCController(params, limits, NMPCSettings(
            offset_free=True, disturbance=disturbance, **free), name=name)
    path = Path(gains_dir or ".") / f"{preset_name}_cascade.json"
    if not path.is_file():
        return None
    kind, gains = load_gains(path)
    return as_stepped_controller(make_pid_controller(kind, gains, limits))


def run_case(case):
    """One (preset, scenario, controller, frequency) run; a JSON row."""
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.model import SMAModel
    from sma_casadi.parameters import preset
    from sma_casadi.plants import Delayed, ModelPlant, ThermalExpansion, run_with_plant
    from sma_casadi.reference import Sine

    preset_name, scenario, name, freq, gains_dir = case
    params = preset(preset_name)
    limits = ControllerLimits()
    delay = 1 if scenario.startswith("mismatch_") else 0
    controller = make_controller(name, params, limits, gains_dir, preset_name, delay)
    if controller is None:
        return None
    reference = Sine(freq)
    start = time.perf_counter()
    if scenario == "nominal":
        run = run_closed_loop(controller, params, reference, ClosedLoopSettings())
        true_t = np.asarray(run.temperature)
    else:
        plant_params = plant_parameters(params, scenario)
        length = float(SMAModel.wire_length(SMAModel.unpack(plant_params.to_vector())))
        record = []

        def factory(sample_time):
            plant = TrueTemperature(ModelPlant(plant_params, sample_time), record)
            if scenario.startswith("params_"):
                return plant
            plant = ThermalExpansion(plant, EXPANSION, length, plant_params.ambient_temperature)
            return Delayed(plant, 1)

        run = run_with_plant(controller, factory, reference, limits.sample_time,
                             vmax=limits.vmax)
        true_t = np.asarray(record)
    wall = time.perf_counter() - start
    window = run.time >= run.time[-1] + limits.sample_time - reference.period - 1e-9
    error = run.position[window] - run.reference[window]
    steps = (np.full(1, np.nan) if run.solve_times is None
             else np.asarray(run.solve_times) * 1e3)
    return {"preset": preset_name, "scenario": scenario, "controller": name, "freq_hz": freq,
            "rmse_mm": float(np.sqrt(np.mean(error**2))),
            "max_abs_error_mm": float(np.max(np.abs(error))),
            "mean_error_mm": float(np.mean(error)),
            "max_true_T_C": float(np.max(true_t)), "tmax_C": limits.tmax,
            "failures": int(getattr(controller, "failures", 0)),
            "step_median_ms": float(np.median(steps)),
            "step_p99_ms": float(np.percentile(steps, 99)),
            "wall_s": wall}


def markdown(rows):
    """One table per (preset, scenario): RMSE [mm] per controller and frequency."""
    lines = []
    keys = sorted({(r["preset"], r["scenario"]) for r in rows},
                  key=lambda k: (k[0], SCENARIOS.index(k[1])))
    for preset_name, scenario in keys:
        sub = [r for r in rows if r["preset"] == preset_name and r["scenario"] == scenario]
        freqs = sorted({r["freq_hz"] for r in sub})
        names = [c for c in CONTROLLERS if any(r["controller"] == c for r in sub)]
        lines += [f"### {preset_name}, {scenario}", "",
                  "RMSE over the last period [mm] (max true T [°C])", "",
                  "| controller | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
                  "|---|" + "---|" * len(freqs)]
        for name in names:
            cells = []
            for f in freqs:
                row = next((r for r in sub if r["controller"] == name and r["freq_hz"] == f), None)
                cells.append("–" if row is None else
                             f"{row['rmse_mm']:.3f} ({row['max_true_T_C']:.1f})")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def detectability_table(presets):
    """Markdown rows of the PBH test (:func:`mpc.nmpc.detectability`) on both branches."""
    import math

    from mpc.nmpc import NMPC, NMPCSettings, detectability
    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.hysteresis import major_curves
    from sma_casadi.model import SMAModel
    from sma_casadi.parameters import preset

    rows = []
    for name in presets:
        p = preset(name)
        formulation = NMPC(p, ControllerLimits(), NMPCSettings(offset_free=True)).formulation
        for t in (p.mu_plus - 1.5 * p.sigma_plus, p.mu_plus, p.mu_minus):
            heat, cool = (float(c) for c in major_curves(t, p.mu_plus, p.sigma_plus,
                                                          p.mu_minus, p.sigma_minus))
            hold = math.sqrt(float(SMAModel().holding_voltage_squared(t, heat, p)))
            for label, state, v in (("heating", (t, heat), hold + 1.0),
                                    ("hold", (t, heat), hold), ("cooling", (t, cool), 0.0)):
                d = detectability(formulation, state, v)
                rows.append(
                    f"| {name} | {label} | {t:.1f} | {state[1]:.3f} | {v:.2f} | "
                    f"{d['temperature_rate']:+.3f} | {d['martensite_rate']:+.2e} | "
                    f"{d['full_rank']} ({d['full_smallest_singular_value']:.1e}) | "
                    f"{d['filter_rank']} ({d['filter_smallest_singular_value']:.1e}) | "
                    f"{d['heat_only_rank']} ({d['heat_only_smallest_singular_value']:.1e}) |")
    return "\n".join(rows)


def main(argv=None):
    """Run the grid (see the module docstring) and write JSON + Markdown."""
    from sma_casadi.data import json_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--freqs", default="0.01,0.05,0.2,1")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--controllers", default="nmpc,nmpc_of,cascade_tuned",
                        help=f"any of {', '.join(CONTROLLERS)}")
    parser.add_argument("--gains-dir", default="out/tuned")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", default="out/offset_free.json")
    parser.add_argument("--detectability", action="store_true",
                        help="print the PBH rank table of the presets and stop")
    args = parser.parse_args(argv)
    if args.detectability:
        print(detectability_table(args.presets.split(",")))
        return
    cases = [(p, s, c, float(f), args.gains_dir) for p in args.presets.split(",")
             for s in args.scenarios.split(",") for f in args.freqs.split(",")
             for c in args.controllers.split(",")]
    # Slowest (lowest frequency, NMPC) first, so that they do not end up alone at the end.
    cases.sort(key=lambda case: (case[3], case[2] == "cascade_tuned"))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    progress = out.with_suffix(".jsonl")
    progress.write_text("")
    rows = []

    def keep(row):
        if row is not None:
            rows.append(row)
            with progress.open("a") as f:
                f.write(json_text(row, indent=None))
            print(f"{row['preset']} {row['scenario']} {row['controller']} {row['freq_hz']:g} Hz: "
                  f"{row['rmse_mm']:.4f} mm, max T {row['max_true_T_C']:.1f} °C", flush=True)

    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            for row in pool.map(run_case, cases):
                keep(row)
    else:
        for case in cases:
            keep(run_case(case))
    out.write_text(json_text({"rows": rows}, indent=1))
    out.with_suffix(".md").write_text(markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()

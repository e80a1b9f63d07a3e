"""How much the NMPC's tracking moves under small changes of its settings and of the start.

    python experiments/nmpc_robustness.py --out out/nmpc_robustness.json
    python experiments/nmpc_robustness.py --preset flexinol_381um --freqs 0.2,1
    python experiments/nmpc_robustness.py --set feedforward_start=False --out out/rob_noff.json
    python experiments/nmpc_robustness.py --set max_substeps=8 --out out/rob_ms8.json

The closed loop of a hysteretic wire is sensitive: one reversal handled late can
dominate a period's RMSE. A single run per frequency is therefore one draw. This
runs the NMPC (default settings except the one varied) for every combination of
``rate_weight`` × {0.8, 1, 1.2} · default, ``guide_weight`` × {0.5, 1, 2} · default
and an initial temperature of ambient or ambient + 1 °C, at each frequency, and
reports the minimum, median and maximum RMSE over the last period (and the median
step time). ``--set
NAME=VALUE`` (repeatable) changes an :class:`~mpc.nmpc.NMPCSettings` field for all
runs (VALUE a Python literal; ``max_substeps=K`` sets the RK4 steps per interval of
the multiple shooting, ``switch_smoothing=E`` the prediction model's switch width,
``NMPCSettings.model``). Writes JSON (every run) and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import itertools
from dataclasses import replace

import numpy as np

from mpc.nmpc import NMPCController, NMPCError, NMPCSettings
from mpc.nmpc.settings import parse_overrides
from sma_casadi.bench import machine_info
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

RATE_FACTORS = (0.8, 1.0, 1.2)
GUIDE_FACTORS = (0.5, 1.0, 2.0)
START_OFFSETS = (0.0, 1.0)


def main(argv=None):
    """Run the sweep; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--freqs", default="0.2,0.5,1")
    parser.add_argument("--out", default="out/nmpc_robustness.json")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="an NMPCSettings field for every run (repeatable)")
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
    except NMPCError as err:
        parser.error(str(err))
    params = preset(args.preset)
    limits = ControllerLimits.for_parameters(params)
    default = NMPCSettings(**overrides)
    runs = []
    for freq in (float(f) for f in args.freqs.split(",")):
        for rate, guide, offset in itertools.product(RATE_FACTORS, GUIDE_FACTORS,
                                                     START_OFFSETS):
            settings = replace(default, rate_weight=rate * default.rate_weight,
                               guide_weight=guide * default.guide_weight)
            controller = NMPCController(params, limits, settings)
            start = (params.ambient_temperature + offset, 1.0)
            run = run_closed_loop(controller, params, Sine(freq),
                                  ClosedLoopSettings(initial_state=start))
            runs.append({"freq_hz": freq, "rate_factor": rate, "guide_factor": guide,
                         "start_offset_C": offset, "rmse_mm": run.metrics.rmse_mm,
                         "max_temperature_C": run.metrics.max_temperature_C,
                         "failures": int(run.failures),
                         "median_step_ms": float(np.median(run.solve_times[1:]) * 1e3)})
            print(f"{freq:5g} Hz  rate ×{rate:<4g} guide ×{guide:<4g} T0 +{offset:g} °C  "
                  f"RMSE {run.metrics.rmse_mm:.3f} mm", flush=True)
    lines = ["| f [Hz] | runs | min RMSE [mm] | median | max | max T [°C] | step [ms] |",
             "|---|---|---|---|---|---|---|"]
    for freq in sorted({r["freq_hz"] for r in runs}):
        rmse = np.array([r["rmse_mm"] for r in runs if r["freq_hz"] == freq])
        peak = max(r["max_temperature_C"] for r in runs if r["freq_hz"] == freq)
        step = np.median([r["median_step_ms"] for r in runs if r["freq_hz"] == freq])
        lines.append(f"| {freq:g} | {rmse.size} | {rmse.min():.3f} | {np.median(rmse):.3f} |"
                     f" {rmse.max():.3f} | {peak:.1f} | {step:.2f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    atomic_write_text(args.out, json_text({"preset": args.preset, "overrides": args.set,
                                           "machine": machine_info(), "runs": runs,
                                           "table": table}, indent=2))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

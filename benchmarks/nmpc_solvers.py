"""NMPC solver comparison: solve time per step and tracking, to choose the default by measurement.

    python benchmarks/nmpc_solvers.py --out out/bench_nmpc_solvers.json
    python benchmarks/nmpc_solvers.py --configs default,ipopt --freqs 1 --duration 5

Each configuration (a name and :class:`~mpc.nmpc.NMPCSettings` overrides) runs the
NMPC in closed loop on the plant (4 + 3 sin(2π f t) mm, Ts = 10 ms, from the cold
start) and reports the solve time per step (``time.perf_counter`` around the call,
median / p99 / max), the cold first solve, the build time, failures and the
tracking metrics. Timings depend on the machine's load: re-run on a quiet machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpc.nmpc import NMPCController, NMPCSettings
from sma_casadi.bench import machine_info, step_time_stats
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

#: name -> NMPCSettings overrides (the default settings are the first entry).
CONFIGS = {
    "default": {},
    "rti-interpreted": {"compile_stages": False},
    "rti-smoothed-jacobian": {"branch_jacobians": False},
    "rti-shifted-start-only": {"coast_fractions": (), "feedforward_start": False},
    "rti-full-step": {"line_search": False},
    "rti-graded-grid": {"grid": "graded"},
    "rti-qpoases": {"qp_solver": "qpoases"},
    "rti-qrqp": {"qp_solver": "qrqp"},
    "rti-no-dual-warm": {"dual_warm_start": False},
    "sqp-qrqp-1iter": {"solver": "sqp-qrqp", "max_iter": 1},
    "sqp-qrqp-3iter": {"solver": "sqp-qrqp", "max_iter": 3},
    "sqp-osqp-1iter": {"solver": "sqp-osqp", "max_iter": 1},
    "ipopt": {"solver": "ipopt", "max_iter": 100},
    "fatrop": {"solver": "fatrop", "max_iter": 100},
}


def run_config(name, overrides, params, freq, duration):
    """One closed-loop run; returns the record of this configuration at this frequency."""
    limits = ControllerLimits.for_parameters(params)
    settings = NMPCSettings(**overrides)
    start = time.perf_counter()
    controller = NMPCController(params, limits, settings)
    build = time.perf_counter() - start
    run = run_closed_loop(controller, params, Sine(freq), ClosedLoopSettings(duration=duration))
    m = run.metrics
    return {"config": name, "overrides": {k: v for k, v in overrides.items()},
            "freq_hz": freq, **m.to_dict(), "solve_time_ms": step_time_stats(run.solve_times[1:]),
            "cold_solve_ms": controller.cold_solve_time * 1e3, "build_time_s": build,
            "failures": controller.failures}


def main(argv=None):
    """Run the comparison; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_nmpc_solvers.json")
    # fatrop needs each stage's constraints to start with the defects (ours start
    # with the path constraint) and fails to build.
    parser.add_argument("--configs", default=",".join(c for c in CONFIGS if c != "fatrop"),
                        help=f"comma-separated, from: {', '.join(CONFIGS)}")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--freqs", default="0.2,1")
    parser.add_argument("--duration", type=float, default=10.0, help="per run [s]")
    args = parser.parse_args(argv)
    records = []
    for preset_name in args.presets.split(","):
        params = preset(preset_name)
        for name in args.configs.split(","):
            for freq in (float(f) for f in args.freqs.split(",")):
                record = {"preset": preset_name,
                          **run_config(name, CONFIGS[name], params, freq, args.duration)}
                records.append(record)
                t = record["solve_time_ms"]
                print(f"{preset_name:>15s} {name:>16s} {freq:5g} Hz  RMSE {record['rmse_mm']:.3f}"
                      f" mm  max T {record['max_temperature_C']:5.1f} °C  median {t['median']:.2f}"
                      f" p99 {t['p99']:.2f} max {t['max']:.2f} ms  cold "
                      f"{record['cold_solve_ms']:.1f} ms  failures {record['failures']}",
                      flush=True)
    summary = {}
    for name in args.configs.split(","):
        rows = [r for r in records if r["config"] == name]
        summary[name] = {"median_ms": float(np.median([r["solve_time_ms"]["median"]
                                                       for r in rows])),
                         "worst_p99_ms": max(r["solve_time_ms"]["p99"] for r in rows),
                         "mean_rmse_mm": float(np.mean([r["rmse_mm"] for r in rows])),
                         "failures": sum(r["failures"] for r in rows)}
    out = {"machine": machine_info(), "duration_s": args.duration, "records": records,
           "summary": summary}
    atomic_write_text(args.out, json_text(out, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

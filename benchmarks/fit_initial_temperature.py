"""Measurement behind the initial-temperature advice: estimate T0 or not, under model error.

Synthetic rig logs that start at rest at the ambient (position only, 50 Hz, a
per-run offset) from a known truth, with a model error the fitted model lacks:
the position gains a thermal-expansion-like term −k·(T − T_amb) (k = 0.5 mm per
60 K, the size issue 14 reports). Fitted on two logs (steps, staircase),
validated on a third (PRBS) with its offset from its own baseline, for three
initial-state rules: T0 = ambient (the default for logs without temperature),
T0 estimated per log within the default bounds, and T0 estimated without
effective bounds. Reported per variant: the fitted T0s, the parameters' errors
against the truth, train and held-out position RMSE, and the warnings about
logs at rest. Writes JSON.

Run: ``python benchmarks/fit_initial_temperature.py --out out/bench_fit_t0.json``
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from identification import FitSettings, fit
from identification.synthetic import PROFILES, synthetic_log
from sma_casadi.data import atomic_write_text, json_text, write_csv
from sma_casadi.parameters import Parameters

TRUTH = Parameters().replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
START = Parameters()
ESTIMATE = ["h0", "mu_plus", "sigma_plus", "mu_minus", "sigma_minus"]
EXPANSION_MM_PER_K = 0.5 / 60.0


def write_logs(directory: Path, duration: float, dt: float) -> dict:
    """Position-only logs with the expansion term and per-run offsets: {kind: path}."""
    paths = {}
    for k, kind in enumerate(("steps", "staircase", "prbs")):
        time, voltage = PROFILES[kind](duration=duration, dt=dt)
        cols, comments = synthetic_log(TRUTH, time, voltage, seed=20 + k,
                                       noise={"temperature_C": 0.0, "position_mm": 0.02})
        rise = cols["temperature_C"] - TRUTH.ambient_temperature
        cols["position_mm"] = cols["position_mm"] - EXPANSION_MM_PER_K * rise + 0.2 * (k + 1)
        del cols["temperature_C"]
        paths[kind] = directory / f"{kind}.csv"
        write_csv(paths[kind], cols, comments)
    return paths


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_fit_t0.json")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--dt", type=float, default=0.02)
    args = parser.parse_args(argv)
    amb = START.ambient_temperature
    variants = {"ambient": FitSettings(offsets=["position_mm"]),
                "estimated_default_bounds": FitSettings(offsets=["position_mm"],
                                                        initial_temperature="estimate"),
                "estimated_wide_bounds": FitSettings(offsets=["position_mm"],
                                                     initial_temperature="estimate",
                                                     initial_temperature_bounds=(amb - 50,
                                                                                 amb + 300))}
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_logs(Path(tmp), args.duration, args.dt)
        for name, settings in variants.items():
            result = fit([paths["steps"], paths["staircase"]], ESTIMATE, base=START,
                         settings=settings)
            val = result.validate([paths["prbs"]])
            rows[name] = {
                "status": result.status,
                "T0_C": {e: d["value"] for e, d in result.initial_temperatures.items()},
                "errors": {n: result.values[n] - getattr(TRUTH, n) for n in ESTIMATE},
                "train_rmse_mm": result.rmse["position_mm"],
                "held_out_rmse_mm": val.rmse["prbs"]["position_mm"],
                "rest_warnings": [w for w in result.warnings if "starts at rest" in w]}
            print(f"{name}: T0 {rows[name]['T0_C'] or 'ambient'}, train rmse "
                  f"{rows[name]['train_rmse_mm']:.4f} mm, held-out rmse "
                  f"{rows[name]['held_out_rmse_mm']:.4f} mm, "
                  f"{len(rows[name]['rest_warnings'])} rest warning(s)")
    doc = {"settings": {"duration_s": args.duration, "dt_s": args.dt, "estimate": ESTIMATE,
                        "expansion_mm_per_K": EXPANSION_MM_PER_K,
                        "truth": {n: getattr(TRUTH, n) for n in ESTIMATE}},
           "results": rows}
    atomic_write_text(Path(args.out), json_text(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

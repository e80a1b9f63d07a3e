"""Which tuner by default: LM vs Ipopt (Gauss–Newton, L-BFGS) over presets, frequencies, loops.

Each case tunes one controller (pid, cascade) on one preset at one frequency
(4 + 3 sin mm, two periods ≥ 20 s, capped at 40 s) from the SIMC rule with each
method, and records the exact re-simulation objective and the wall time. This is
the measurement behind ``TuningSettings.solver``/``hessian``/``sensitivity_window``
defaults (see docs/tuning.md).

    .venv/bin/python benchmarks/tune_methods.py [--out out/bench/tune_methods.json]
        [--presets paper,flexinol_381um] [--freqs 0.05,0.2,1] [--methods lm,...]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

from mpc.tuning import TuningFailed, TuningSettings, tune_gains
from sma_casadi.bench import machine_info
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

#: compared configurations: TuningSettings changes
METHODS = {"lm": {},
           "lm-smoothing-0.3": {"smoothing": 0.3},
           "lm-exact-jacobian": {"sensitivity_window": None},
           "ipopt-gn": {"solver": "ipopt", "hessian": "gauss-newton"},
           "ipopt-lbfgs": {"solver": "ipopt", "hessian": "limited-memory"}}


def main(argv=None) -> int:
    """Run every (preset, frequency, controller, method) and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/tune_methods.json")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--freqs", default="0.05,0.2,1")
    parser.add_argument("--methods", default=",".join(METHODS))
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    for method in methods:
        if method not in METHODS:
            parser.error(f"--methods: unknown {method!r} (expected {', '.join(METHODS)})")
    rows = []
    for name in args.presets.split(","):
        for freq in (float(f) for f in args.freqs.split(",")):
            reference = Sine(freq)
            base = TuningSettings(references=(reference,), verbose=False,
                                  duration=min(reference.default_duration(), 40.0))
            for kind in ("pid", "cascade"):
                line = []
                for method in methods:
                    start = time.perf_counter()
                    row = {"preset": name, "freq_hz": freq, "controller": kind,
                           "method": method}
                    try:
                        result = tune_gains(kind, preset(name), replace(base, **METHODS[method]),
                                            progress=None)
                        row.update(objective=result.objective,
                                   initial_objective=result.initial_objective,
                                   iterations=result.iterations, status=result.status)
                    except TuningFailed as err:
                        row.update(objective=None, status="failed", reason=str(err))
                    row["wall_time_s"] = time.perf_counter() - start
                    rows.append(row)
                    value = "failed" if row["objective"] is None else f"{row['objective']:.4g}"
                    line.append(f"{method} {value} {row['wall_time_s']:.1f}s")
                print(f"{name} {freq:g} Hz {kind}: " + " | ".join(line), flush=True)
    record = {"benchmark": "tune_methods", "machine": machine_info(),
              "load_average": os.getloadavg(), "methods": METHODS, "rows": rows}
    atomic_write_text(Path(args.out), json_text(record, indent=2))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

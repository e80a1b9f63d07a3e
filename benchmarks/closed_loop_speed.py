"""Real-time factor of the closed-loop cascade simulation, and how its cost grows.

    python benchmarks/closed_loop_speed.py --out out/bench_closed_loop_speed.json

Cascade PID (SIMC default gains) tracking 4 + 3 sin(2π·0.2 t) mm at a 10 ms sample
time on the paper preset. For each configuration (default: interpreted CasADi
graph, 10 RK4 substeps; ``jit``: compiled with the system C compiler; ``substeps=4``)
it reports the best of ``--repeats`` wall times for 100 s of simulated time
(excluding the one-off build, reported separately) and the wall time for 10 to
1000 s of simulated time.
"""

from __future__ import annotations

import argparse
import shutil
import time

import numpy as np

from sma_casadi.bench import machine_info
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller


def timed(controller, params, settings, repeats):
    """Best wall time of ``repeats`` runs [s] (after one warm-up run, timed as 'first')."""
    start = time.perf_counter()
    run_closed_loop(controller, params, Sine(0.2), settings)
    first = time.perf_counter() - start
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run_closed_loop(controller, params, Sine(0.2), settings)
        best = min(best, time.perf_counter() - start)
    return first, best


def main(argv=None):
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_closed_loop_speed.json")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    params = preset("paper")
    controller = default_controller("cascade", params)
    configs = {"default": {}, "substeps=4": {"substeps": 4}}
    if shutil.which("cc") or shutil.which("gcc"):
        configs["jit"] = {"jit": True}
    record = {"machine": machine_info(), "simulated_s": 100.0, "sample_time_s": 0.01,
              "configs": {}, "scaling": {}}
    for name, options in configs.items():
        settings = ClosedLoopSettings(duration=100.0, **options)
        first, best = timed(controller, params, settings, args.repeats)
        record["configs"][name] = {"first_run_s": first, "wall_s": best,
                                   "real_time_factor": 100.0 / best}
        print(f"{name:>12s}: 100 s simulated in {best * 1e3:7.1f} ms  "
              f"({100.0 / best:7.0f}× real time; first run incl. build {first:.2f} s)")
    for duration in (10.0, 30.0, 100.0, 300.0, 1000.0):
        _, best = timed(controller, params, ClosedLoopSettings(duration=duration), 2)
        record["scaling"][str(duration)] = {"wall_s": best, "wall_per_simulated_s": best / duration}
        print(f"  {duration:7.0f} s simulated: {best * 1e3:8.1f} ms "
              f"({best / duration * 1e3:.3f} ms per simulated s)")
    atomic_write_text(args.out, json_text(record, indent=2))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()

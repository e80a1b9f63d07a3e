"""Real-time factor per core of batched closed loops (goal: ≥ 10⁴ × real time per core).

    python benchmarks/batch_speed.py --out out/bench_batch_speed.json

PID and cascade (SIMC gains of the paper's wire) on Monte-Carlo plants drawn
around it (``h0=10%,mu_plus=2,sigma_plus=20%``, Latin hypercube, seed 1), each
tracking 4 + 3 sin(2π·0.2 t) mm for 100 s at Ts = 10 ms (10 RK4 substeps per
sample), through :func:`sma_casadi.batch.batch_metrics` (the Monte-Carlo path:
metrics only) for batches of 1, 10, 100 and 1000 plants with each kernel:
``casadi`` (the step mapped over the plants in unrolled chunks, interpreted),
``casadi_jit`` (the same chunk compiled) and ``simd`` (the generated vectorised C
loop). For reference, ``run_closed_loop`` one wire at a time (interpreted and
``jit=True``), and the full-results path (:func:`run_closed_loop_batch`) at 100
plants.

The real-time factor per core is simulated seconds × plants / CPU seconds of the
process (``time.process_time``: all threads, so a busy shared machine inflates
wall time but not this figure); the wall-clock factor is recorded too, with the
load average before and after each measurement, the machine and the core count.
Builds (chunk graphs, JIT, kernel compilation) are timed separately, in a
warm-up run of 1 s simulated, and excluded from the factors.
"""

from __future__ import annotations

import argparse
import os
import time

from sma_casadi.batch import BatchOptions, batch_metrics, run_closed_loop_batch
from sma_casadi.batchkernel import kernel_available
from sma_casadi.bench import machine_info
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.montecarlo import draw_plants, parse_spread
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller

GOAL = 1e4
KERNELS = {"casadi": ("casadi", False), "casadi_jit": ("casadi", True), "simd": ("simd", False)}


def measure(run, simulated: float, plants: int) -> dict:
    """CPU and wall time of ``run()`` and the real-time factors they give."""
    load_before = os.getloadavg()
    cpu, wall = time.process_time(), time.perf_counter()
    run()
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return {"plants": plants, "cpu_s": cpu, "wall_s": wall,
            "real_time_factor_per_core": simulated * plants / cpu,
            "real_time_factor_wall": simulated * plants / wall,
            "load_average_before": list(load_before), "load_average_after":
            list(os.getloadavg())}


def main(argv=None):
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_batch_speed.json")
    parser.add_argument("--sizes", default="1,10,100,1000")
    parser.add_argument("--controllers", default="pid,cascade")
    parser.add_argument("--kernels", default=",".join(KERNELS))
    parser.add_argument("--duration", type=float, default=100.0)
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    kernels = args.kernels.split(",")
    if "simd" in kernels and not kernel_available():
        print("simd: no C compiler with libmvec here; skipped")
        kernels.remove("simd")
    params = preset("paper")
    plants = draw_plants(params, parse_spread("h0=10%,mu_plus=2,sigma_plus=20%"), max(sizes),
                         seed=1)
    duration = args.duration
    record = {"machine": {**machine_info(), "cores": os.cpu_count()}, "goal_per_core": GOAL,
              "simulated_s": duration, "sample_time_s": 0.01, "reference": "Sine(0.2)",
              "spread": "h0=10%,mu_plus=2,sigma_plus=20%", "controllers": {}}
    for kind in args.controllers.split(","):
        controller = default_controller(kind, params)
        entry = record["controllers"][kind] = {"one_wire_at_a_time": {}, "batch_metrics": {},
                                               "builds_s": {}}
        for name, jit in (("interpreted", False), ("jit", True)):
            run_closed_loop(controller, params, Sine(0.2), ClosedLoopSettings(duration=1.0,
                                                                             jit=jit))
            def one(jit=jit, controller=controller):
                run_closed_loop(controller, params, Sine(0.2),
                                ClosedLoopSettings(duration=duration, jit=jit))

            entry["one_wire_at_a_time"][name] = measure(one, duration, 1)
        for name in kernels:
            kernel, jit = KERNELS[name]
            options = BatchOptions(kernel=kernel)
            rows = entry["batch_metrics"][name] = []
            for size in sizes:
                start = time.perf_counter()
                batch_metrics(controller, plants[:size], Sine(0.2),
                              ClosedLoopSettings(duration=1.0, jit=jit), options=options)
                entry["builds_s"][f"{name}_{size}"] = time.perf_counter() - start
                settings = ClosedLoopSettings(duration=duration, jit=jit)
                def run(size=size, settings=settings, options=options, controller=controller):
                    batch_metrics(controller, plants[:size], Sine(0.2), settings, options=options)

                row = measure(run, duration, size)
                rows.append(row)
                print(f"{kind:>8s} {name:>10s} {size:5d} plants: "
                      f"{row['real_time_factor_per_core']:8.0f}× per core "
                      f"({row['real_time_factor_wall']:8.0f}× wall, load "
                      f"{row['load_average_after'][0]:.1f})", flush=True)
        if "simd" in kernels and 100 in sizes:
            def full(controller=controller):
                run_closed_loop_batch(controller, plants[:100], Sine(0.2),
                                      ClosedLoopSettings(duration=duration),
                                      options=BatchOptions(kernel="simd"))

            entry["full_results_simd_100"] = measure(full, duration, 100)
        best = max(r["real_time_factor_per_core"] for rows in entry["batch_metrics"].values()
                   for r in rows)
        entry["best_per_core"] = best
        entry["goal_met"] = bool(best >= GOAL)
    record["goal_met"] = all(e["goal_met"] for e in record["controllers"].values())
    atomic_write_text(args.out, json_text(record, indent=2))
    print(f"goal {GOAL:.0f}× per core met: {record['goal_met']}  -> {args.out}")


if __name__ == "__main__":
    main()

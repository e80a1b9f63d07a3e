"""Wall time of a closed-loop sweep, serial against a local process pool (goal: ≥ 1.8× on 2 cores).

    python benchmarks/parallel_speedup.py --jobs 2 --out out/bench_parallel_speedup.json

The sweep: the SIMC cascade of the paper's wire (nominal model) on 12 plants —
the project's model with h0 spread ±15 % and a one-sample sensor delay — each
tracking 4 + 3 sin(2π f t) mm at its own frequency (0.1 to 1.2 Hz) for
``--duration`` seconds through :func:`sma_casadi.plants.run_with_plant`. The same
tasks run through :func:`sma_casadi.parallel.run_tasks` on the serial executor
and on ``make_executor(jobs)``; the wall times include starting the pool and each
worker's one-off build of the controller (:func:`worker_cache`). The rows of both
runs must be identical (bit-for-bit RMSE); the JSON says so.
"""

from __future__ import annotations

import argparse
import os
import time

from sma_casadi.bench import machine_info
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parallel import SerialExecutor, make_executor, run_tasks, worker_cache
from sma_casadi.parameters import preset
from sma_casadi.plants import Delayed, compose, layer, model_plant, run_with_plant
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller


def closed_loop(task: dict) -> dict:
    """One closed-loop run (a sweep task): cascade on a mismatched, delayed plant.

    Parameters
    ----------
    task : dict
        ``key``, ``freq_hz``, ``h0_scale``, ``duration``.

    Returns
    -------
    dict
        The run's metrics and the task's settings.
    """
    nominal = preset("paper")
    controller = worker_cache(("cascade", "paper"), lambda: default_controller("cascade", nominal))
    plant = compose(model_plant(nominal.replace(h0=nominal.h0 * task["h0_scale"])),
                    layer(Delayed, samples=1))
    run = run_with_plant(controller, plant, Sine(task["freq_hz"]), 0.01,
                         duration=task["duration"])
    return {"freq_hz": task["freq_hz"], "h0_scale": task["h0_scale"], **run.metrics.to_dict()}


def sweep_tasks(n: int, duration: float) -> list[dict]:
    """The benchmark's tasks: n frequencies 0.1·(1..n) Hz, h0 scaled from 0.85 to 1.15.

    Parameters
    ----------
    n : int
    duration : float
        Simulated time per task [s].

    Returns
    -------
    list of dict
    """
    return [{"key": f"f={0.1 * (i + 1):.1f}Hz", "freq_hz": round(0.1 * (i + 1), 10),
             "h0_scale": round(0.85 + 0.3 * i / max(n - 1, 1), 10), "duration": duration}
            for i in range(n)]


def timed(tasks, executor, progress):
    start = time.perf_counter()
    with executor:
        rows = run_tasks(tasks, closed_loop, executor, progress=progress, desc="sweep")
    return time.perf_counter() - start, rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--tasks", type=int, default=12)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--out", default="out/bench_parallel_speedup.json")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    tasks = sweep_tasks(args.tasks, args.duration)
    load_before = os.getloadavg()
    serial_s, serial_rows = timed(tasks, SerialExecutor(), not args.quiet)
    parallel_s, parallel_rows = timed(tasks, make_executor(jobs=args.jobs), not args.quiet)
    record = {
        "benchmark": "parallel_speedup",
        "tasks": len(tasks), "duration_s_per_task": args.duration, "jobs": args.jobs,
        "serial_wall_s": serial_s, "parallel_wall_s": parallel_s,
        "speedup": serial_s / parallel_s,
        "identical_rows": serial_rows == parallel_rows,
        "load_average_1_5_15min": {"before": load_before, "after": os.getloadavg()},
        "cpu_count": os.cpu_count(),
        "rows": serial_rows,
        "note": "wall times include the pool start and each worker's controller build; "
                "other processes sharing the cores lower the speed-up (see the load "
                "averages: the goal assumes the cores are otherwise idle)",
        "machine": machine_info(),
    }
    atomic_write_text(args.out, json_text(record, indent=2))
    print(f"serial {serial_s:.2f} s, --jobs {args.jobs} {parallel_s:.2f} s: "
          f"speed-up {record['speedup']:.2f}x, identical rows: {record['identical_rows']}")


if __name__ == "__main__":
    main()

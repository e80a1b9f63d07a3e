"""Step time of the NMPC with and without the offset-free disturbance filter.

    python benchmarks/offset_free_step.py --out out/bench_offset_free_step.json

The same closed loop as ``sma-casadi bench --controllers nmpc --freqs 0.2,1
--duration 20`` (``paper``, the nominal plant, Ts = 10 ms), once with
``NMPCSettings()`` and once with ``NMPCSettings(offset_free=True)``, the two
alternated ``--repeats`` times so that both see the same machine load. The step
time is the wall time of ``controller.step`` (filter included). Writes the
median, p99 and max per controller and frequency (:func:`sma_casadi.bench.step_time_stats`)
and the filter's own update time.
"""

from __future__ import annotations

import argparse
import timeit
from pathlib import Path

import numpy as np


def main(argv=None):
    """Measure and write the JSON (see the module docstring)."""
    from mpc.nmpc import NMPCController, NMPCSettings
    from sma_casadi.bench import machine_info, step_time_stats
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.data import json_text
    from sma_casadi.parameters import preset
    from sma_casadi.reference import Sine

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--freqs", default="0.2,1")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default="out/bench_offset_free_step.json")
    args = parser.parse_args(argv)
    params, limits = preset("paper"), ControllerLimits()
    variants = {"nmpc": NMPCSettings(), "nmpc_of": NMPCSettings(offset_free=True)}
    controllers = {name: NMPCController(params, limits, s, name=name)
                   for name, s in variants.items()}
    times = {(name, f): [] for name in variants for f in args.freqs.split(",")}
    rmse = {}
    for _ in range(args.repeats):
        for f in args.freqs.split(","):
            for name, controller in controllers.items():
                run = run_closed_loop(controller, params, Sine(float(f)),
                                      ClosedLoopSettings(duration=args.duration))
                times[(name, f)].append(np.asarray(run.solve_times))
                rmse[(name, f)] = run.metrics.rmse_mm
    rows = []
    for (name, f), chunks in times.items():
        stats = step_time_stats(np.concatenate(chunks))
        rows.append({"controller": name, "freq_hz": float(f), "rmse_mm": rmse[(name, f)],
                     **stats})
        print(name, f, stats)
    estimator = controllers["nmpc_of"].estimator
    estimator.reset(50.0, 3.0)
    update = timeit.timeit(lambda: estimator.update(3.0, 50.1, 3.01), number=2000) / 2000
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text({"machine": machine_info(), "rows": rows,
                              "filter_update_ms": 1e3 * update}, indent=1))
    print(f"filter update {1e3 * update:.4f} ms -> {out}")


if __name__ == "__main__":
    main()

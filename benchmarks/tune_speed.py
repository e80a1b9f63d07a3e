"""Time to tune the cascade at 0.2 Hz: gradient-based tuners vs Nelder–Mead, one run.

All tune the same six gains on the same scenario (paper preset, 4 + 3 sin(2π 0.2 t) mm,
20 s, tmax 90 °C) from the same start (the SIMC rule), and all are scored by the same
exact re-simulation objective (:func:`mpc.tuning.evaluate_gains`). The gradient-based
tuners run :func:`mpc.tuning.tune_gains` (smoothed, unrolled closed loop, then exact
verification) with

- ``lm``: bounded Levenberg–Marquardt, Gauss–Newton Hessian (the default),
- ``ipopt-gn``: Ipopt with the Gauss–Newton Hessian as ``hess_lag``,
- ``ipopt-lbfgs``: Ipopt with its limited-memory Hessian (the previous default);

Nelder–Mead (scipy) minimises the exact re-simulation objective itself
(:func:`mpc.tuning.exact_objective`, tmax as a quadratic penalty) over the same
decision variables, with an evaluation budget. Reported: wall and CPU time, exact
objective, and from Nelder–Mead's trace the time it needs to reach each tuner's
objective (time-to-objective) and its best objective at each tuner's wall time.
Goal: the cascade at 0.2 Hz in under 30 s. CPU times are steadier on a shared machine.

    .venv/bin/python benchmarks/tune_speed.py [--out out/bench/tune_speed.json]
        [--preset paper] [--freq 0.2] [--controller cascade] [--nm-evaluations 1500]
        [--methods lm,ipopt-gn,ipopt-lbfgs]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mpc.tuning import (
    GainScaling,
    TuningSettings,
    exact_objective,
    gains_from_vector,
    tune_gains,
)
from sma_casadi.bench import machine_info
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_gains

#: gradient-based tuners compared: TuningSettings changes
METHODS = {"lm": {"solver": "levenberg-marquardt"},
           "ipopt-gn": {"solver": "ipopt", "hessian": "gauss-newton"},
           "ipopt-lbfgs": {"solver": "ipopt", "hessian": "limited-memory"}}


def nelder_mead(kind, params, settings, budget, progress=print):
    """Nelder–Mead on the exact objective; returns a dict with its trace."""
    from scipy.optimize import minimize

    simc = default_gains(kind, params, settings.limits(params))
    scaling = GainScaling.around(simc, settings.gain_range)
    lower, upper = scaling.bounds()
    trace, start, cpu = [], time.perf_counter(), time.process_time()

    def cost(q):
        q = np.clip(q, lower, upper)  # the same bounds as Ipopt's
        value = exact_objective(kind, scaling.gains(q), params, settings)
        best = min(value, trace[-1][2]) if trace else value
        trace.append((time.perf_counter() - start, value, best))
        if progress and len(trace) % 100 == 0:
            progress(f"  Nelder–Mead: {len(trace)} evaluations, best {best:.5g}, "
                     f"{trace[-1][0]:.1f} s")
        return value

    q0 = scaling.variables(simc.to_vector())
    # initial simplex: one step of +0.5 in each log-gain, +1 in each kd
    simplex = [q0] + [q0 + np.eye(q0.size)[i] * (0.5 if scaling.is_log[i] else 1.0)
                      for i in range(q0.size)]
    result = minimize(cost, q0, method="Nelder-Mead",
                      options={"maxfev": budget, "initial_simplex": np.array(simplex),
                               "xatol": 1e-4, "fatol": 1e-6})
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    gains = gains_from_vector(kind, scaling.gains(np.clip(result.x, lower, upper)))
    return {"wall_time_s": wall, "cpu_time_s": cpu, "objective": float(result.fun),
            "evaluations": len(trace),
            "gains": gains.to_dict(), "converged": bool(result.success),
            "trace": [(t, b) for t, _, b in trace]}


def main(argv=None) -> int:
    """Run the comparison and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/tune_speed.json")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--freq", type=float, default=0.2)
    parser.add_argument("--controller", default="cascade", choices=("pid", "cascade"))
    parser.add_argument("--nm-evaluations", type=int, default=1500,
                        help="Nelder–Mead budget of exact simulations")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"gradient-based tuners to run (default {','.join(METHODS)})")
    args = parser.parse_args(argv)
    params = preset(args.preset)
    settings = TuningSettings(references=(Sine(args.freq),), verbose=False)

    record_methods = {}
    for method in args.methods.split(","):
        if method not in METHODS:
            parser.error(f"--methods: unknown {method!r} (expected {', '.join(METHODS)})")
        print(f"{method}: {args.controller} at {args.freq:g} Hz on {args.preset}", flush=True)
        cpu = time.process_time()
        result = tune_gains(args.controller, params, replace(settings, **METHODS[method]),
                            progress=None)
        record_methods[method] = {
            "wall_time_s": result.wall_time_s, "cpu_time_s": time.process_time() - cpu,
            "objective": result.objective, "initial_objective": result.initial_objective,
            "iterations": result.iterations, "status": result.status,
            "max_temperature_C": result.max_temperature_C, "gains": result.gains.to_dict()}
        print(f"  -> {result.objective:.5g} in {result.wall_time_s:.1f} s "
              f"({result.iterations} iterations)", flush=True)

    print(f"Nelder–Mead on the exact simulation (budget {args.nm_evaluations} runs)", flush=True)
    nm = nelder_mead(args.controller, params, settings, args.nm_evaluations)
    trace = nm.pop("trace")
    for row in record_methods.values():
        at_time = [b for t, b in trace if t <= row["wall_time_s"]]
        reached = [t for t, b in trace if b <= row["objective"]]
        row["nelder_mead_objective_at_this_time"] = at_time[-1] if at_time else None
        row["nelder_mead_time_to_this_objective_s"] = reached[0] if reached else None
        row["beats_nelder_mead_to_objective"] = (not reached) or reached[0] > row["wall_time_s"]
    nm["trace_every_50"] = trace[::50]
    print(f"  -> {nm['objective']:.5g} in {nm['wall_time_s']:.1f} s ({nm['evaluations']} runs)")
    for method, row in record_methods.items():
        print(f"  {method:>12s}: {row['objective']:.4g} in {row['wall_time_s']:.1f} s; "
              f"Nelder–Mead reaches it after {row['nelder_mead_time_to_this_objective_s']} s, "
              f"has {row['nelder_mead_objective_at_this_time']} at that time")
    record = {"benchmark": "tune_speed", "controller": args.controller, "preset": args.preset,
              "freq_hz": args.freq, "goal_s": 30.0, "machine": machine_info(),
              "load_average": os.getloadavg(), "methods": record_methods,
              "nelder_mead": nm}
    atomic_write_text(Path(args.out), json_text(record, indent=2))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: how fit time and peak memory grow with the log length (1 000 → 100 000 samples).

Each size runs in a fresh subprocess (so peak RSS is its own; the log is written
by the parent and read from CSV by the child): one PRBS log at
10 ms with temperature and position, 4 estimated parameters, start = paper preset.
Reported: wall time of the fit (after a warm-up fit that compiles the model),
time per iteration, peak RSS and its increase over the process before fitting,
and the log-log slopes (1 = linear).

Run: ``.venv/bin/python benchmarks/fit_scaling.py --out out/bench_fit_scaling.json``
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ESTIMATE = ["h0", "mu_plus", "sigma_plus", "mu_minus"]


def _truth():
    from sma_casadi.parameters import Parameters

    return Parameters().replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0)


TRUTH = _truth()


def write_log(samples: int, directory: Path) -> Path:
    """The PRBS log of a given length (written by the parent, so that the child's peak
    memory is the fit's alone)."""
    from identification.synthetic import prbs_profile, synthetic_log
    from sma_casadi.data import write_csv

    dt = 0.01
    tt, vv = prbs_profile(duration=(samples - 1) * dt, dt=dt, seed=1)
    cols, comments = synthetic_log(TRUTH, tt, vv, seed=3)
    return write_csv(directory / f"prbs_{samples}.csv", cols, comments)


def child(samples: int, path: str) -> dict:
    from identification import FitSettings, fit
    from sma_casadi.data import ExperimentLog, read_log

    truth = TRUTH
    log = read_log(path)
    settings = FitSettings(sigma={"temperature_C": 0.3, "position_mm": 0.02})
    # warm-up on a short log: compiles the model once (not part of the scaling)
    short = ExperimentLog(path=Path("warm.csv"), time=log.time[:200], voltage=log.voltage[:200],
                          channels={c: v[:200] for c, v in log.channels.items()})
    fit([short], ESTIMATE, settings=settings)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    result = fit([log], ESTIMATE, settings=settings)
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"samples": samples, "wall_time_s": wall, "iterations": result.iterations,
            "jacobians": result.problem.n_jacobians,
            "evaluations": result.problem.n_evaluations,
            "time_per_evaluation_s": wall / max(1, result.problem.n_evaluations),
            "peak_rss_MB": rss / 1024.0, "peak_rss_increase_MB": (rss - rss_before) / 1024.0,
            "status": result.status,
            "max_abs_error_in_std": max(abs(result.values[n] - getattr(truth, n)) / result.std[n]
                                        for n in ESTIMATE)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_fit_scaling.json")
    parser.add_argument("--sizes", default="1000,3000,10000,30000,100000")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--log", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.log)))
        return
    rows = []
    tmp = tempfile.TemporaryDirectory()
    for n in [int(s) for s in args.sizes.split(",")]:
        path = write_log(n, Path(tmp.name))
        proc = subprocess.run([sys.executable, __file__, "--child", str(n), "--log", str(path)],
                              check=True, capture_output=True, text=True)
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{n:>7} samples: {row['wall_time_s']:7.2f} s, {row['iterations']:3d} iterations, "
              f"{row['time_per_evaluation_s'] * 1e3:8.1f} ms/evaluation, peak RSS "
              f"{row['peak_rss_MB']:7.1f} MB (+{row['peak_rss_increase_MB']:.1f} MB)")
    n = np.log([r["samples"] for r in rows])
    slopes = {}
    for key in ("wall_time_s", "time_per_evaluation_s", "peak_rss_increase_MB"):
        y = np.array([max(r[key], 1e-9) for r in rows])
        big = n >= np.log(3000)
        if big.sum() >= 2:
            slopes[key] = float(np.polyfit(n[big], np.log(y[big]), 1)[0])
    print("log-log slopes (>= 3000 samples; 1 = linear):",
          {k: round(v, 2) for k, v in slopes.items()})
    from sma_casadi.bench import machine_info
    from sma_casadi.data import atomic_write_text, json_text

    doc = {"settings": {"estimate": ESTIMATE, "dt_s": 0.01, "channels": ["temperature_C",
                                                                          "position_mm"],
                        "rk4_step_s": 0.001},
           "machine": machine_info(),
           "rows": rows, "loglog_slopes": slopes}
    atomic_write_text(Path(args.out), json_text(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

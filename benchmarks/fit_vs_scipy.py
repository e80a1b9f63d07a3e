"""Benchmark: ``identification.fit`` against two scipy baselines with FD Jacobians (issue 14).

Same data for all (3 experiments × 3000 samples at 10 ms: steps, staircase with
minor loops, PRBS; temperature and position with noise 0.3 °C / 0.02 mm),
same 6 estimated parameters, same start, bounds, scaling, weights and
initial-state rule. The baselines are what a user would otherwise write: the
model's right-hand side in Python and ``least_squares`` (trf, 2-point
finite-difference Jacobian) around

* ``rk45``: one ``solve_ivp`` (RK45, ``max_step`` = sample time so that the
  zero-order-hold input is seen, rtol 1e-6, atol 1e-8) over each log;
* ``lsoda``: ``solve_ivp`` (LSODA, rtol 1e-6, atol 1e-8) restarted on every
  sample interval with the input held constant (the exact zero-order hold).

Both run in the same process and run, one after the other, so the ratio is
measured on one machine state. ``identification.fit`` runs with its defaults
(the automatic RK4 step of :mod:`identification.stepchoice`, JIT when a compiler
is found); reported: its warm time (second fit of this process), the first fit of a
new process with the JIT's disk cache filled, and with it empty (the C compiled:
once per machine).

Accuracy is compared on the parameter error against the truth (in units of
the reported std) and on the cost of both answers evaluated by the same model.

Run: ``.venv/bin/python benchmarks/fit_vs_scipy.py --out out/bench_fit_vs_scipy.json``
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from identification import FitSettings, fit
from identification.problem import FitProblem
from identification.synthetic import write_synthetic_logs
from sma_casadi.bench import machine_info
from sma_casadi.data import atomic_write_text, json_text, read_log
from sma_casadi.parameters import Parameters

TRUTH = Parameters().replace(h0=50.0, h2=0.0035, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
START = Parameters()  # the paper preset
ESTIMATE = ["h0", "h2", "mu_plus", "sigma_plus", "mu_minus", "sigma_minus"]
SIGMA = {"temperature_C": 0.3, "position_mm": 0.02}
MU_PLUS, SIGMA_PLUS, STROKE = (Parameters.names().index(n)
                               for n in ("mu_plus", "sigma_plus", "stroke"))


def make_rhs(theta, time, voltage, smoothing=0.01):
    """The model's right-hand side in plain Python (what a scipy user writes).

    The paper's model: the real-wire terms (thermal expansion, the bias load's
    Clausius–Clapeyron shift) are zero in the truth and in the fit, and left out."""
    p = dict(zip(Parameters.names(), theta, strict=True))
    rho, c, vol, area, t_e = (p[n] for n in ("density", "specific_heat", "volume",
                                             "surface_area", "ambient_temperature"))
    h0, h1, h2, r_m, r_a = (p[n] for n in ("h0", "h1", "h2", "rho_martensite",
                                           "rho_austenite"))
    mp, sp, mm, sm, stroke = (p[n] for n in ("mu_plus", "sigma_plus", "mu_minus",
                                             "sigma_minus", "stroke"))
    l_m = area * area / (4 * math.pi * vol)
    dt = time[1] - time[0]
    n = len(time)
    sq2 = math.sqrt(2.0)
    sq2pi = math.sqrt(2.0 * math.pi)

    def rhs(t, x):
        temp, xi = x
        u = voltage[min(int(t / dt + 1e-9), n - 1)]
        length = l_m - stroke * (1 - xi)
        resistance = (xi * r_m + (1 - xi) * r_a) * length * length / vol
        tdot = (u * u / resistance - (h0 + h1 * temp + h2 * temp * temp) * area * (temp - t_e)) / (
            rho * c * vol)
        hp = 0.5 * (1 + math.erf((temp - mp) / (sp * sq2)))
        hm = 0.5 * (1 + math.erf((temp - mm) / (sm * sq2)))
        band = max(hm - hp, 1e-12)
        gp = math.exp(-0.5 * ((temp - mp) / sp) ** 2) / (sp * sq2pi)
        gm = math.exp(-0.5 * ((temp - mm) / sm) ** 2) / (sm * sq2pi)
        heat = -gp * min(max((xi - (1 - hm)) / band, 0.0), 1.0)
        cool = -gm * min(max(((1 - hp) - xi) / band, 0.0), 1.0)
        w = 0.5 * (1 + math.tanh(tdot / smoothing))
        return [tdot, tdot * (w * heat + (1 - w) * cool)]

    return rhs


def simulate_rk45(rhs, log, x0):
    """One solve_ivp(RK45, max_step = dt) over the log; (T, ξ) at its samples or None."""
    from scipy.integrate import solve_ivp

    dt = log.time[1] - log.time[0]
    sol = solve_ivp(rhs, (log.time[0], log.time[-1]), x0, t_eval=log.time,
                    method="RK45", max_step=dt, rtol=1e-6, atol=1e-8)
    if not sol.success or sol.y.shape[1] != len(log.time):
        return None
    return sol.y


def simulate_lsoda(rhs, log, x0):
    """solve_ivp(LSODA) restarted per sample interval (input held); (T, ξ) or None."""
    from scipy.integrate import solve_ivp

    n = len(log.time)
    out = np.empty((2, n))
    out[:, 0] = x = np.asarray(x0, float)
    for k in range(n - 1):
        a, b = log.time[k], log.time[k + 1]
        # rhs reads the input of the interval from the time: the midpoint lies inside it
        sol = solve_ivp(lambda t, y, mid=0.5 * (a + b): rhs(mid, y), (a, b), x,
                        method="LSODA", rtol=1e-6, atol=1e-8)
        if not sol.success:
            return None
        out[:, k + 1] = x = sol.y[:, -1]
    return out


SIMULATORS = {"rk45": simulate_rk45, "lsoda": simulate_lsoda}
DESCRIPTIONS = {"rk45": "least_squares(trf, 2-point) + solve_ivp(RK45, max_step=dt, rtol=1e-6, "
                        "atol=1e-8) over each log",
                "lsoda": "least_squares(trf, 2-point) + solve_ivp(LSODA, rtol=1e-6, atol=1e-8) "
                         "restarted per sample"}


def scipy_fit(logs, problem, method="rk45"):
    """least_squares(trf, 2-point FD) around a scipy simulation: a baseline."""
    from scipy.optimize import least_squares

    simulate = SIMULATORS[method]

    base = problem.base_vector
    idx = list(problem.est_index)
    scale = problem.scale
    n_sim = [0]

    def residuals(z):
        theta = base.copy()
        theta[idx] = z * scale
        out = []
        for log in logs:
            t0 = float(log.channels["temperature_C"][0])
            hp = 0.5 * (1 + math.erf((t0 - theta[MU_PLUS]) / (theta[SIGMA_PLUS] * math.sqrt(2))))
            rhs = make_rhs(theta, log.time, log.voltage)
            y = simulate(rhs, log, [t0, 1 - hp])
            n_sim[0] += 1
            if y is None:
                return np.full(sum(2 * len(lg.time) for lg in logs), 1e6)
            temp, xi = y
            pos = 1e3 * theta[STROKE] * (1 - xi)
            out += [(temp - log.channels["temperature_C"]) / SIGMA["temperature_C"],
                    (pos - log.channels["position_mm"]) / SIGMA["position_mm"]]
        return np.concatenate(out)

    z0 = np.asarray([getattr(START, n) for n in ESTIMATE]) / scale
    started = time.perf_counter()
    sol = least_squares(residuals, z0, jac="2-point", method="trf",
                        bounds=(problem.lower[: problem.n_z], problem.upper[: problem.n_z]),
                        x_scale=1.0, verbose=0)
    wall = time.perf_counter() - started
    return {"values": dict(zip(ESTIMATE, (sol.x * scale).tolist(), strict=True)),
            "wall_time_s": wall, "nfev": int(sol.nfev), "njev": int(sol.njev or 0),
            "simulations": n_sim[0], "status": int(sol.status), "message": sol.message}


def _logs(samples: int, dt: float = 0.01):
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_synthetic_logs(TRUTH, tmp, duration=(samples - 1) * dt, dt=dt, seed=7)
        return [read_log(p) for p in paths]


def timed_fit(samples: int) -> float:
    """Seconds of one ``fit`` of the benchmark's logs in this process (printed)."""
    logs = _logs(samples)
    t = time.perf_counter()
    fit(logs, ESTIMATE, base=START, settings=FitSettings(sigma=SIGMA))
    seconds = time.perf_counter() - t
    print(seconds)
    return seconds


def fresh_process_fit(samples: int, tmpdir: str) -> float:
    """Seconds of the first ``fit`` of a new Python process whose JIT cache is ``tmpdir``'s."""
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import fit_vs_scipy; fit_vs_scipy.timed_fit({samples})")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "TMPDIR": tmpdir}, check=True)
    return float(done.stdout.split()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_fit_vs_scipy.json")
    parser.add_argument("--samples", type=int, default=3000, help="samples per experiment")
    parser.add_argument("--skip-scipy", action="store_true")
    parser.add_argument("--baselines", default="rk45,lsoda",
                        help="comma-separated scipy baselines to run (rk45, lsoda)")
    args = parser.parse_args(argv)
    dt = 0.01
    logs = _logs(args.samples, dt)
    settings = FitSettings(sigma=SIGMA)
    # the first fit on a machine compiles the model's C; later processes load it
    with tempfile.TemporaryDirectory() as cache:
        ours_cold = fresh_process_fit(args.samples, cache)          # empty JIT cache
        ours_new_process = fresh_process_fit(args.samples, cache)   # the cache filled
    t = time.perf_counter()
    ours = fit(logs, ESTIMATE, base=START, settings=settings)
    ours_first_here = time.perf_counter() - t
    t = time.perf_counter()
    ours = fit(logs, ESTIMATE, base=START, settings=settings)
    ours_warm = time.perf_counter() - t
    problem = FitProblem(logs, ESTIMATE, START, settings)

    def model_cost(values):
        u = np.r_[np.asarray([values[n] for n in ESTIMATE]) / problem.scale]
        r = problem.raw_residuals(u) * problem.weights(SIGMA)
        return 0.5 * float(r @ r)

    def errors(values):
        return {n: {"value": values[n], "error": values[n] - getattr(TRUTH, n),
                    "error_in_std": (values[n] - getattr(TRUTH, n)) / ours.std[n]}
                for n in ESTIMATE}

    rows = {"casadi_lm": {"wall_time_s": ours_warm, "wall_time_cold_s": ours_cold,
                          "wall_time_new_process_s": ours_new_process,
                          "wall_time_first_in_process_s": ours_first_here,
                          "iterations": ours.iterations, "status": ours.status,
                          "max_step_s": ours.problem.max_step,
                          "cost": model_cost(ours.values), "parameters": errors(ours.values),
                          "std": ours.std}}
    print(f"identification.fit: {ours_warm:.2f} s warm; first fit of a new process "
          f"{ours_new_process:.2f} s with the JIT cache filled, {ours_cold:.2f} s with it empty "
          f"(incl. C compile); {ours.iterations} iterations, cost {rows['casadi_lm']['cost']:.2f}")
    baselines = [] if args.skip_scipy else [b.strip() for b in args.baselines.split(",")
                                            if b.strip()]
    speedups = {}
    for method in baselines:
        base = scipy_fit(logs, problem, method)
        base["cost"] = model_cost(base["values"])
        base["parameters"] = errors(base["values"])
        base["description"] = DESCRIPTIONS[method]
        key = ("scipy_least_squares_solve_ivp" if method == "rk45"
               else f"scipy_least_squares_{method}")
        rows[key] = base
        speedups[method] = base["wall_time_s"] / ours_warm
        print(f"scipy {method}: {base['wall_time_s']:.1f} s, {base['simulations']} "
              f"simulations, cost {base['cost']:.2f}, speed-up {speedups[method]:.1f}x")
    if "rk45" in speedups:
        rows["speedup"] = speedups["rk45"]
        rows["speedup_cold"] = rows["scipy_least_squares_solve_ivp"]["wall_time_s"] / ours_cold
    if speedups:
        faster = min(speedups, key=speedups.get)
        seconds = rows[("scipy_least_squares_solve_ivp" if faster == "rk45"
                        else f"scipy_least_squares_{faster}")]["wall_time_s"]
        ratios = {"warm": seconds / ours_warm, "new_process": seconds / ours_new_process,
                  "cold": seconds / ours_cold}
        rows["speedup_vs_faster_baseline"] = {"baseline": faster, "ratio": speedups[faster],
                                              "ratios": ratios, "goal": 100.0,
                                              "goal_met": bool(speedups[faster] >= 100.0),
                                              "goal_met_cold": bool(ratios["cold"] >= 100.0)}
        print(f"against the faster baseline ({faster}): {ratios['warm']:.1f}x warm, "
              f"{ratios['new_process']:.1f}x new process, {ratios['cold']:.1f}x cold "
              f"(goal ≥ 100x: {', '.join(k for k, v in ratios.items() if v >= 100) or 'none'} "
              "met)")
    worst = {k: max(abs(p["error_in_std"]) for p in v["parameters"].values())
             for k, v in rows.items() if isinstance(v, dict) and "parameters" in v}
    print("largest |error| / std:", {k: round(v, 2) for k, v in worst.items()})
    doc = {"settings": {"experiments": len(logs), "samples_per_experiment": args.samples,
                        "dt_s": dt, "estimate": ESTIMATE, "channels": list(SIGMA),
                        "noise": SIGMA, "truth": {n: getattr(TRUTH, n) for n in ESTIMATE},
                        "start": {n: getattr(START, n) for n in ESTIMATE},
                        "baseline": DESCRIPTIONS["rk45"],
                        "baselines": {m: DESCRIPTIONS[m] for m in baselines}},
           "machine": machine_info(),
           "results": rows, "max_abs_error_in_std": worst}
    atomic_write_text(Path(args.out), json_text(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

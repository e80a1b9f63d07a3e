"""Where an NMPC step's time goes, and the bench step time against an older checkout.

    python benchmarks/nmpc_step_profile.py --out out/nmpc_step_profile.json
    python benchmarks/nmpc_step_profile.py --baseline OLD --out out/nmpc_step_profile.json

**Breakdown.** The default NMPC (``--preset``, default ``paper``; RTI, daqp, compiled
stages) is run in a closed loop (``--freq``, ``--duration``) and its samples
replayed; per sample, in turn (so that every piece sees the same machine load):

- ``controller_step``: ``NMPCController.step`` (what ``sma-casadi bench`` times);
- ``node_reference``: ``NMPC.node_reference`` of the preview;
- ``step_buffer``: the RTI step Function alone on preallocated buffers
  (:class:`mpc.nmpc.rti.RTIStepBuffer`, what ``NMPC.solve`` calls);
- ``step_call``: the same Function through the ordinary call with numpy arguments
  and the outputs converted back (the path before ``RTIStepBuffer``);
- ``qp_inputs``: the part of the step up to the QP (starts, simulation,
  linearisation, condensing: ``RTISolver.qp_inputs``) on buffers;
- ``qp``: the QP alone (``RTISolver.qp``, daqp through CasADi's plugin) on the
  recorded inputs, on buffers;
- ``flow``, ``stage`` (the linearisation's Jacobians), ``merit``: one call of each
  compiled stage Function on buffers (the mean of ``BATCH`` calls, less that of an
  empty Function's call, ``empty``), multiplied by the calls per step (``stage_calls``) into
  ``compiled_stage_functions``; the rest of ``step_buffer`` minus the QP is the
  interpreted MX glue (condensing products, selections, the VM).

**A/B.** With ``--baseline DIR`` (a checkout of the code before, e.g. ``git archive
COMMIT | tar -x -C DIR``), ``sma-casadi bench --controllers nmpc --freqs 0.2,1
--duration 20 --jobs 1`` runs ``--repeats`` times alternately from DIR and from this
checkout (A/B/A/B), the load average (``/proc/loadavg``) recorded before each run;
the RMSE of the two must be equal (the changes are for speed only).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]
BATCH = 20  # calls per timing of the small compiled Functions
BENCH = ["bench", "--controllers", "nmpc", "--freqs", "0.2,1", "--duration", "20", "--jobs", "1"]


def _load() -> list[float]:
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def _bound(function, inputs):
    """``function`` on buffers: (evaluate, input arrays, output arrays); the
    FunctionBuffer and the Function are kept alive by the closure."""
    arrays = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
    outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
    buffer, evaluate = function.buffer()
    for i, a in enumerate(arrays):
        buffer.set_arg(i, memoryview(a))
    for i, a in enumerate(outputs):
        buffer.set_res(i, memoryview(a))
    for a, value in zip(arrays, inputs, strict=True):
        a[:] = np.asarray(value, dtype=float).ravel()

    def call(keep=(function, buffer, arrays, outputs)):
        evaluate()

    return call, arrays, outputs


def breakdown(freq: float, duration: float, passes: int, preset_name: str = "paper") -> dict:
    """The per-sample timings of the module docstring [ms] and the call counts."""
    import casadi as ca

    from mpc.codegen import record_nmpc_run
    from mpc.nmpc import NMPCController, NMPCSettings
    from mpc.nmpc.rti import linearisation_functions, stage_functions
    from sma_casadi.bench import step_time_stats
    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.parameters import preset
    from sma_casadi.reference import Sine

    params = preset(preset_name)
    limits = ControllerLimits.for_parameters(params)
    settings = NMPCSettings()
    controller = NMPCController(params, limits, settings)
    problem = controller.problem
    rti = problem.rti
    replay = record_nmpc_run(controller, params, Sine(freq), duration)
    states = [problem.model_state(s["temperature_C"], s["position_mm"]) for s in replay.samples]
    warms, warm = [], problem.initial_warm_start(states[0])
    for state, node in zip(states, replay.nodes, strict=True):
        warms.append(warm)
        warm = rti.evaluate(state, node, warm)[1]
    qp_args = [[np.array(ca.densify(v).nonzeros()) for v in rti.qp_inputs(s, n, w)]
               for s, n, w in zip(states, replay.nodes, warms, strict=True)]
    # the QP inside an MX Function, as in the step (a FunctionBuffer on the conic
    # itself crashes in CasADi 3.8.2)
    qp_symbols = [ca.MX.sym(rti.qp.name_in(i), rti.qp.sparsity_in(i))
                  for i in range(rti.qp_inputs.n_out())]
    empty = [ca.MX(rti.qp.sparsity_in(i)) for i in range(len(qp_symbols), rti.qp.n_in())]
    qp_alone = ca.Function("qp_alone", qp_symbols, rti.qp.call(qp_symbols + empty))
    qp_call, qp_in, _ = _bound(qp_alone, qp_args[0])
    inputs_call, inputs_in, _ = _bound(rti.qp_inputs, [states[0], replay.nodes[0], warms[0]])
    step = problem.step_function
    # the compiled stage Functions, one call each on buffers
    formulation = problem.formulation
    # (the default settings: competing starts, so the linearisation takes the
    # simulated end states, linearisation_functions)
    plain, _ = stage_functions(formulation, with_jacobians=False)
    flow, h = plain[-1]
    linearise = linearisation_functions(formulation)[-1][0]
    x = np.array([60.0, 0.7])
    flow_call = _bound(flow, [x, [0.3], [h]])[0]
    stage_call = _bound(linearise, [x, x + [1.0, -0.01], [0.3], [h], [5.0]])[0]
    merit = None
    n = settings.horizon
    starts = (1 + len(settings.coast_fractions) + int(settings.feedforward_start)
              * (1 + len(settings.coast_fractions)))
    trials = len(settings.step_lengths)
    calls = {"flow": (starts + trials) * n, "stage": n, "merit": starts + trials + 1}
    from sma_casadi.compile import compiled  # the merit, compiled as the RTI does
    w_sym, p_sym = formulation.symbols.w, formulation.symbols.p
    merit = compiled(ca.Function("rti_merit", [w_sym, p_sym], [
        ca.sumsqr(formulation.symbols.residuals) + formulation.symbols.linear_cost],
        {"cse": True}))
    merit_call = _bound(merit, [np.asarray(warms[0][:problem.n_w]),
                                problem.parameters(states[0], replay.nodes[0], 0.0)])[0]
    # the cost of a buffer call itself (subtracted from flow, stage, merit)
    scalar = ca.SX.sym("x")
    empty_call = _bound(ca.Function("empty", [scalar], [scalar]), [[0.0]])[0]
    names = ["controller_step", "node_reference", "step_buffer", "step_call", "qp_inputs",
             "qp", "flow", "stage", "merit", "empty"]
    times = {k: [] for k in names}

    def timed(key, function, *args):
        start = time.perf_counter()
        out = function(*args)
        times[key].append(time.perf_counter() - start)
        return out

    for _ in range(passes):
        controller.reset(replay.samples[0])
        for k, sample in enumerate(replay.samples):
            preview, node, state, w = replay.previews[k], replay.nodes[k], states[k], warms[k]
            timed("controller_step", controller.step, 0.0, sample, preview)
            timed("node_reference", problem.node_reference, preview)
            timed("step_buffer", rti.evaluate, state, node, w)
            start = time.perf_counter()
            out = step(state, node, w)
            [np.asarray(v).ravel() for v in out]
            times["step_call"].append(time.perf_counter() - start)
            for a, v in zip(inputs_in, (state, node, w), strict=True):
                a[:] = v
            timed("qp_inputs", inputs_call)
            for a, v in zip(qp_in, qp_args[k], strict=False):
                a[:] = v
            timed("qp", qp_call)
            for key, call in (("flow", flow_call), ("stage", stage_call),
                              ("merit", merit_call), ("empty", empty_call)):
                start = time.perf_counter()
                for _ in range(BATCH):
                    call()
                times[key].append((time.perf_counter() - start) / BATCH)
    stats = {k: step_time_stats(np.array(v)) for k, v in times.items()}
    med = {k: v["median"] for k, v in stats.items()}
    compiled_ms = sum(calls[k] * (med[k] - med["empty"]) for k in calls)
    derived = {
        "python_around_step_ms": med["controller_step"] - med["step_buffer"],
        "conversions_saved_ms": med["step_call"] - med["step_buffer"],
        "qp_ms": med["qp"],
        "after_qp_ms (line search, shift)": med["step_buffer"] - med["qp_inputs"] - med["qp"],
        "compiled_stage_functions_ms": compiled_ms,
        "mx_glue_ms": med["step_buffer"] - med["qp"] - compiled_ms,
    }
    return {"preset": preset_name, "freq_hz": freq, "duration_s": duration, "passes": passes,
            "samples": len(replay.samples), "fallbacks": replay.failures,
            "stage_calls": calls, "ms": stats, "median_split_ms": derived}


def bench_ab(baseline: Path, repeats: int) -> list[dict]:
    """The bench command alternately from ``baseline`` and from this checkout."""
    runs = []
    with tempfile.TemporaryDirectory() as scratch:
        for r in range(repeats):
            for label, root in (("before", baseline), ("after", HERE)):
                out = Path(scratch) / f"{label}_{r}.json"
                env = {**os.environ, "PYTHONPATH": str(root)}
                load = _load()
                subprocess.run([sys.executable, "-c", "import sys; from sma_casadi.cli import "
                                "main; sys.exit(main())", *BENCH, "--out", str(out)],
                               cwd=root, env=env, check=True, capture_output=True)
                rows = json.loads(out.read_text())["rows"]
                for row in rows:
                    runs.append({"code": label, "repeat": r, "loadavg_before": load,
                                 "freq_hz": row["freq_hz"], "rmse_mm": row["rmse_mm"],
                                 "step_median_ms": row["solve_time_ms"]["median"],
                                 "step_p99_ms": row["solve_time_ms"]["p99"]})
                    print(f"{label} #{r} {row['freq_hz']} Hz: median "
                          f"{row['solve_time_ms']['median']:.3f} ms, p99 "
                          f"{row['solve_time_ms']['p99']:.3f} ms, RMSE {row['rmse_mm']:.4f} "
                          f"(load {load})", flush=True)
    return runs


def main(argv=None) -> int:
    """Measure and write the JSON (see the module docstring)."""
    from sma_casadi.bench import machine_info
    from sma_casadi.data import atomic_write_text, json_text

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", help="the wire (default: paper)")
    parser.add_argument("--freq", type=float, default=1.0)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--baseline", type=Path, help="checkout of the code before (A/B)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default="out/nmpc_step_profile.json")
    args = parser.parse_args(argv)
    record = {"machine": machine_info(), "loadavg_start": _load(),
              "breakdown": breakdown(args.freq, args.duration, args.passes, args.preset)}
    for key, value in record["breakdown"]["median_split_ms"].items():
        print(f"{key}: {value:.3f}")
    for key, value in record["breakdown"]["ms"].items():
        print(f"{key}: median {value['median']:.3f} p99 {value['p99']:.3f}")
    if args.baseline:
        record["bench_ab"] = {"command": " ".join(["sma-casadi", *BENCH]),
                              "runs": bench_ab(args.baseline.resolve(), args.repeats)}
    record["loadavg_end"] = _load()
    atomic_write_text(args.out, json_text(record, indent=2))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

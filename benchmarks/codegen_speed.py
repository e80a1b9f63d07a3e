"""Compiled C controllers vs their Python versions: time per step and code size.

    python benchmarks/codegen_speed.py --out out/bench_codegen.json

For each controller (default pid, cascade, nmpc; paper preset, SIMC default gains,
NMPC default settings unless ``--nmpc-horizon``) on sinusoid tracking 4 + 3 sin(2π f t)
mm at a 10 ms sample time:

- the C code from ``mpc.codegen`` is compiled with ``--flags`` and the example harness
  replays a closed-loop trajectory; the compiled time per step is the mean over
  ``repeats`` replays timed inside the C program (repeats chosen for ≥ ``--min-time`` s);
- the Python time per step is ``controller.step`` called from Python on the same
  measurements (pid, cascade), and for nmpc (the real-time iteration, daqp) the
  default ``NMPC.step_function`` called from Python (``python_step_ms``), the same on
  preallocated buffers (``RTISolver.evaluate``, ``python_step_buffer_ms``) and
  ``NMPCController.step`` (``python_controller_step_ms``), replayed on the
  closed-loop samples;
- the code size is the bytes of the controller's C sources and of the object files
  (and their ``.text`` section where ``size`` exists; nmpc: plus daqp's library);
- the build time is the harness compile (controller sources included) with ``--flags``;
- ``max_abs_voltage_difference`` checks that the compiled and Python voltages agree;
- the C step against the sample period (10 ms): ``compiled_fraction_of_sample_period``
  (the mean step) and ``compiled_worst_fraction_of_sample_period`` (the slowest single
  step of the replays, each step timed on its own inside the C program; also
  ``compiled_p99_step_us``);
- nmpc: the C with daqp's static workspace (the default, no allocation) and CasADi's
  own QP call (``CodegenSettings(static_qp_workspace=False)``, malloc/free in every
  step) are both built and timed alternately ``--ab-repeats`` times (A/B/A/B), with
  the load average before each run (``nmpc_daqp_ab``).

Timings on a shared machine are provisional; re-run on a quiet one.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mpc.codegen import (
    CodegenSettings,
    build_harness,
    controller_spec,
    find_c_compiler,
    generate_c_code,
    library_flags,
    nmpc_spec,
    record_nmpc_run,
    run_harness,
)
from sma_casadi.bench import machine_info, step_time_stats
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller


def object_sizes(code, compiler, flags, scratch: Path) -> dict:
    """Bytes of the controller's object files (and their .text, if ``size`` exists).

    Only the generated sources: for the NMPC, daqp's own code (libdaqpstat.a) comes on
    top (``daqp_text_bytes``: the .text of the library's objects, all linked or not).
    """
    includes, links = library_flags(code.libraries)
    objects = []
    for source in code.controller_sources:
        obj = scratch / (source.stem + ".o")
        subprocess.run([compiler, *flags, *includes, "-c", str(source), "-o", str(obj)],
                       check=True, capture_output=True)
        objects.append(obj)
    sizes = {"object_bytes": sum(o.stat().st_size for o in objects)}
    if shutil.which("size"):
        done = subprocess.run(["size", *map(str, objects)], capture_output=True, text=True)
        rows = [line.split() for line in done.stdout.splitlines()[1:]]
        sizes["text_bytes"] = sum(int(row[0]) for row in rows if row and row[0].isdigit())
        archives = [link for link in links if link.endswith(".a")]
        if archives:
            done = subprocess.run(["size", *archives], capture_output=True, text=True)
            rows = [line.split() for line in done.stdout.splitlines()[1:]]
            sizes["daqp_text_bytes"] = sum(int(row[0]) for row in rows
                                           if row and row[0].isdigit())
    return sizes


def compiled_time(executable, measurements, references, min_time: float):
    """The voltages, the mean compiled time per step [s] (repeats chosen to last
    ≥ ``min_time``), the steps timed, the slowest single step and the p99 [s]."""
    probe = run_harness(executable, measurements, references, repeats=2)
    per_pass = probe.time_per_step_s * len(measurements)
    repeats = max(2, int(np.ceil(min_time / max(per_pass, 1e-9))))
    timed = run_harness(executable, measurements, references, repeats=repeats)
    return (probe.voltage, timed.time_per_step_s, timed.steps_timed, timed.worst_step_s,
            timed.p99_step_s)


def _load() -> list[float]:
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def daqp_ab(spec, scratch: Path, compiler, flags, measurements, references, python_voltage,
            min_time: float, repeats: int) -> dict:
    """The NMPC's C with daqp's static workspace (B, the default) and with CasADi's own
    QP call (A, malloc/free every step), timed alternately A/B/A/B."""
    executables = {}
    for label, static in (("casadi_call", False), ("static_workspace", True)):
        code = generate_c_code(spec, scratch / f"nmpc_{label}",
                               CodegenSettings(static_qp_workspace=static))
        executables[label] = build_harness(code, compiler, flags)
    runs = []
    for r in range(repeats):
        for label, executable in executables.items():
            load = _load()
            voltage, per_step, steps, worst, p99 = compiled_time(
                executable, measurements, references, min_time)
            runs.append({"variant": label, "repeat": r, "loadavg_before": load,
                         "compiled_step_us": per_step * 1e6, "steps_timed": steps,
                         "worst_step_us": worst * 1e6 if worst else None,
                         "p99_step_us": p99 * 1e6 if p99 else None,
                         "max_abs_voltage_difference": float(np.max(np.abs(
                             voltage - python_voltage)))})
            print(f"nmpc C, {label} #{r}: {per_step * 1e6:.1f} µs/step, worst "
                  f"{(worst or float('nan')) * 1e6:.1f} µs (load {load})", flush=True)
    means = {label: float(np.mean([x["compiled_step_us"] for x in runs
                                   if x["variant"] == label])) for label in executables}
    return {"runs": runs, "mean_step_us": means}


def python_step_times(controller, measurements, references):
    """Wall time of each ``controller.step`` call from Python [s], and the voltages.

    The first pass warms caches up and is discarded.
    """
    for _ in range(2):
        controller.reset(measurements[0])
        times, voltages = _one_pass(controller, measurements, references)
    return times, voltages


def _one_pass(controller, measurements, references):
    times, voltages = [], []
    for m, r in zip(measurements, references, strict=True):
        start = time.perf_counter()
        voltages.append(controller.step(0.0, m, [r]))
        times.append(time.perf_counter() - start)
    return np.array(times), np.array(voltages)


def pid_like_case(kind, params, limits, freq, duration):
    controller = default_controller(kind, params, limits)
    run = run_closed_loop(controller, params, Sine(freq),
                          ClosedLoopSettings(sample_time=limits.sample_time, duration=duration))
    measurements = np.column_stack([run.position, run.temperature])
    times, voltages = python_step_times(controller, measurements, run.reference)
    return controller_spec(controller), measurements, run.reference, voltages, \
        {"python_step_ms": step_time_stats(times)}


def nmpc_case(params, limits, freq, duration, horizon):
    """Closed loop of the Python NMPC (RTI, default settings but ``horizon``), replayed.

    The trajectory comes from ``NMPCController`` with plain (``compile_stages=False``)
    stages, the arithmetic the C is generated from; the Python timings are of the
    default controller (compiled stages), replayed on the same samples: its
    ``step_function`` alone (the warm start chained through ``warm_next``) and
    ``NMPCController.step`` (node references, step, fallback check, shift).
    """
    from dataclasses import replace

    from mpc.nmpc import NMPCController, NMPCSettings

    settings = NMPCSettings() if horizon is None else NMPCSettings(horizon=horizon)
    plain = NMPCController(params, limits, replace(settings, compile_stages=False))
    problem = plain.problem
    replay = record_nmpc_run(plain, params, Sine(freq), duration)
    samples, previews, voltages = replay.samples, replay.previews, replay.voltages
    measurements, nodes = replay.measurements, replay.nodes
    print(f"nmpc: {len(voltages)} closed-loop steps, {plain.failures} fallbacks; timing the "
          "default (compiled-stage) Python controller ...", flush=True)
    default = NMPCController(params, limits, settings)
    step = default.problem.step_function
    evaluate = default.problem.rti.evaluate  # the step on preallocated buffers
    step_times, controller_times, default_voltages, buffer_times = [], [], [], []
    for _ in range(2):  # the first pass warms caches up and is discarded
        step_times.clear(), controller_times.clear(), default_voltages.clear()
        buffer_times.clear()
        default.reset(samples[0])
        warm = default.problem.initial_warm_start(
            default.problem.model_state(samples[0]["temperature_C"], samples[0]["position_mm"]))
        for sample, preview, node in zip(samples, previews, nodes, strict=True):
            state = default.problem.model_state(sample["temperature_C"], sample["position_mm"])
            start = time.perf_counter()
            evaluate(state, node, warm)
            buffer_times.append(time.perf_counter() - start)
            start = time.perf_counter()
            warm = step(state, node, warm)[1]
            step_times.append(time.perf_counter() - start)
            start = time.perf_counter()
            default_voltages.append(default.step(0.0, sample, preview))
            controller_times.append(time.perf_counter() - start)
    extra = {"python_step_ms": step_time_stats(np.array(step_times)),
             "python_controller_step_ms": step_time_stats(np.array(controller_times)),
             "python_step_buffer_ms": step_time_stats(np.array(buffer_times)),
             "python_default_vs_plain_max_abs_voltage_difference":
                 float(np.max(np.abs(np.array(default_voltages) - np.array(voltages)))),
             "fallbacks": plain.failures, "horizon": settings.horizon,
             "variant": "rti", "qp_solver": settings.qp_solver}
    return nmpc_spec(problem), np.array(measurements), np.array(nodes), \
        np.array(voltages), extra


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_codegen.json")
    parser.add_argument("--controllers", default="pid,cascade,nmpc")
    parser.add_argument("--freq", type=float, default=0.2, help="reference frequency [Hz]")
    parser.add_argument("--duration", type=float, default=20.0, help="pid/cascade run [s]")
    parser.add_argument("--nmpc-duration", type=float, default=5.0, help="nmpc run [s]")
    parser.add_argument("--nmpc-horizon", type=int, help="default: NMPCSettings().horizon")
    parser.add_argument("--flags", default="-O2", help="C compiler flags (space-separated)")
    parser.add_argument("--min-time", type=float, default=0.5,
                        help="compiled timing runs at least this long [s]")
    parser.add_argument("--ab-repeats", type=int, default=2,
                        help="nmpc: A/B runs of the C with and without daqp's static "
                             "workspace (0: skip)")
    args = parser.parse_args(argv)
    compiler = find_c_compiler()
    if compiler is None:
        print("no C compiler found: nothing to benchmark", file=sys.stderr)
        return 1
    flags = tuple(args.flags.split())
    params = preset("paper")
    limits = ControllerLimits.for_parameters(params)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        for kind in [c.strip() for c in args.controllers.split(",") if c.strip()]:
            print(f"{kind}: closed-loop trajectory and Python timing ...", flush=True)
            if kind == "nmpc":
                case = nmpc_case(params, limits, args.freq, args.nmpc_duration,
                                 args.nmpc_horizon)
            else:
                case = pid_like_case(kind, params, limits, args.freq, args.duration)
            spec, measurements, references, python_voltage, extra = case
            code = generate_c_code(spec, scratch / kind)
            print(f"{kind}: compiling {code.source_bytes} bytes of C with {compiler} "
                  f"{' '.join(flags)} ...", flush=True)
            start = time.perf_counter()
            executable = build_harness(code, compiler, flags)
            build_s = time.perf_counter() - start
            voltage, per_step, steps, worst, p99 = compiled_time(
                executable, measurements, references, args.min_time)
            python_ms = extra["python_step_ms"]["median"]
            period = limits.sample_time
            row = {"controller": kind, "steps": len(measurements),
                   "compiled_step_us": per_step * 1e6, "compiled_steps_timed": steps,
                   "compiled_worst_step_us": worst * 1e6 if worst else None,
                   "compiled_p99_step_us": p99 * 1e6 if p99 else None,
                   "compiled_fraction_of_sample_period": per_step / period,
                   "compiled_worst_fraction_of_sample_period":
                       worst / period if worst else None,
                   **extra, "speedup_vs_python_median": python_ms * 1e-3 / per_step,
                   "source_bytes": code.source_bytes,
                   **object_sizes(code, compiler, flags, scratch), "build_s": build_s,
                   "max_abs_voltage_difference": float(np.max(np.abs(voltage
                                                                     - python_voltage)))}
            if kind == "nmpc" and args.ab_repeats > 0:
                row["nmpc_daqp_ab"] = daqp_ab(spec, scratch, compiler, flags, measurements,
                                              references, python_voltage, args.min_time,
                                              args.ab_repeats)
            rows.append(row)
            print(f"{kind}: C {row['compiled_step_us']:.3f} µs/step (worst "
                  f"{(worst or float('nan')) * 1e6:.3f} µs, "
                  f"{100 * row['compiled_worst_fraction_of_sample_period']:.2f} % of "
                  f"{1e3 * period:g} ms), Python "
                  f"{python_ms * 1e3:.1f} µs/step (median), {row['object_bytes']} object "
                  f"bytes, |ΔV| ≤ {row['max_abs_voltage_difference']:.2e}", flush=True)
    record = {"settings": {"freq_hz": args.freq, "duration_s": args.duration,
                           "nmpc_duration_s": args.nmpc_duration, "flags": list(flags),
                           "compiler": compiler, "sample_time_s": limits.sample_time,
                           "preset": "paper"},
              "machine": machine_info(), "loadavg_end": _load(), "rows": rows}
    atomic_write_text(args.out, json_text(record, indent=2))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Start-up time of a new process: the compiled-C disk cache (:mod:`sma_casadi.compile`).

Each figure is the wall time of one step in a *new* Python process (imports
excluded), with its own temporary directory as the cache:

- ``nmpc_build_s``: ``NMPCController(preset, ControllerLimits(), NMPCSettings())``
  (the stage integrators, their Jacobians, residuals and cost compiled to C);
- ``fit_functions_s``: the fit's compiled step functions
  (:func:`identification.integration.model_functions` for h0, μ+, σ+ with JIT);

each three ways: ``cold`` (the cache empty: compiled, the files in parallel, and
stored), ``cached`` (a second process: loaded) and ``off``
(``SMA_CASADI_JIT_CACHE=off``: compiled afresh although the cache holds them).
``--repeats`` processes per way; the median is reported with every value. Run on an idle machine::

    .venv/bin/python benchmarks/compile_cache.py [--out out/bench/compile_cache.json]
        [--presets paper,flexinol_381um] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from sma_casadi.bench import machine_info
from sma_casadi.data import atomic_write_text, json_text

#: What a new process times, by name: Python run after the imports, ``PRESET`` given.
STEPS = {
    "nmpc_build_s": (
        "from mpc.nmpc import NMPCController, NMPCSettings\n"
        "from sma_casadi.controllers import ControllerLimits\n"
        "from sma_casadi.parameters import preset\n"
        "t = time.perf_counter()\n"
        "NMPCController(preset(PRESET), ControllerLimits(), NMPCSettings())\n"),
    "fit_functions_s": (
        "from identification.integration import model_functions\n"
        "from sma_casadi.model import ModelSettings\n"
        "from sma_casadi.parameters import Parameters\n"
        "index = tuple(Parameters.names().index(n) for n in ('h0', 'mu_plus', 'sigma_plus'))\n"
        "t = time.perf_counter()\n"
        "model_functions(index, ModelSettings(), True, False)\n"),
}

WAYS = ("off", "cold", "cached")


def time_in_new_process(step: str, preset: str, cache: str, enabled: bool) -> float:
    """Seconds of ``STEPS[step]`` in a new process whose JIT cache lives in ``cache``."""
    code = ("import time\n" + f"PRESET = {preset!r}\n" + STEPS[step]
            + "print(time.perf_counter() - t)\n")
    env = {**os.environ, "TMPDIR": cache, "PYTHONPATH": str(Path(__file__).parents[1])}
    if not enabled:
        env["SMA_CASADI_JIT_CACHE"] = "off"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, check=True)
    return float(done.stdout.split()[-1])


def measure(step: str, preset: str, repeats: int) -> dict:
    """``{way: {"median": s, "values": [...]}}`` for the three ways of one step."""
    values = {way: [] for way in WAYS}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            # "off" last: it compiles afresh but still stores what it compiled
            values["cold"].append(time_in_new_process(step, preset, cache, True))
            values["cached"].append(time_in_new_process(step, preset, cache, True))
            values["off"].append(time_in_new_process(step, preset, cache, False))
    return {way: {"median": statistics.median(v), "values": v} for way, v in values.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/compile_cache.json")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    results = {"nmpc_build_s": {}, "fit_functions_s": None}
    for name in args.presets.split(","):
        results["nmpc_build_s"][name] = measure("nmpc_build_s", name, args.repeats)
        print(f"NMPC build ({name}): " + ", ".join(
            f"{way} {r['median']:.2f} s" for way, r in results["nmpc_build_s"][name].items()))
    results["fit_functions_s"] = measure("fit_functions_s", "paper", args.repeats)
    print("fit functions: " + ", ".join(
        f"{way} {r['median']:.2f} s" for way, r in results["fit_functions_s"].items()))
    document = {"benchmark": "compile_cache", "repeats": args.repeats, **results,
                "load_average_before": load_before, "load_average_after": os.getloadavg(),
                "machine": machine_info()}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json_text(document))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

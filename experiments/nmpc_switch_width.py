"""The NMPC's nominal tracking of slow and fast sines: switch widths, settings, the tuned cascade.

Issue 15's goal: the NMPC no worse than the cascade tuned at 0.2 Hz at every
frequency 0.005–2 Hz. This script runs the plain NMPC (default settings except
``--set`` and the prediction's switch width ε) on the nominal plant at each
frequency, for each ε (and, with ``--gains-dir``, the tuned cascade
``<gains-dir>/<preset>_cascade.json`` from ``sma-casadi tune --preset P --controller
cascade --reference sine:0.2 --out G.json``), and writes JSON and a Markdown
table (RMSE over the last period [mm], max temperature [°C]). Every run tracks
4 + 3 sin(2π f t) mm from the cold start (Ts = 10 ms, two periods or ≥ 20 s).

Run::

    python experiments/nmpc_switch_width.py --preset paper --eps 0.2,0.05 \\
        --out out/nmpc_switch_width_paper.json
    python experiments/nmpc_switch_width.py --preset paper --eps 0.2 \\
        --set 'branch_constraints="off"' --gains-dir out/tuned --out out/slow_paper_before.json
"""

from __future__ import annotations

import argparse
import time as _time
from pathlib import Path

from mpc.nmpc import NMPCController, NMPCError, NMPCSettings
from mpc.nmpc.settings import parse_overrides
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits, load_gains, make_pid_controller
from sma_casadi.data import json_text
from sma_casadi.model import ModelSettings
from sma_casadi.parameters import preset
from sma_casadi.protocols import as_stepped_controller
from sma_casadi.reference import Sine


def _row(label, run, start) -> dict:
    m = run.metrics
    return {"controller": label, "freq_hz": None, "rmse_mm": m.rmse_mm,
            "max_abs_error_mm": m.max_abs_error_mm, "max_temperature_C": m.max_temperature_C,
            "failures": run.failures, "wall_time_s": _time.perf_counter() - start}


def main(argv=None) -> int:
    """Run the sweep.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--eps", default="0.2,0.05", help="switch widths [°C/s]")
    parser.add_argument("--freqs", default="0.005,0.01,0.02,0.05,0.1,0.2,0.5,1,2")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="an NMPCSettings field for every NMPC run (repeatable)")
    parser.add_argument("--gains-dir", default=None,
                        help="directory with <preset>_cascade.json: add the tuned cascade")
    parser.add_argument("--out", default="out/nmpc_switch_width.json")
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
    except NMPCError as err:
        parser.error(str(err))
    params = preset(args.preset)
    limits = ControllerLimits.for_parameters(params)
    freqs = [float(f) for f in args.freqs.split(",")]
    controllers = []
    for eps in (float(e) for e in args.eps.split(",")):
        settings = NMPCSettings(**{**overrides, "model": ModelSettings(switch_smoothing=eps)})
        controllers.append((f"nmpc eps {eps:g}", NMPCController(params, limits, settings)))
    if args.gains_dir:
        kind, gains = load_gains(Path(args.gains_dir) / f"{args.preset}_cascade.json")
        controllers.append(("cascade_tuned",
                            as_stepped_controller(make_pid_controller(kind, gains, limits))))
    rows = []
    for label, controller in controllers:
        for freq in freqs:
            start = _time.perf_counter()
            run = run_closed_loop(controller, params, Sine(freq), ClosedLoopSettings())
            rows.append({**_row(label, run, start), "freq_hz": freq})
            r = rows[-1]
            print(f"{label}  {freq:g} Hz  RMSE {r['rmse_mm']:.4f} mm  "
                  f"max T {r['max_temperature_C']:.1f} °C  failures {r['failures']}  "
                  f"{r['wall_time_s']:.1f} s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text({"preset": args.preset, "settings": args.set, "rows": rows},
                             indent=2))
    lines = ["| controller | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
             "|---|" + "---|" * len(freqs)]
    for label, _ in controllers:
        cells = [f"{r['rmse_mm']:.3f} ({r['max_temperature_C']:.1f})" for f in freqs
                 for r in rows if r["controller"] == label and r["freq_hz"] == f]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

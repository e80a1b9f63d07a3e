"""The NMPC's nominal tracking against the width ε of its prediction's hysteresis switch.

Issue 15's offset-free work found that the NMPC's loss to the tuned cascade on slow
sines (0.005–0.02 Hz on ``paper``) is not an offset but the smoothed switch of the
prediction model (ε = 0.2 °C/s mixes the heating branch into slow cooling). This
script measures the plain NMPC (default settings except ε) on the nominal plant at
each frequency, for several ε, and writes JSON and a Markdown table.

Run::

    python experiments/nmpc_switch_width.py --preset paper --eps 0.2,0.05 \\
        --out out/nmpc_switch_width_paper.json
"""

from __future__ import annotations

import argparse
import json
import time as _time
from pathlib import Path

from mpc.nmpc import NMPCController, NMPCSettings
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.model import ModelSettings
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine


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
    parser.add_argument("--out", default="out/nmpc_switch_width.json")
    args = parser.parse_args(argv)
    params = preset(args.preset)
    limits = ControllerLimits.for_parameters(params)
    rows = []
    for eps in (float(e) for e in args.eps.split(",")):
        settings = NMPCSettings(model=ModelSettings(switch_smoothing=eps))
        controller = NMPCController(params, limits, settings)
        for freq in (float(f) for f in args.freqs.split(",")):
            start = _time.perf_counter()
            run = run_closed_loop(controller, params, Sine(freq), ClosedLoopSettings())
            m = run.metrics
            rows.append({"eps": eps, "freq_hz": freq, "rmse_mm": m.rmse_mm,
                         "max_temperature_C": m.max_temperature_C, "failures": run.failures,
                         "wall_time_s": _time.perf_counter() - start})
            print(f"eps {eps:g}  {freq:g} Hz  RMSE {m.rmse_mm:.4f} mm  "
                  f"max T {m.max_temperature_C:.1f} °C  failures {run.failures}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"preset": args.preset, "rows": rows}, indent=2) + "\n")
    freqs = sorted({r["freq_hz"] for r in rows})
    lines = ["| ε [°C/s] | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
             "|---|" + "---|" * len(freqs)]
    for eps in dict.fromkeys(r["eps"] for r in rows):
        cells = [f"{r['rmse_mm']:.3f}" for f in freqs for r in rows
                 if r["eps"] == eps and r["freq_hz"] == f]
        lines.append(f"| {eps:g} | " + " | ".join(cells) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

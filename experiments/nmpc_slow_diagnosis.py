"""Where the NMPC's error on a slow sine comes from: error, voltage, temperature and the
line search's accepted step over the scored last period, for two settings.

docs/nmpc.md ("Slow references"): before issue 15's branch-constrained step the
free Gauss–Newton step was rejected on almost every sample of the falling half
(accepted step 0, the start kept) and the wire stuck and slipped. Run::

    python experiments/nmpc_slow_diagnosis.py --preset paper --freq 0.01 \\
        --modes off,fallback --figure out/nmpc_slow_paper_001.png \\
        --out out/nmpc_slow_diagnosis.json

Prints, per tenth of the period, the mean and RMS error, the mean temperature
and the share of samples whose step was rejected (0) or shortened (< 1).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mpc.nmpc import NMPCController, NMPCSettings
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import json_text
from sma_casadi.graphics import new_figure
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine


def _phase_rows(run, steps, freq, bins=10):
    window = run.time >= run.time[-1] + (run.time[1] - run.time[0]) - 1.0 / freq - 1e-9
    phase = (run.time * freq) % 1.0
    error = run.position - run.reference
    rows = []
    for b in range(bins):
        m = window & (phase >= b / bins) & (phase < (b + 1) / bins)
        rows.append({"phase": b / bins, "mean_error_mm": float(error[m].mean()),
                     "rms_error_mm": float(np.sqrt(np.mean(error[m] ** 2))),
                     "mean_temperature_C": float(run.temperature[m].mean()),
                     "rejected": float(np.mean(steps[m] == 0)),
                     "shortened": float(np.mean(steps[m] < 1))})
    return window, rows


def main(argv=None) -> int:
    """Run the diagnosis.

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
    parser.add_argument("--freq", type=float, default=0.01)
    parser.add_argument("--modes", default="off,fallback",
                        help="NMPCSettings.branch_constraints values to compare")
    parser.add_argument("--figure", default=None, help="PNG of the last period")
    parser.add_argument("--out", default="out/nmpc_slow_diagnosis.json")
    args = parser.parse_args(argv)
    params = preset(args.preset)
    limits = ControllerLimits.for_parameters(params)
    runs, report = {}, {"preset": args.preset, "freq_hz": args.freq, "modes": {}}
    for mode in args.modes.split(","):
        controller = NMPCController(params, limits, NMPCSettings(branch_constraints=mode),
                                    keep_plans=True)
        run = run_closed_loop(controller, params, Sine(args.freq), ClosedLoopSettings())
        steps = np.array([plan.step_length for plan in controller.plans])
        window, rows = _phase_rows(run, steps, args.freq)
        runs[mode] = (run, steps, window)
        report["modes"][mode] = {"rmse_mm": run.metrics.rmse_mm,
                                 "max_temperature_C": run.metrics.max_temperature_C,
                                 "failures": run.failures, "phases": rows}
        print(f"{mode}: RMSE {run.metrics.rmse_mm:.4f} mm, max T "
              f"{run.metrics.max_temperature_C:.1f} °C")
        for r in rows:
            print(f"  phase {r['phase']:.1f}: error {r['mean_error_mm']:+.4f} "
                  f"(rms {r['rms_error_mm']:.4f}) mm, T {r['mean_temperature_C']:.1f} °C, "
                  f"rejected {r['rejected']:.2f}, shortened {r['shortened']:.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(report, indent=2))
    if args.figure:
        fig, axes = new_figure(4, 1, for_file=True, sharex=True, figsize=(8, 8.5),
                               squeeze=False)
        for mode, (run, steps, window) in runs.items():
            t = run.time[window]
            label = f"branch_constraints={mode!r} ({run.metrics.rmse_mm:.4f} mm)"
            axes[0, 0].plot(t, (run.position - run.reference)[window], label=label)
            axes[1, 0].plot(t, run.temperature[window], label=label)
            axes[2, 0].plot(t, run.voltage[window], label=label)
            axes[3, 0].plot(t, steps[window], ".", markersize=2, label=label)
        for ax, ylabel in zip(axes[:, 0], ("position error [mm]", "temperature [°C]",
                                           "voltage [V]", "accepted step"), strict=True):
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[3, 0].set_xlabel("time [s]")
        axes[0, 0].set_title(f"NMPC, {args.preset}, {args.freq:g} Hz sine, last period")
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

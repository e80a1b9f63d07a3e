"""Where in the period a controller's tracking error sits, on issue 15's mismatched plants.

The last period of a sine run is cut into ten phase bins; each bin's mean and RMS
error, mean reference and mean / peak true temperature are printed. It located the
thick wire's loss under ``mismatch_low`` at 0.01 Hz (docs/nmpc.md): at the bottom of
the sine, where the wire sits at the ambient and cannot cool further::

    python experiments/phase_errors.py --preset flexinol_381um --scenario mismatch_low \\
        --freq 0.01 --controller nmpc_of_branch
    python experiments/phase_errors.py ... --controller cascade_tuned --gains-dir DIR

The plants and controllers are ``experiments/offset_free.py``'s (``cascade_tuned`` needs
``DIR/<preset>_cascade.json`` from ``sma-casadi tune``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def phase_table(preset_name: str, scenario: str, freq: float, controller: str,
                gains_dir: str | None = None, bins: int = 10) -> list[dict]:
    """The phase bins of the last period of one run (module docstring).

    Parameters
    ----------
    preset_name : str
    scenario : {"mismatch_low", "mismatch_high"}
    freq : float
        [Hz]
    controller : str
        A name of ``offset_free.CONTROLLERS``.
    gains_dir : str, optional
        Where ``<preset>_cascade.json`` is (``cascade_tuned``).
    bins : int

    Returns
    -------
    list of dict
        ``{"phase", "mean_error_mm", "rms_error_mm", "reference_mm", "mean_T_C", "max_T_C"}``.
    """
    import offset_free as of

    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.model import SMAModel
    from sma_casadi.parameters import preset
    from sma_casadi.plants import Delayed, ModelPlant, ThermalExpansion, run_with_plant
    from sma_casadi.reference import Sine

    params, limits = preset(preset_name), ControllerLimits()
    made = of.make_controller(controller, params, limits, gains_dir, preset_name, 1)
    if made is None:
        raise SystemExit(f"error: {controller} needs {gains_dir}/{preset_name}_cascade.json")
    plant_params = of.plant_parameters(params, scenario)
    length = float(SMAModel.wire_length(SMAModel.unpack(plant_params.to_vector())))
    record = []

    def factory(sample_time):
        plant = of.TrueTemperature(ModelPlant(plant_params, sample_time), record)
        plant = ThermalExpansion(plant, of.EXPANSION, length, plant_params.ambient_temperature)
        return Delayed(plant, 1)

    reference = Sine(freq)
    run = run_with_plant(made, factory, reference, limits.sample_time, vmax=limits.vmax)
    window = run.time >= run.time[-1] + limits.sample_time - reference.period - 1e-9
    error = (run.position - run.reference)[window]
    # record[k]: the true temperature at time[k] (reset, then one per step; the last
    # step's is past the run)
    true_t = np.asarray(record)[:len(run.time)][window]
    phase = (run.time[window] - run.time[window][0]) / reference.period
    rows = []
    for k in range(bins):
        inside = (phase >= k / bins) & (phase < (k + 1) / bins)
        rows.append({"phase": k / bins, "mean_error_mm": float(np.mean(error[inside])),
                     "rms_error_mm": float(np.sqrt(np.mean(error[inside] ** 2))),
                     "reference_mm": float(np.mean(run.reference[window][inside])),
                     "mean_T_C": float(np.mean(true_t[inside])),
                     "max_T_C": float(np.max(true_t[inside]))})
    return rows


def main(argv=None) -> int:
    """Print the phase table of one run.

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
    parser.add_argument("--preset", default="flexinol_381um")
    parser.add_argument("--scenario", default="mismatch_low",
                        choices=("mismatch_low", "mismatch_high"))
    parser.add_argument("--freq", type=float, default=0.01)
    parser.add_argument("--controller", default="nmpc_of_branch")
    parser.add_argument("--gains-dir", default="out/tuned")
    args = parser.parse_args(argv)
    rows = phase_table(args.preset, args.scenario, args.freq, args.controller, args.gains_dir)
    print("| phase | mean error [mm] | RMS error [mm] | reference [mm] | mean T [°C] "
          "| max T [°C] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['phase']:.1f} | {r['mean_error_mm']:+.4f} | {r['rms_error_mm']:.4f} | "
              f"{r['reference_mm']:.2f} | {r['mean_T_C']:.1f} | {r['max_T_C']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Realistic rig logs from a known truth, and the identification workflow recovering it.

The rig of issue 14: a 0.5 mm × 1 m high-temperature wire (``flexinol_ht_500um``)
against a bias spring (28 N preload, 400 N/m), 24 V PWM (``duty`` column and a
``# supply_V: 24`` comment), position only at 100 Hz with a sensor zero of its own
per run and 0.03 mm noise; the hot wire expands (α = 1.1e-5 /K) and the load shifts
the transformation temperatures (Clausius–Clapeyron, 6.5 MPa/K). Three training
runs start cold; of the six held-out runs two start warm, said by a
``# initial_temperature_C:`` comment.

Two fits of the training runs, both with ``--offsets position_mm`` and the
datasheet preset as the start: *terms off* (the model without thermal expansion
and stress shift: h0, μ±, σ±, stroke) and *terms on* (the spring, preload and
dT/dσ given as a user knows them from the rig and the datasheet, thermal_expansion
estimated too). Each held-out run is then predicted with its offset taken from its
own baseline (the samples before the duty first changes) and, for the warm runs,
the logged initial temperature.

Run (≈ 1–2 min)::

    python experiments/rig_logs.py --out-dir out/rig --figures out/rig/figures
    # (maintainers regenerating the figures of docs/identification.md: --figures docs/img)

Writes ``OUT/train_*.csv``, ``OUT/heldout_*.csv``, ``OUT/rig_results.json`` (truth,
both fits, held-out RMSE per run) and the figures ``rig_fit.png`` (terms on),
``rig_fit_off.png`` (terms off), ``rig_heldout.png`` in ``--figures``.
``--state-discrepancy`` adds per parameter the exploratory
``std_discrepancy_state`` (δ(temperature, martensite fraction), not a FIT.json key;
see ``docs/identification.md``, "Coverage under model error").
"""

from __future__ import annotations

import argparse
import math
import sys
import time as _time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from identification import fit  # noqa: E402
from identification.settings import FitSettings  # noqa: E402
from identification.synthetic import synthetic_log  # noqa: E402
from sma_casadi.data import json_text, read_log, write_csv  # noqa: E402
from sma_casadi.model import SMAModel  # noqa: E402
from sma_casadi.parameters import preset  # noqa: E402
from sma_casadi.simulator import simulate  # noqa: E402

SUPPLY = 24.0
DT = 0.01
CC = 1 / 6.5e6            # K/Pa, 6.5 MPa per K
SPRING = {"bias_force": 28.0, "bias_spring_rate": 400.0}
#: The rig's wire: zero-stress μ± (the load adds ≈ 22–27 K), a little less stroke and
#: convection than the datasheet preset, thermal expansion and the spring on.
TRUTH = preset("flexinol_ht_500um").replace(
    h0=36.0, mu_plus=71.5, sigma_plus=3.0, mu_minus=46.0, sigma_minus=4.0, stroke=0.0142,
    thermal_expansion=1.1e-5, clausius_clapeyron=CC, **SPRING)
NOISE = {"position_mm": 0.03}
CURVES = ["h0", "mu_plus", "sigma_plus", "mu_minus", "sigma_minus", "stroke"]


def duty_profile(levels, on: float, off: float, duration: float, lead: float = 1.0):
    """Duty pulses ``0 → level → 0`` (held ``on`` and ``off`` seconds) on a 100 Hz grid.

    With ``off = 0`` the levels follow each other (a staircase with reversals:
    minor loops).

    Parameters
    ----------
    levels : sequence of float
        Duty of each pulse, repeated cyclically.
    on, off : float
        Pulse and pause lengths [s].
    duration : float
        Run length [s].
    lead : float
        Baseline before the first pulse [s] (the held-out offset comes from it).

    Returns
    -------
    (time, voltage)
        Grid [s] and the heating-equivalent voltage 24·√duty [V].
    """
    time = np.arange(int(round(duration / DT)) + 1) * DT
    duty = np.zeros_like(time)
    t, k = lead, 0
    while t < duration:
        duty[(time >= t - 1e-9) & (time < t + on - 1e-9)] = levels[k % len(levels)]
        t += on + off
        k += 1
    return time, SUPPLY * np.sqrt(duty)


#: (name, duty levels, on [s], off [s], duration [s], initial temperature or None, seed)
RUNS = {
    "train": [("train_steps", (0.11, 0.055, 0.08), 6.0, 6.0, 30.0, None, 1),
              ("train_long", (0.10, 0.06), 10.0, 5.0, 30.0, None, 2),
              ("train_minor", (0.06, 0.05, 0.065, 0.055, 0.08, 0.0, 0.06, 0.0), 3.5, 0.0, 30.0,
               None, 3)],
    "heldout": [("heldout_a", (0.12, 0.055), 5.0, 5.0, 30.0, None, 11),
                ("heldout_b", (0.06,), 8.0, 6.0, 30.0, None, 12),
                ("heldout_c", (0.13, 0.05, 0.07), 3.0, 4.0, 30.0, None, 13),
                ("heldout_d", (0.065, 0.115), 6.0, 4.0, 30.0, 42.0, 14),
                ("heldout_e", (0.05, 0.12), 7.0, 7.0, 30.0, 55.0, 15),
                ("heldout_f", (0.055, 0.07, 0.06, 0.0, 0.1, 0.05, 0.0), 4.0, 0.0, 30.0, None,
                 16)],
}


def write_runs(out_dir: Path) -> dict[str, list[Path]]:
    """Write every run of :data:`RUNS` as a contract CSV (duty at 24 V, position only).

    Parameters
    ----------
    out_dir : Path
        Directory of the logs.

    Returns
    -------
    dict
        ``{"train": [paths], "heldout": [paths]}``.
    """
    paths: dict[str, list[Path]] = {}
    for kind, runs in RUNS.items():
        for name, levels, on, off, duration, t0, seed in runs:
            time, voltage = duty_profile(levels, on, off, duration)
            offset = float(np.random.default_rng(100 + seed).uniform(-0.6, 0.6))
            columns, comments = synthetic_log(TRUTH, time, voltage, NOISE, seed,
                                              channels=("position_mm",),
                                              offsets={"position_mm": offset}, supply=SUPPLY,
                                              initial_temperature=t0)
            comments["rig"] = "experiments/rig_logs.py (synthetic truth)"
            paths.setdefault(kind, []).append(write_csv(out_dir / f"{name}.csv", columns,
                                                        comments))
    return paths


def baseline_rmse(params, path: Path) -> dict:
    """Held-out prediction of one run: offset from its own baseline, logged T0.

    Parameters
    ----------
    params : Parameters
        The fitted wire.
    path : Path
        The run.

    Returns
    -------
    dict
        ``rmse_mm``, ``offset_mm``, ``initial_temperature_C``, and the signals.
    """
    log = read_log(path)
    x0 = None
    if log.initial_temperature is not None:
        x0 = SMAModel().heating_curve_state(params, log.initial_temperature)
    sim = simulate(params, log.time, log.voltage, x0=x0)
    measured = log.channels["position_mm"]
    first_change = int(np.argmax(np.abs(np.diff(log.voltage)) > 0)) + 1
    offset = float(np.mean(measured[:first_change] - sim.position[:first_change]))
    error = measured - sim.position - offset
    return {"rmse_mm": float(np.sqrt(np.mean(error**2))), "offset_mm": offset,
            "initial_temperature_C": log.initial_temperature, "time": log.time,
            "measured": measured - offset, "predicted": sim.position,
            "temperature": sim.temperature}


def run_fits(train) -> dict:
    """The two fits of the training runs: model terms off and on.

    Parameters
    ----------
    train : list of Path
        Training runs.

    Returns
    -------
    dict
        ``{"off": FitResult, "on": FitResult}``.
    """
    datasheet = preset("flexinol_ht_500um")
    settings = FitSettings(offsets=["position_mm"], max_iterations=60)
    # Terms on: the spring and dT/dσ as the rig and the datasheet give them; the
    # datasheet's loaded μ± become zero-stress starts by removing the preload's shift.
    preload_shift = CC * SPRING["bias_force"] / datasheet.wire_cross_section
    on_base = datasheet.replace(clausius_clapeyron=CC, **SPRING,
                                mu_plus=datasheet.mu_plus - preload_shift,
                                mu_minus=datasheet.mu_minus - preload_shift)
    out = {}
    for label, base, names in (("off", datasheet, CURVES),
                               ("on", on_base, [*CURVES, "thermal_expansion"])):
        started = _time.perf_counter()
        out[label] = fit(train, names, base=base, settings=settings)
        print(f"fit terms {label}: {out[label].status}, {_time.perf_counter() - started:.1f} s,"
              f" position rmse {out[label].rmse['position_mm']:.4f} mm", flush=True)
    return out


def _figures(fits, held, fig_dir: Path) -> list[Path]:
    from sma_casadi.graphics import new_figure, save_figure

    paths = [save_figure(fits["on"].plot(), fig_dir / "rig_fit.png"),
             save_figure(fits["off"].plot(), fig_dir / "rig_fit_off.png")]
    names = list(held["on"])
    fig, axes = new_figure(2, len(names), for_file=True, figsize=(3.2 * len(names), 5.6),
                           sharex="col", squeeze=False)
    for col, name in enumerate(names):
        ax, axt = axes[0, col], axes[1, col]
        on, off = held["on"][name], held["off"][name]
        ax.plot(on["time"], on["measured"], ".", ms=1.5, color="0.5",
                label="measured − baseline")
        ax.plot(on["time"], on["predicted"], "-", lw=1.1,
                label=f"terms on ({on['rmse_mm']:.3f} mm)")
        ax.plot(off["time"], off["predicted"], "--", lw=1.1,
                label=f"terms off ({off['rmse_mm']:.3f} mm)")
        title = name + ("" if on["initial_temperature_C"] is None
                        else f", T0 {on['initial_temperature_C']:g} °C")
        ax.set_title(title, fontsize=8)
        ax.legend(fontsize=6, title="held-out rmse", title_fontsize=6)
        axt.plot(on["time"], on["temperature"], color="tab:purple", lw=1.0,
                 label="terms on, not measured")
        axt.plot(off["time"], off["temperature"], "--", color="tab:orange", lw=1.0,
                 label="terms off")
        axt.set_xlabel("time [s]")
        axt.legend(fontsize=6)
        for a in (ax, axt):
            a.grid(True, alpha=0.3)
        if col == 0:
            ax.set_ylabel("position [mm]")
            axt.set_ylabel("model temperature [°C]")
    fig.suptitle("held-out runs: prediction with the offset from each run's own baseline")
    fig.tight_layout()
    paths.append(save_figure(fig, fig_dir / "rig_heldout.png"))
    return paths


def main(argv=None) -> int:
    """Write the logs, run both fits, predict the held-out runs, write JSON and figures.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default="out/rig", help="logs and rig_results.json")
    parser.add_argument("--figures", default=None, help="directory of the figures")
    parser.add_argument("--state-discrepancy", action="store_true",
                        help="also the exploratory δ(temperature, martensite fraction) std")
    args = parser.parse_args(argv)
    out_dir = Path(args.out_dir)
    paths = write_runs(out_dir)
    fits = run_fits(paths["train"])
    held = {label: {p.stem: baseline_rmse(result.parameters, p) for p in paths["heldout"]}
            for label, result in fits.items()}
    preload_shift = CC * SPRING["bias_force"] / TRUTH.wire_cross_section
    report = {"truth": TRUTH.to_dict(), "preload_shift_K": preload_shift, "fits": {}}
    for label, result in fits.items():
        truth = TRUTH.to_dict()
        if label == "off":   # without the stress shift μ± are the loaded ones (at rest)
            truth["mu_plus"] += preload_shift
            truth["mu_minus"] += preload_shift
        entry = {"estimate": result.estimate, "status": result.status,
                 "train_rmse_mm": result.rmse["position_mm"], "parameters": {}}
        states = result.report.state_discrepancy_std if args.state_discrepancy else None
        for j, name in enumerate(result.estimate):
            value, std = result.values[name], result.std[name]
            disc = result.std_discrepancy[name]
            entry["parameters"][name] = {
                "value": value, "std": std, "truth": truth[name],
                "error_in_std": (value - truth[name]) / std if std and math.isfinite(std)
                else None, "std_robust": result.std_robust[name], "std_discrepancy": disc,
                "error_in_std_discrepancy": (value - truth[name]) / disc
                if disc and math.isfinite(disc) else None}
            if states is not None:
                state = float(states[j])
                entry["parameters"][name].update(
                    std_discrepancy_state=state,
                    error_in_std_discrepancy_state=(value - truth[name]) / state
                    if state and math.isfinite(state) else None)
        entry["heldout_rmse_mm"] = {k: v["rmse_mm"] for k, v in held[label].items()}
        entry["heldout_rmse_max_mm"] = max(entry["heldout_rmse_mm"].values())
        entry["heldout_rmse_mean_mm"] = float(np.mean(list(entry["heldout_rmse_mm"].values())))
        report["fits"][label] = entry
        print(f"terms {label}: held-out rmse per run [mm] "
              + ", ".join(f"{k} {v:.3f}" for k, v in entry["heldout_rmse_mm"].items())
              + f" (max {entry['heldout_rmse_max_mm']:.3f}, mean "
              f"{entry['heldout_rmse_mean_mm']:.3f})")
        for name, p in entry["parameters"].items():
            err = p["error_in_std"]
            err_d = p["error_in_std_discrepancy"]
            state, err_s = p.get("std_discrepancy_state"), p.get("error_in_std_discrepancy_state")
            print(f"  {name:<18} {p['value']:>12.5g} ± {p['std']:.3g}   truth {p['truth']:.5g}"
                  + ("" if err is None else f"   ({err:+.1f} std)")
                  + f"   ± discr. {p['std_discrepancy']:.3g}"
                  + ("" if err_d is None else f" ({err_d:+.1f})")
                  + ("" if state is None else f"   ± state {state:.3g}")
                  + ("" if err_s is None else f" ({err_s:+.1f})"))
    (out_dir / "rig_results.json").write_text(json_text(report, indent=2))
    print(f"wrote {out_dir}/rig_results.json")
    if args.figures:
        for path in _figures(fits, held, Path(args.figures)):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The full controller benchmark: PID, cascade (default and tuned), NMPC and the oracle.

    python experiments/full_benchmark.py                    # everything, --jobs = the cores
    python experiments/full_benchmark.py --jobs 2 --resume  # after an interruption
    python experiments/full_benchmark.py --quick            # 3 frequencies, paper, no mismatch
    python experiments/full_benchmark.py --gains-dir out/tuned --out-dir out/full_benchmark
    python experiments/full_benchmark.py --scheduler tcp://10.0.0.5:8786   # a Dask cluster

For each preset (``paper``, ``flexinol_381um``) and frequency, every controller
tracks 4 + 3 sin(2π f t) mm from the cold start (Ts = 10 ms, 0–10 V, tmax 90 °C,
two periods or ≥ 20 s, metrics over the last period). Tuned ``pid`` / ``cascade``
rows appear when ``<gains-dir>/<preset>_<controller>.json`` or
``<gains-dir>/<controller>.json`` (GAINS.json) exists.

Mismatch scenarios, the controllers keeping the nominal model:

- ``h0+10%,mu+2C`` and ``h0-10%,mu+2C``: the project's model as plant with
  h0 ±10 % and μ± + 2 °C, at ``--mismatch-freqs``;
- ``h0+15%,mu+3C,sigma*1.3,TE,delay1`` and ``h0-15%,mu-3C,sigma*1.3,TE,delay1``
  (issue 15): h0 ±15 %, μ± ±3 °C, σ± × 1.3, plus thermal expansion of the wire
  (:class:`~sma_casadi.plants.ThermalExpansion`, ``--expansion`` 1e-5 /K on the
  wire's length) and a one-sample sensor delay (:class:`~sma_casadi.plants.Delayed`),
  at ``--structural-freqs`` (default every frequency). These plants are run
  through :func:`~sma_casadi.plants.run_with_plant`: rows hold what the plant
  reported (the delayed, expanded position and the delayed temperature, whose
  maximum is the true one's but for the last sample).

With ``--mismatch-oracle`` the oracle runs on the mismatched plants too (it knows
the plant's parameters — not its delay and expansion, so those rows are no
bound and say so). The oracle starts from the best run of the same scenario and
frequency and tracks the optimised part of the run (the lead-in before the
window and the window); ``oracle_window`` minimises the window's error alone
(``lead_weight = 0``), a bound on the metric itself as far as Ipopt finds it,
which exploits the window's start (see :mod:`mpc.oracle`).

The runs are tasks of :func:`sma_casadi.bench.run_benchmark` on the executor
seam (``--jobs N`` local processes, default the cores; ``--scheduler``); each
finished run is appended to ``<out-dir>/full_benchmark.jsonl`` as it completes,
so a crash loses only the runs in flight and ``--resume`` reruns only the
others. Step times are comparable only between runs that had a core each
(``--jobs`` ≤ idle cores); the worker count is in the JSON's settings. The old
recipe (one process per preset with ``&``, then ``--merge``) is not needed any
more; ``--merge`` still concatenates such per-preset directories.

Writes ``<out-dir>/full_benchmark.json`` (BENCH.json rows plus ``preset``,
``scenario``, ``cold_solve_ms``), ``full_benchmark.md`` and
``rmse_vs_frequency_<preset>.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from sma_casadi.bench import BenchPlant, BenchSettings, machine_info, run_benchmark
from sma_casadi.controllers import load_gains
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.errors import InputError
from sma_casadi.graphics import pyplot, save_figure
from sma_casadi.parallel import make_executor
from sma_casadi.parameters import preset
from sma_casadi.plants import Delayed, ThermalExpansion, compose, layer, model_plant

FREQS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
QUICK_FREQS = (0.2, 1.0, 2.0)


def tuned_gains(gains_dir, preset_name):
    """``{"pid_tuned": gains, "cascade_tuned": gains}`` for the GAINS files that exist."""
    found = {}
    if gains_dir is None:
        return found
    for kind in ("pid", "cascade"):
        for path in (Path(gains_dir) / f"{preset_name}_{kind}.json",
                     Path(gains_dir) / f"{kind}.json"):
            if path.is_file():
                loaded_kind, gains = load_gains(path)
                if loaded_kind == kind:
                    found[f"{kind}_tuned"] = gains
                    break
    return found


#: Labels of the benchmark that are not registry names, and their options.
KINDS = {"pid_tuned": "pid", "cascade_tuned": "cascade", "oracle_window": "oracle"}
OPTIONS = {"oracle_window": {"lead_weight": 0.0}}
ORACLE_LABELS = ("oracle", "oracle_window")


def scenarios(nominal, mismatch: bool, structural: bool, expansion: float) -> dict:
    """``{name: BenchPlant}`` of the runs on one preset (see the module docstring)."""
    out = {"nominal": BenchPlant("nominal", nominal)}
    if mismatch:
        shift = {"mu_plus": nominal.mu_plus + 2, "mu_minus": nominal.mu_minus + 2}
        for name, scale in (("h0+10%,mu+2C", 1.1), ("h0-10%,mu+2C", 0.9)):
            out[name] = BenchPlant(name, nominal.replace(h0=scale * nominal.h0, **shift))
    if structural:
        for sign in (+1, -1):
            name = f"h0{'+-'[sign < 0]}15%,mu{'+-'[sign < 0]}3C,sigma*1.3,TE,delay1"
            params = nominal.replace(h0=(1 + 0.15 * sign) * nominal.h0,
                                     mu_plus=nominal.mu_plus + 3 * sign,
                                     mu_minus=nominal.mu_minus + 3 * sign,
                                     sigma_plus=1.3 * nominal.sigma_plus,
                                     sigma_minus=1.3 * nominal.sigma_minus).validate()
            factory = compose(model_plant(params),
                              layer(ThermalExpansion, coefficient=expansion,
                                    length=params.wire_length,
                                    ambient=params.ambient_temperature),
                              layer(Delayed, samples=1))
            out[name] = BenchPlant(name, params, factory)
    return out


def _legacy_fields(row: dict) -> dict:
    """The oracle fields under their earlier names too (full_benchmark.json kept them)."""
    if "improved" in row:
        row.update(oracle_improved=row["improved"], oracle_guess_rmse_mm=row["guess_rmse_mm"])
    return row


def _fmt(value, spec):
    return "—" if value is None else format(value, spec)


def markdown(rows, workers=None):
    """The rows as a Markdown table, the oracle rows' notes and the worker count."""
    lines = ["| preset | scenario | controller | f [Hz] | RMSE [mm] | max err [mm] | max T [°C] |"
             " energy [J] | step median [ms] | p99 [ms] | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["solve_time_ms"]
        lines.append(f"| {r['preset']} | {r['scenario']} | {r['controller']} | {r['freq_hz']:g} |"
                     f" {r['rmse_mm']:.3f} | {r['max_abs_error_mm']:.3f} |"
                     f" {r['max_temperature_C']:.1f} | {_fmt(r['energy_J'], '.2f')} |"
                     f" {_fmt(t['median'], '.3f')} | {_fmt(t['p99'], '.3f')} | {r['failures']} |")
    notes = [f"- {r['preset']} {r['scenario']} {r['controller']} {r['freq_hz']:g} Hz: {r['note']}"
             for r in rows if r.get("note")]
    if notes:
        lines += ["", *notes]
    if workers is not None:
        lines += ["", f"Step times measured with {workers} worker process(es) on "
                  f"{os.cpu_count()} core(s): comparable only when each run had a core to itself."]
    return "\n".join(lines) + "\n"


def plot(rows, preset_name, path):
    """RMSE against frequency: one panel per scenario, one colour per controller.

    The nominal plant first, then each mismatch scenario; a controller keeps its
    colour and marker in every panel, and one legend below names them.
    """
    plt = pyplot()
    mine = [r for r in rows if r["preset"] == preset_name]
    controllers = list(dict.fromkeys(r["controller"] for r in mine))
    scenarios = list(dict.fromkeys(r["scenario"] for r in mine))
    columns = min(len(scenarios), 3)
    lines = -(-len(scenarios) // columns)
    fig, axes = plt.subplots(lines, columns, figsize=(4.2 * columns, 3.4 * lines + 0.9),
                             squeeze=False, sharex=True, sharey=True)
    markers = "osD^v<>px*h"
    handles = {}
    for ax, scenario in zip(axes.flat, scenarios, strict=False):
        for i, name in enumerate(controllers):
            sel = [r for r in mine if r["scenario"] == scenario and r["controller"] == name]
            if not sel:
                continue
            (line,) = ax.loglog([r["freq_hz"] for r in sel], [r["rmse_mm"] for r in sel],
                                marker=markers[i % len(markers)], color=f"C{i % 10}",
                                lw=1.6, ms=4, label=name)
            handles.setdefault(name, line)
        ax.set_title(scenario, fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes.flat[len(scenarios):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("reference frequency [Hz]")
    for ax in axes[:, 0]:
        ax.set_ylabel("RMSE, last period [mm]")
    fig.suptitle(f"sinusoid tracking, {preset_name}")
    fig.legend(list(handles.values()), list(handles), loc="lower center",
               ncol=min(len(handles), 5), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.9 / (3.4 * lines + 0.9) + 0.02, 1, 1))
    save_figure(fig, path)
    plt.close(fig)


def write(record, out_dir):
    """full_benchmark.json, .md and one figure per preset."""
    out_dir = Path(out_dir)
    rows = record["rows"]
    atomic_write_text(out_dir / "full_benchmark.json", json_text(record, indent=2))
    atomic_write_text(out_dir / "full_benchmark.md",
                      markdown(rows, record["settings"].get("workers")))
    for preset_name in record["settings"]["presets"]:
        plot(rows, preset_name, out_dir / f"rmse_vs_frequency_{preset_name}.png")


def merge(directories, out_dir):
    """Concatenate the records of runs made per preset (e.g. one process per core)."""
    missing = [str(Path(d) / "full_benchmark.json") for d in directories
               if not (Path(d) / "full_benchmark.json").is_file()]
    if missing:
        print(f"error: --merge: no {missing[0]} (run the benchmark with --out-dir there first)",
              file=sys.stderr)
        return 2
    records = [json.loads((Path(d) / "full_benchmark.json").read_text()) for d in directories]
    merged = dict(records[0])
    merged["settings"] = dict(records[0]["settings"],
                              presets=[p for r in records for p in r["settings"]["presets"]])
    merged["rows"] = [row for r in records for row in r["rows"]]
    merged["parts"] = [{"directory": str(d), "machine": r["machine"]}
                       for d, r in zip(directories, records, strict=True)]
    write(merged, out_dir)
    print(f"merged {len(merged['rows'])} rows -> {out_dir}/full_benchmark.json, .md, .png")
    return 0


def main(argv=None):
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default="out/full_benchmark")
    parser.add_argument("--gains-dir", default="out/tuned")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    parser.add_argument("--freqs", help="comma-separated [Hz] (default: the nine of the issue)")
    parser.add_argument("--controllers", default="pid,cascade,nmpc,oracle,oracle_window")
    parser.add_argument("--duration", type=float,
                        help="per run [s] (default two periods, ≥ 20 s; shorter for a check)")
    parser.add_argument("--quick", action="store_true",
                        help="paper only, 0.2/1/2 Hz, no mismatch run")
    parser.add_argument("--no-mismatch", action="store_true")
    parser.add_argument("--mismatch-freqs", default="0.05,0.2,0.5,1,2",
                        help="frequencies of the h0 ±10 %% runs [Hz]")
    parser.add_argument("--no-structural", action="store_true",
                        help="leave out the issue-15 plants (±15 %%, ±3 °C, σ×1.3, "
                        "expansion, delay)")
    parser.add_argument("--structural-freqs",
                        help="frequencies of the issue-15 plants [Hz] (default: all of --freqs)")
    parser.add_argument("--expansion", type=float, default=1e-5,
                        help="thermal expansion of the issue-15 plants [1/K]")
    parser.add_argument("--mismatch-oracle", action="store_true",
                        help="also solve the oracle on the mismatched plants (slow)")
    parser.add_argument("--jobs", type=int, help="local worker processes (default: the cores)")
    parser.add_argument("--scheduler", help="a Dask scheduler tcp://HOST:PORT")
    parser.add_argument("--resume", action="store_true",
                        help="skip the runs already in <out-dir>/full_benchmark.jsonl")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--merge", nargs="+", metavar="DIR",
                        help="only merge the full_benchmark.json of these directories "
                             "(runs of other presets) into --out-dir")
    args = parser.parse_args(argv)
    out_dir = Path(args.out_dir)
    if args.merge:
        return merge(args.merge, out_dir)
    freqs = tuple(float(f) for f in args.freqs.split(",")) if args.freqs else (
        QUICK_FREQS if args.quick else FREQS)
    presets = ["paper"] if args.quick else args.presets.split(",")
    mismatch = not (args.quick or args.no_mismatch)
    structural = mismatch and not args.no_structural
    mismatch_freqs = tuple(f for f in (float(x) for x in args.mismatch_freqs.split(","))
                           if f in freqs)
    structural_freqs = freqs if not args.structural_freqs else tuple(
        f for f in (float(x) for x in args.structural_freqs.split(",")) if f in freqs)
    try:
        executor = make_executor(args.jobs, args.scheduler)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    workers = args.jobs or os.cpu_count() or 1
    checkpoint = out_dir / "full_benchmark.jsonl"
    resume = args.resume
    rows = []
    with executor:
        for preset_name in presets:
            nominal = preset(preset_name)
            gains = tuned_gains(args.gains_dir, preset_name)
            names = args.controllers.split(",")
            names += [g for g in gains if g.removesuffix("_tuned") in names]
            # Every controller runs before the oracles, whose initial guess is the best run
            # (lowest RMSE) of the same scenario and frequency (run_benchmark's second stage).
            names = sorted(names, key=lambda n: n in ORACLE_LABELS)
            for scenario, plant in scenarios(nominal, mismatch, structural,
                                             args.expansion).items():
                run_freqs = (freqs if scenario == "nominal" else
                             structural_freqs if plant.factory is not None else mismatch_freqs)
                controllers = tuple(n for n in names if scenario == "nominal"
                                    or args.mismatch_oracle or n not in ORACLE_LABELS)
                if not run_freqs or not controllers:
                    continue
                settings = BenchSettings(controllers=controllers, freqs=run_freqs,
                                         duration=args.duration)
                result = run_benchmark(settings, nominal, nominal, gains, progress=None,
                                       plants=[plant], executor=executor,
                                       checkpoint=checkpoint, resume=resume,
                                       keep_runs=False, show_progress=not args.quiet,
                                       workers=workers, kinds=KINDS, options=OPTIONS)
                resume = True  # later scenarios append to the same checkpoint
                for row in result.rows:
                    row = _legacy_fields({"preset": preset_name, "scenario": scenario,
                                          **row.to_dict()})
                    rows.append(row)
                    t = row["solve_time_ms"]
                    if not args.quiet:
                        print(f"{preset_name:>15s} {scenario:>13s} {row['controller']:>14s} "
                              f"{row['freq_hz']:6g} Hz  RMSE {row['rmse_mm']:7.3f} mm  max T "
                              f"{row['max_temperature_C']:6.1f} °C  step "
                              f"{_fmt(t['median'], '.3f')}/{_fmt(t['p99'], '.3f')} ms  "
                              f"failures {row['failures']}", flush=True)
    record = {"settings": {"freqs": list(freqs), "presets": presets, "sample_time": 0.01,
                           "vmax": 10.0, "tmax": 90.0, "duration": args.duration,
                           "mismatch": mismatch, "mismatch_freqs": list(mismatch_freqs),
                           "structural": structural, "structural_freqs": list(structural_freqs),
                           "expansion_per_K": args.expansion, "workers": workers,
                           "scheduler": args.scheduler},
              "machine": machine_info(), "rows": rows}
    write(record, out_dir)
    nmpc = [r for r in rows if r["controller"] == "nmpc"]
    if nmpc:
        median = np.median([r["solve_time_ms"]["median"] for r in nmpc])
        worst = max(r["solve_time_ms"]["p99"] for r in nmpc)
        print(f"NMPC step median over runs {median:.3f} ms, worst p99 {worst:.3f} ms")
    print(f"wrote {out_dir}/full_benchmark.json, .md and rmse_vs_frequency_*.png "
          f"(runs in {checkpoint})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The seed paper's Fig. 5, reproduced, and a sweep to higher frequencies.

PID and cascade PID (default gains from the SIMC rule of
``sma_casadi.tuning_rules``, the same procedure for both) track
4 + 3 sin(2π f t) mm with a 0–10 V supply and a 90 °C limit.

    python experiments/paper_fig5.py --out out

writes ``out/fig5_<preset>.png`` (position and temperature panels at 0.005,
0.01 and 0.02 Hz), ``out/sweep_<preset>.png`` (RMSE and max temperature from
0.005 to 1 Hz), ``out/paper_fig5.json`` and ``out/paper_fig5.md`` (the tables),
for the ``paper`` and ``flexinol_381um`` presets, and prints the tables.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sma_casadi.bench import BenchSettings, machine_info, run_benchmark
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.graphics import (
    REFERENCE_STYLE,
    limit_line,
    new_figure,
    save_figure,
    series_styles,
)
from sma_casadi.parameters import preset

PAPER_FREQS = (0.005, 0.01, 0.02)
SWEEP_FREQS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)


def fig5(result, path, title):
    """Position (left) and temperature (right) per frequency, PID vs cascade.

    Each controller keeps one colour in both panels; the reference is black dashed,
    drawn on top of the lines.
    """
    freqs = PAPER_FREQS
    controllers = ("pid", "cascade")
    styles = series_styles(controllers)
    fig, axes = new_figure(len(freqs), 2, for_file=True, figsize=(11, 2.6 * len(freqs)),
                           squeeze=False)
    for row, freq in enumerate(freqs):
        ax_x, ax_t = axes[row]
        for name in controllers:
            run = result.runs[(name, freq)]
            ax_x.plot(run.time, run.position, lw=1.2, label=name, **styles[name])
            ax_t.plot(run.time, run.temperature, lw=1.2, label=name, **styles[name])
        first = result.runs[(controllers[0], freq)]
        ax_x.plot(first.time, first.reference, label="reference", **REFERENCE_STYLE)
        limit_line(ax_t, result.settings.tmax)
        ax_x.set(ylabel="position [mm]", title=f"sinusoid tracking at {freq:g} Hz")
        ax_t.set(ylabel="temperature [°C]", title=f"temperature at {freq:g} Hz")
        for ax in (ax_x, ax_t):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="lower right")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


def sweep_figure(results, path):
    """RMSE and max temperature against frequency, both presets.

    One colour per controller, one line style per preset.
    """
    fig, axes = new_figure(1, 2, for_file=True, figsize=(11, 4))
    line_styles = {"paper": "-", "flexinol_381um": "--"}
    colours = series_styles(c for result in results.values() for c in result.settings.controllers)
    for name, result in results.items():
        for controller in result.settings.controllers:
            rows = [r for r in result.rows if r.controller == controller]
            label = f"{controller} ({name})"
            look = {**colours[controller], "ls": line_styles.get(name, "-")}
            axes[0].loglog([r.freq_hz for r in rows], [r.rmse_mm for r in rows], "o",
                           label=label, **look)
            axes[1].semilogx([r.freq_hz for r in rows], [r.max_temperature_C for r in rows], "o",
                             label=label, **look)
    tmax = next(iter(results.values())).settings.tmax
    limit_line(axes[1], tmax)
    axes[0].set(xlabel="frequency [Hz]", ylabel="RMSE over last period [mm]")
    axes[1].set(xlabel="frequency [Hz]", ylabel="max temperature [°C]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    """Run the experiment; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out", help="output directory")
    parser.add_argument("--presets", default="paper,flexinol_381um")
    args = parser.parse_args(argv)
    out = Path(args.out)
    results, tables, record = {}, [], {"machine": machine_info(), "presets": {}}
    for name in args.presets.split(","):
        start = time.perf_counter()
        print(f"{name}: PID vs cascade at {', '.join(f'{f:g}' for f in SWEEP_FREQS)} Hz")
        result = run_benchmark(BenchSettings(freqs=SWEEP_FREQS), preset(name))
        results[name] = result
        fig5(result, out / f"fig5_{name}.png", f"Fig. 5 reproduced, preset {name}")
        record["presets"][name] = result.to_json()["rows"]
        tables.append(f"### preset `{name}`\n\n{result.table()}\n")
        print(f"  ({time.perf_counter() - start:.1f} s)")
    sweep_figure(results, out / "sweep.png")
    markdown = "\n".join(tables)
    atomic_write_text(out / "paper_fig5.md", markdown)
    atomic_write_text(out / "paper_fig5.json", json_text(record, indent=2))
    print()
    print(markdown)
    print(f"figures: {out}/fig5_<preset>.png, {out}/sweep.png; tables: {out}/paper_fig5.md")


if __name__ == "__main__":
    main()

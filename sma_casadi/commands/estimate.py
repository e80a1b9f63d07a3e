"""``sma-casadi estimate``: self-sensing offline — T, ξ and position from a log's v and i."""

from __future__ import annotations

import math

from ..cli import parameters_from_args
from ..data import read_log
from ..errors import InputError
from ..estimator import EstimatorSettings, estimate_log


def configure(parser):
    """Add the options of ``estimate``."""
    parser.add_argument("log", metavar="LOG.csv", help="log with time_s, voltage_V (or duty) "
                        "and current_A; temperature_C / position_mm, if present, are compared")
    parser.add_argument("--out", required=True, metavar="EST.csv", help="estimates CSV")
    parser.add_argument("--plot", nargs="?", const=True, default=None, metavar="EST.png",
                        help="also save a figure (default: EST.csv with .png)")
    parser.add_argument("--supply", type=float, help="PWM supply [V] for logs with duty")
    noise = parser.add_argument_group("estimator")
    defaults = EstimatorSettings()
    noise.add_argument("--resistance-noise", type=float, default=defaults.resistance_noise,
                       help="std of a v/i reading [Ω] (default %(default)s)")
    noise.add_argument("--current-noise", type=float, default=defaults.current_noise,
                       help="std of the current reading [A] (default %(default)s)")
    noise.add_argument("--temperature-process-noise", type=float,
                       default=defaults.temperature_process_noise,
                       help="thermal model error q_T [°C/√s] (default %(default)s)")
    noise.add_argument("--martensite-process-noise", type=float,
                       default=defaults.martensite_process_noise,
                       help="hysteresis model error q_ξ [1/√s] (default %(default)s)")
    noise.add_argument("--initial-temperature", type=float,
                       help="prior mean of T [°C] (default: ambient)")


def _plot_path(args):
    if args.plot is True:
        out = str(args.out)
        return (out[:-4] if out.lower().endswith(".csv") else out) + ".png"
    return args.plot


def run(args) -> int:
    """Run ``estimate``; returns the exit status."""
    params = parameters_from_args(args)
    settings = EstimatorSettings(resistance_noise=args.resistance_noise,
                                 current_noise=args.current_noise,
                                 temperature_process_noise=args.temperature_process_noise,
                                 martensite_process_noise=args.martensite_process_noise,
                                 initial_temperature=args.initial_temperature)
    log = read_log(args.log, supply=args.supply)
    if log.ignored_columns:
        print(f"note: ignoring column(s) {', '.join(log.ignored_columns)}")
    result = estimate_log(log, params, settings)
    readings = int(sum(math.isfinite(r) for r in result.resistance))
    if readings == 0:
        raise InputError(f"{args.log}: no usable reading (voltage and current both non-zero)")
    plot_path = _plot_path(args)
    figure = result.plot(title=f"self-sensing estimate: {log.name}") if plot_path else None
    result.to_csv(args.out)
    if figure is not None:
        from ..graphics import save_figure

        save_figure(figure, plot_path)
    print(f"estimated {len(result.time)} samples ({readings} resistance readings, "
          f"{len(result.time) - readings} prediction-only)")
    for channel, err in result.errors().items():
        unit = {"temperature_C": "°C", "position_mm": "mm"}.get(channel, "")
        print(f"  {channel}: RMSE {err['rmse']:.3g} {unit}, max |error| {err['max_abs']:.3g} "
              f"{unit}, mean σ {err['mean_std']:.3g} {unit}, within 2σ "
              f"{100 * err['within_2std']:.0f} %")
    print(f"-> {args.out}" + (f", {plot_path}" if plot_path else ""))
    return 0

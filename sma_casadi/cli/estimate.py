"""``sma-casadi estimate``: self-sensing offline — T, ξ and position from a log's v and i."""

from __future__ import annotations

import math
import sys

import numpy as np

from ..errors import InputError
from .options import (
    MAX_VOLTAGE,
    check_log,
    log_start_temperature,
    notice_ignored_columns,
    number,
    parameters_from_args,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ()

EXAMPLES = """\
examples:
  sma-casadi estimate rig.csv --out est.csv --plot
  sma-casadi estimate rig_pwm.csv --supply 24 --resistance-noise 0.3 --out est.csv
"""


def configure(parser):
    """Add the options of ``estimate``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    from ..estimator import EstimatorSettings

    parser.add_argument("log", metavar="LOG.csv", help="log with time_s, voltage_V (or duty) "
                        "and current_A; temperature_C / position_mm, if present, are compared")
    parser.add_argument("--out", required=True, metavar="EST.csv", help="estimates CSV")
    parser.add_argument("--plot", nargs="?", const=True, default=None, metavar="EST.png",
                        help="also save a figure (without a name: EST.csv with .png)")
    parser.add_argument("--supply", type=number(0, MAX_VOLTAGE, lo_open=True, unit="V"),
                        help="PWM supply [V] for logs with duty")
    noise = parser.add_argument_group("estimator")
    defaults = EstimatorSettings()
    noise.add_argument("--resistance-noise", type=number(0, 1e6, lo_open=True),
                       default=defaults.resistance_noise, help="std of a v/i reading [Ω]")
    noise.add_argument("--current-noise", type=number(0, 1e6), default=defaults.current_noise,
                       help="std of the current reading [A]")
    noise.add_argument("--temperature-process-noise", type=number(0, 1e6),
                       default=defaults.temperature_process_noise,
                       help="thermal model error q_T [°C/√s]")
    noise.add_argument("--martensite-process-noise", type=number(0, 1e6),
                       default=defaults.martensite_process_noise,
                       help="hysteresis model error q_ξ [1/√s]")
    noise.add_argument("--initial-temperature", type=number(-273.15, 1000.0, lo_open=True,
                                                            unit="°C"),
                       help="prior mean of T [°C] (default: the log's "
                       "'# initial_temperature_C:' comment, else a --params FIT.json's "
                       "estimate for a log of the same name, else its first temperature_C "
                       "sample, as simulate and fit's validation start it, else the ambient)")


def _plot_path(args):
    if args.plot is True:
        out = str(args.out)
        return (out[:-4] if out.lower().endswith(".csv") else out) + ".png"
    return args.plot


def _prior_temperature(args, log, params) -> tuple[float, str]:
    """The estimator's prior mean of T and where it came from.

    :func:`~sma_casadi.cli.options.log_start_temperature` (the rule of ``fit``'s
    validation and ``simulate``), else the model's ambient temperature.

    Parameters
    ----------
    args : argparse.Namespace
    log : ExperimentLog
    params : Parameters

    Returns
    -------
    (float, str)
        T0 [°C] and its source.
    """
    start = log_start_temperature(args, log)
    return (params.ambient_temperature, "the model's ambient") if start is None else start


def run(args) -> int:
    """Run ``estimate``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit status (0).

    Raises
    ------
    InputError
        If the log has no usable reading (voltage and current both non-zero, of the
        same sign), or for other bad input (the command exits 2).
    """
    from ..data import read_log
    from ..estimation.offline import opposite_sign_samples, resistance_warning
    from ..estimator import EstimatorSettings, estimate_log
    from ..model import ModelSettings

    params = parameters_from_args(args)
    plot_path = _plot_path(args)
    with Outputs({"LOG.csv": args.log, "--params": args.params}) as outputs:
        out = outputs.file(args.out, "--out")
        plot = outputs.figure(plot_path, "--plot") if plot_path else None
        log = read_log(args.log, supply=args.supply)
        notice_ignored_columns(log)
        check_log(log, ModelSettings().max_step)
        t0, source = _prior_temperature(args, log, params)
        settings = EstimatorSettings(resistance_noise=args.resistance_noise,
                                     current_noise=args.current_noise,
                                     temperature_process_noise=args.temperature_process_noise,
                                     martensite_process_noise=args.martensite_process_noise,
                                     initial_temperature=t0)
        result = estimate_log(log, params, settings)
        readings = int(sum(math.isfinite(r) for r in result.resistance))
        mask = opposite_sign_samples(log.voltage, log.channels["current_A"],
                                     settings.min_reading_voltage)
        opposite = int(mask.sum())
        if readings == 0 and opposite:
            negative = bool(np.all(log.channels["current_A"][mask] < 0))
            what = ("current_A is negative" if negative
                    else "current_A has the opposite sign of voltage_V")
            raise InputError(f"{args.log}: no usable reading: {what} at all {opposite} samples "
                             f"with |voltage| ≥ {settings.min_reading_voltage:g} V (a reversed "
                             "probe or sign convention?)")
        if readings == 0:
            raise InputError(f"{args.log}: no usable reading (voltage and current both non-zero)")
        if opposite:
            print(f"warning: {args.log}: {opposite} samples with current_A of the opposite sign "
                  "of voltage_V are not read (prediction-only)", file=sys.stderr)
        implausible = resistance_warning(params, result.resistance)
        if implausible:
            print(f"warning: {args.log}: {implausible}", file=sys.stderr)
        result.to_csv(out)
        if plot is not None:
            from ..graphics import save_figure

            save_figure(result.plot(title=f"self-sensing estimate: {log.name}"), plot)
        outputs.commit()
    print(f"estimated {len(result.time)} samples ({readings} resistance readings, "
          f"{len(result.time) - readings} prediction-only)")
    print(f"initial temperature {t0:.4g} °C (from {source})")
    for channel, err in result.errors().items():
        unit = {"temperature_C": "°C", "position_mm": "mm"}.get(channel, "")
        print(f"  {channel}: RMSE {err['rmse']:.3g} {unit}, max |error| {err['max_abs']:.3g} "
              f"{unit}, mean σ {err['mean_std']:.3g} {unit}, within 2σ "
              f"{100 * err['within_2std']:.0f} %")
    print(f"-> {args.out}" + (f", {plot_path}" if plot_path else ""))
    sys.stdout.flush()
    return 0

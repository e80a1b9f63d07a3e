"""``sma-casadi bench``: controllers on sinusoid tracking, BENCH.json and trajectories.

The runs (controllers × frequencies × plants) are tasks on the executor seam
(:mod:`sma_casadi.parallel`): ``--jobs N`` local processes (default one per
core), ``--scheduler tcp://HOST:PORT`` a Dask cluster. Each finished task is
appended to a JSON-lines checkpoint (``--checkpoint FILE``, default
``OUT.jsonl`` next to ``--out``), which is *not* an output of the transaction:
it survives a crash or an interruption, and ``--resume`` reruns only the tasks
it does not hold. The default checkpoint is deleted once the outputs are
written; one named with ``--checkpoint`` is kept.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import InputError
from . import signals
from .options import (
    add_limit_options,
    check_work,
    integer,
    limits_from_args,
    number,
    parameters_from_args,
    parse_list,
)
from .outputs import Outputs

#: Packages imported when this subcommand is configured or run.
REQUIRES = ()

EXAMPLES = """\
examples:
  sma-casadi bench --controllers pid,cascade,nmpc --freqs 0.05,0.5 --out bench.json \\
      --trajectories traj --plot-dir figures
  sma-casadi bench --controllers cascade --gains gains_cascade.json --freqs 0.2 --out b.json
  sma-casadi bench --controllers cascade,nmpc --plant rig.py:make --out rig.json
  sma-casadi bench --controllers cascade,nmpc --plant-params wire_fit.toml --out mismatch.json
  sma-casadi bench --controllers nmpc,oracle --freqs 0.5 --duration 6 --out bound.json
  sma-casadi bench --controllers pid,cascade,nmpc --freqs 0.05,0.1,0.2,0.5,1 \\
      --monte-carlo 100 --spread h0=10%,mu_plus=2,sigma_plus=20% --seed 1 --out mc.json
  sma-casadi bench ... --jobs 2 --checkpoint run.jsonl      # interrupted? add --resume
  sma-casadi bench ... --scheduler tcp://10.0.0.5:8786      # or SMA_CASADI_SCHEDULER
"""

#: Options that mean nothing without another (checked before :func:`run`).
NEEDS = (("--spread", "--monte-carlo"), ("--seed", "--monte-carlo"))


def configure(parser):
    """Add the options of ``bench``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    """
    from ..bench import CONTROLLERS

    parser.add_argument("--controllers", action="append", metavar="NAMES",
                        help="comma-separated, repeatable (default pid,cascade), from: "
                        f"{', '.join(CONTROLLERS)}")
    parser.add_argument("--freqs", action="append", metavar="HZ",
                        help="reference frequencies [Hz], comma-separated, repeatable "
                        "(default 0.005,0.01,0.02), below the Nyquist frequency of "
                        "--sample-time")
    parser.add_argument("--gains", action="append", default=[], metavar="GAINS.json",
                        help="tuned gains for pid or cascade (repeatable)")
    add_limit_options(parser)
    parser.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                        help="per run [s] (default 2 periods, ≥ 20 s)")
    parser.add_argument("--out", required=True, metavar="BENCH.json")
    parser.add_argument("--trajectories", metavar="DIR", help="write <controller>_<freq>.csv")
    parser.add_argument("--plot-dir", metavar="DIR", help="write tracking and RMSE figures")
    parser.add_argument("--jit", action="store_true",
                        help="compile PID/cascade simulations with the C compiler")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    plant = parser.add_argument_group("plant (default: the controllers' model)")
    plant.add_argument("--plant", metavar="FILE.py:FACTORY",
                       help="a plant plug-in make(sample_time), or package.module:FACTORY "
                       "(docs/plants.md); trajectories hold what it reported")
    plant.add_argument("--plant-params", metavar="FILE",
                       help="the project's model as the plant, with these parameters "
                       "(names missing there: the controllers' --preset/--params)")
    mc = parser.add_argument_group("Monte-Carlo robustness")
    mc.add_argument("--monte-carlo", type=integer(1), metavar="N",
                    help="run every controller on N plants drawn around the plant")
    mc.add_argument("--spread", metavar="NAME=X%|NAME=X,...",
                    help="half-widths of the draw (X%% relative, X absolute)")
    mc.add_argument("--seed", type=integer(0), help="sampling seed (default 0)")
    sweep = parser.add_argument_group("execution")
    sweep.add_argument("--jobs", type=integer(1), metavar="N",
                       help=f"local worker processes (default: the cores, {os.cpu_count()})")
    sweep.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="a Dask scheduler (default: $SMA_CASADI_SCHEDULER); "
                       "pip install sma-casadi[distributed]")
    sweep.add_argument("--checkpoint", metavar="FILE.jsonl",
                       help="JSON-lines record of finished runs (default OUT.jsonl, "
                       "deleted after success); survives a crash")
    sweep.add_argument("--resume", action="store_true",
                       help="skip the runs already in the checkpoint")


def _warn_short_duration(duration, freqs) -> None:
    """The score is the last period: a run shorter than one is scored whole (say so)."""
    short = [f for f in freqs if duration is not None and duration < 1.0 / f]
    if short:
        print(f"warning: --duration {duration:g} s is shorter than one period at "
              f"{', '.join(f'{f:g}' for f in short)} Hz: those rows score the whole run, "
              "the start transient included", file=sys.stderr)


def _check_runs(args, controllers, freqs, plants: int = 1) -> None:
    from ..reference import Sine, nyquist_frequency

    nyquist = nyquist_frequency(args.sample_time)
    for f in freqs:
        if not f < nyquist:
            raise InputError(f"--freqs {f:g} Hz: at or above the Nyquist frequency "
                             f"{nyquist:g} Hz of --sample-time {args.sample_time:g} s "
                             "(lower the frequency or the sample time)")
    total = 0.0
    for f in freqs:
        duration = args.duration if args.duration is not None else Sine(f).default_duration()
        samples = duration / args.sample_time
        if samples < 2:
            raise InputError(f"--duration {duration:g} s: shorter than two samples of "
                             f"--sample-time {args.sample_time:g} s")
        what = (f"--duration {duration:g} s" if args.duration is not None
                else f"--freqs {f:g} Hz (2 periods, {duration:g} s)")
        check_work(samples, f"{what} at --sample-time {args.sample_time:g} s",
                   "raise the frequency, lower --duration or raise --sample-time")
        total += samples * len(controllers)
    if plants == 1:
        check_work(total, f"{len(controllers)} controller(s) × {len(freqs)} frequencies",
                   "run fewer controllers or frequencies")


def _gains(args, controllers) -> dict:
    from ..controllers import load_gains

    gains = {}
    for path in args.gains:
        kind, value = load_gains(path)
        users = [c for c in controllers if c == kind or c.removesuffix("_selfsensing") == kind]
        if not users:
            raise InputError(f"--gains {path}: gains for {kind!r}, but no controller in "
                             f"--controllers {','.join(controllers)} uses them")
        if kind in gains:
            raise InputError(f"--gains {path}: a second gains file for {kind!r}")
        gains[kind] = value
    return gains


def _check_combinations(args) -> None:
    for option, value in (("--plant", args.plant), ("--plant-params", args.plant_params)):
        if value is not None and not value.strip():
            raise InputError(f"{option}: empty (an unset variable?); "
                             + ("expected FILE.py:FACTORY or package.module:FACTORY"
                                if option == "--plant" else "expected a parameter file"))
    if args.plant and args.plant_params:
        raise InputError("--plant and --plant-params: give one plant")
    if args.monte_carlo is not None:
        if args.plant:
            raise InputError("--monte-carlo draws the project's model: not with --plant")
        if not args.spread:
            raise InputError("--monte-carlo: give --spread NAME=X%|NAME=X,... "
                             "(e.g. h0=10%,mu_plus=2)")
        if args.trajectories:
            raise InputError("--trajectories: not with --monte-carlo (one file per plant "
                             "and run); use --plot-dir for the summary figure")


def _plant(args, params, controllers):
    """``(plant_params, plant_factory, label)`` of --plant / --plant-params."""
    from ..parameters import load_parameters
    from ..plants import load_plant
    from ..stepsize import check_voltage

    if args.plant:
        required = ["position_mm", "temperature_C"]
        if any(c.endswith("_selfsensing") for c in controllers):
            required = ["position_mm", "current_A"]
        return params, load_plant(args.plant, required), {"plugin": args.plant}
    if args.plant_params:
        plant = load_parameters(args.plant_params, base=params)
        try:
            plant = plant.validate()
        except InputError as err:
            raise InputError(f"--plant-params {args.plant_params}: {err}") from None
        check_voltage(plant, args.vmax, "--vmax")
        return plant, None, {"parameters_file": args.plant_params,
                             "parameters": plant.to_dict()}
    return params, None, None


def _checkpoint(args) -> tuple[Path, bool]:
    """The checkpoint's path and whether the user named it (kept after success)."""
    if args.checkpoint:
        path = Path(args.checkpoint)
        if path.resolve() == Path(args.out).resolve():
            raise InputError(f"--checkpoint {path}: the same file as --out")
        return path, True
    return Path(f"{args.out}.jsonl"), False


def _monte_carlo_outputs(outputs, args, plot_dir):
    """Where the Monte-Carlo table and figure go: --plot-dir, else next to --out."""
    if plot_dir is not None:
        return plot_dir / "montecarlo.md", None
    out = Path(args.out)
    stem = out.name[:-len(out.suffix)] if out.suffix else out.name
    return (outputs.file(out.with_name(f"{stem}_montecarlo.md"), "--out"),
            outputs.file(out.with_name(f"{stem}_montecarlo.png"), "--out"))


def _stop_workers(executor) -> None:
    """On an error or a signal, end this command's pool now instead of waiting for the
    tasks in flight (their runs are lost; the checkpoint keeps the finished ones)."""
    import concurrent.futures
    import multiprocessing

    executor = signals.unguarded(executor)
    if isinstance(executor, concurrent.futures.ProcessPoolExecutor):
        executor.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():
            child.terminate()


def run(args) -> int:
    """Run ``bench``.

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
        For bad input, e.g. an unknown controller in ``--controllers`` (the command
        exits 2).
    """
    from ..bench import CONTROLLERS, BenchSettings, run_benchmark, run_monte_carlo
    from ..montecarlo import parse_spread
    from ..parallel import make_executor

    params = parameters_from_args(args)
    controllers = parse_list(",".join(args.controllers or ["pid,cascade"]), str, "--controllers")
    for name in controllers:
        if name not in CONTROLLERS:
            raise InputError(f"--controllers: unknown controller {name!r}; "
                             f"available: {', '.join(CONTROLLERS)}")
    freqs = parse_list(",".join(args.freqs or ["0.005,0.01,0.02"]),
                       number(0, lo_open=True, unit="Hz"), "--freqs")
    for option, values, unit in (("--controllers", controllers, ""), ("--freqs", freqs, " Hz")):
        twice = sorted({value for value in values if values.count(value) > 1})
        if twice:
            raise InputError(f"{option}: {', '.join(f'{v:g}' if unit else v for v in twice)}"
                             f"{unit} given twice (each runs once)")
    limits = limits_from_args(args, params)
    _check_combinations(args)
    spreads = parse_spread(args.spread) if args.monte_carlo is not None else None
    seed = 0 if args.seed is None else args.seed
    _check_runs(args, controllers, freqs, args.monte_carlo or 1)
    checkpoint, named = _checkpoint(args)
    from ..plants import plant_source_file

    inputs = {"--gains": args.gains, "--params": args.params,
              "--plant-params": args.plant_params, "--plant": plant_source_file(args.plant)}
    with Outputs(inputs) as outputs:
        outputs.check_not_input(checkpoint, "--checkpoint")
        gains = _gains(args, controllers)
        plant_params, plant, label = _plant(args, params, controllers)
        if spreads is not None:
            from ..montecarlo import draw_plants

            draw_plants(plant_params, spreads, args.monte_carlo, seed)  # checks the draw
        out = outputs.file(args.out, "--out")
        trajectories = (outputs.directory(args.trajectories, "--trajectories")
                        if args.trajectories else None)
        plot_dir = outputs.directory(args.plot_dir, "--plot-dir") if args.plot_dir else None
        mc_files = _monte_carlo_outputs(outputs, args, plot_dir) if spreads else None
        settings = BenchSettings(controllers=tuple(controllers), freqs=tuple(freqs),
                                 sample_time=limits.sample_time, vmax=limits.vmax,
                                 tmax=limits.tmax, duration=args.duration, jit=args.jit)
        executor = make_executor(args.jobs, args.scheduler)
        _warn_short_duration(args.duration, freqs)
        fresh = not (args.resume and checkpoint.exists())
        if not args.quiet:
            what = (f" × {args.monte_carlo} plants" if spreads else "")
            print(f"bench: {len(controllers)} controller(s) × {len(freqs)} frequencies{what}",
                  flush=True)
        options = dict(executor=executor, checkpoint=checkpoint, resume=args.resume,
                       show_progress=not args.quiet, progress=None,
                       workers=args.jobs or os.cpu_count() or 1)
        try:
            with executor:
                try:
                    if spreads is not None:
                        result = run_monte_carlo(settings, plant_params, spreads,
                                                 args.monte_carlo, seed,
                                                 model_params=params, gains=gains, **options)
                        result.plant = label
                    else:
                        result = run_benchmark(settings, plant_params, params, gains,
                                               plant=plant,
                                               keep_runs=bool(trajectories or plot_dir),
                                               plant_label=label, **options)
                    if args.params:
                        result.model = {"parameters_file": args.params, **result.model}
                except BaseException:
                    _stop_workers(executor)
                    raise
        except InputError:
            if fresh and not named:  # a bad plant: nothing of this run is worth keeping
                checkpoint.unlink(missing_ok=True)
            raise
        if trajectories is not None:
            result.write_trajectories(trajectories)
        if plot_dir is not None or mc_files is not None:
            if mc_files is not None and mc_files[1] is not None:
                from ..montecarlo import plot_summary

                plot_summary([r.to_dict() for r in result.rows], settings.tmax, mc_files[1])
            if plot_dir is not None:
                result.plot(plot_dir)
        if mc_files is not None:
            mc_files[0].write_text(f"# Monte-Carlo bench: {args.monte_carlo} plants, "
                                   f"--spread {args.spread}, --seed {seed}\n\n"
                                   f"{result.table()}\n", encoding="utf-8")
        result.write(out)
        outputs.commit()
    if not named:
        checkpoint.unlink(missing_ok=True)
    print(result.table())
    print(f"-> {args.out}")
    sys.stdout.flush()
    return 0

"""Reproducible controller benchmark: sinusoid tracking over a frequency sweep.

:func:`run_benchmark` runs every controller at every frequency on every plant
— the project's model (``plant_params``), a plug-in (``plant``, see
:mod:`sma_casadi.plants`) or many drawn plants (:func:`run_monte_carlo`) — as
small deterministic tasks (:mod:`sma_casadi.bench_tasks`) on the executor seam
of :mod:`sma_casadi.parallel`: serially, on local processes or on a Dask
cluster, with a JSON-lines checkpoint to resume from. The result is built from
the tasks' records only, so serial, parallel and resumed runs give the same
rows. The oracle (:data:`~sma_casadi.bench_tasks.ORACLES`) runs after the
others, started from the best of their runs at the same frequency and plant.

Controllers are named; :data:`CONTROLLERS` maps each name to the factory that
builds it, imported only when used, so optional packages (``mpc``) plug in
without the core depending on them. A factory is called as
``factory(name, model_params, limits, gains)`` and returns a
:class:`~sma_casadi.protocols.SteppedController` for
:func:`~sma_casadi.closedloop.run_closed_loop`.
"""

from __future__ import annotations

import math
import os
import platform
import sys
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from .bench_tasks import (
    CONTROLLERS,
    ORACLES,
    BenchPlant,
    BenchRow,
    BenchTask,
    make_controller,
    pid_factory,
    run_bench_task,
    run_from_record,
    step_time_stats,
    task_key,
    task_seed,
)
from .data import finite_document, write_json
from .errors import InputError
from .frames import bench_rows_frame
from .parallel import SerialExecutor, TaskError, run_tasks
from .parameters import Parameters
from .stepsize import check_voltage

__all__ = ["BenchSettings", "BenchRow", "BenchResult", "run_benchmark", "run_monte_carlo",
           "CONTROLLERS", "ORACLES", "make_controller", "pid_factory", "trajectory_filename",
           "machine_info", "step_time_stats", "BenchPlant", "executor_workers",
           "TIMING_NOTE"]

#: Said under every bench table: step times compare only between tasks alone on a core.
TIMING_NOTE = ("step times measured with {workers} worker(s) on {cores} core(s); they compare "
               "only when each task ran alone on its core (--jobs 1, or --jobs ≤ the idle cores)")


@dataclass(frozen=True)
class BenchSettings:
    """What the benchmark runs.

    Parameters
    ----------
    controllers : tuple of str
    freqs : tuple of float
        Reference frequencies [Hz]; reference 4 + 3 sin(2π f t) mm.
    sample_time : float
        [s]
    vmax, tmax : float
        Supply [V] and temperature limit [°C].
    duration : float or None
        Per run [s]; None: two periods, at least 20 s.
    noise : dict
        Measurement noise std by channel (see :class:`ClosedLoopSettings`).
    timing_samples : int
        Controller calls timed per run for controllers simulated as one graph.
    jit : bool
        Compile the closed-loop graph of PID/cascade runs with the C compiler
        (once per controller kind; faster simulation, same numbers).
    """

    controllers: tuple = ("pid", "cascade")
    freqs: tuple = (0.005, 0.01, 0.02)
    sample_time: float = 0.01
    vmax: float = 10.0
    tmax: float = 90.0
    duration: float | None = None
    noise: dict = field(default_factory=dict)
    timing_samples: int = 2000
    jit: bool = False

    def task_fields(self) -> tuple:
        """The settings that define each run: all but ``controllers`` and ``freqs``.

        Those two only list the tasks; the task keys
        (:func:`~sma_casadi.bench_tasks.task_key`) hash what this returns with the
        controller, frequency, plant, model and gains of each task, so a sweep that
        grows (another controller, another frequency) keeps the keys of the tasks it
        had and ``resume`` reruns only the new ones.

        Returns
        -------
        tuple of (str, object)
            ``(name, value)`` per field, in field order; ``noise`` as sorted items.
        """
        return tuple((f.name, _frozen(getattr(self, f.name))) for f in fields(self)
                     if f.name not in _LISTS_OF_TASKS)


#: BenchSettings fields that list the tasks rather than define a run.
_LISTS_OF_TASKS = ("controllers", "freqs")


def _frozen(value):
    return tuple(sorted(value.items())) if isinstance(value, dict) else value


@dataclass
class BenchResult:
    """Rows and the runs behind them.

    Attributes
    ----------
    settings : BenchSettings
    rows : list of BenchRow
    runs : dict of (str, float) to ClosedLoopResult
        Empty when the runs were not kept (``keep_runs=False``, Monte-Carlo).
    workers : int
        Worker processes that ran the tasks (BENCH.json ``settings.workers``): step
        times compare only between runs that had a core each.
    plant : dict or None
        What the plant was when it is not the controllers' model
        (``{"plugin": spec}`` or ``{"parameters": {...}}``); BENCH.json ``settings.plant``.
    monte_carlo : dict or None
        BENCH.json's ``monte_carlo`` section (:func:`run_monte_carlo`).
    model : dict or None
        The controllers' model, ``{"parameters": {...}}`` (and ``"parameters_file"``
        when it came from one); BENCH.json ``settings.model``.
    gains : dict or None
        The gains given per controller kind (``{"cascade": {...}}``; a controller
        without an entry used the SIMC rule on the model); BENCH.json ``settings.gains``.
    """

    settings: BenchSettings
    rows: list
    runs: dict
    workers: int = 1
    plant: dict | None = None
    monte_carlo: dict | None = None
    model: dict | None = None
    gains: dict | None = None

    to_dataframe = bench_rows_frame

    def to_json(self) -> dict:
        """BENCH.json content (design contract; ``workers``, ``plant`` and
        ``monte_carlo`` added to it).

        Returns
        -------
        dict
            ``{"settings", "machine", "rows"}`` and ``"monte_carlo"`` when there is one
            (docs/contracts.md, "BENCH.json").
        """
        settings = asdict(self.settings)
        settings["controllers"] = list(settings["controllers"])
        settings["freqs"] = list(settings["freqs"])
        settings["workers"] = int(self.workers)
        if self.plant is not None:
            settings["plant"] = self.plant
        if self.model is not None:
            settings["model"] = self.model
        if self.gains is not None:
            settings["gains"] = self.gains
        record = {"settings": settings, "machine": machine_info(),
                  "rows": [r.to_dict() for r in self.rows]}
        if self.monte_carlo is not None:
            record["monte_carlo"] = self.monte_carlo
        return record

    def write(self, path) -> Path:
        """Write BENCH.json atomically.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
            The file written.
        """
        return write_json(path, self.to_json())

    def table(self) -> str:
        """A Markdown table of the rows (of the Monte-Carlo summary when there is one).

        Oracle rows whose Ipopt did not improve on their initial guess (or that
        are no bound) have their ``note`` after the table; the last line says
        how many workers measured the step times.

        Returns
        -------
        str
            The table, the notes and the timing line, joined by newlines.
        """
        if self.monte_carlo is not None:
            from .montecarlo import markdown_table

            lines = [markdown_table(self.monte_carlo["summary"])]
        else:
            lines = ["| controller | f [Hz] | RMSE [mm] | max err [mm] | max T [°C] |"
                     " energy [J] | step median [ms] | p99 [ms] |",
                     "|---|---|---|---|---|---|---|---|"]
            for r in self.rows:
                lines.append(f"| {r.controller} | {r.freq_hz:g} | {r.rmse_mm:.3f} | "
                             f"{r.max_abs_error_mm:.3f} | {r.max_temperature_C:.1f} | "
                             f"{_number(r.energy_J, '.2f')} | "
                             f"{_number(r.solve_time_ms['median'], '.3f')} | "
                             f"{_number(r.solve_time_ms['p99'], '.3f')} |")
            notes = [f"{r.controller} at {r.freq_hz:g} Hz: {r.extra['note']}" for r in self.rows
                     if r.extra.get("note")]
            lines += [""] + notes if notes else []
        lines += ["", TIMING_NOTE.format(workers=self.workers, cores=os.cpu_count() or 1)]
        return "\n".join(lines)

    def write_trajectories(self, directory) -> list:
        """Write ``DIR/<controller>_<freq>.csv`` for every run
        (``<controller>_<freq>_<plant>.csv`` when there are several plants).

        Parameters
        ----------
        directory : str or Path

        Returns
        -------
        list of Path
            The files written, one per run.
        """
        paths = []
        for key, run in self.runs.items():
            name = trajectory_filename(*key[:2])
            if len(key) == 3:
                name = f"{name[:-4]}_{key[2]}.csv"
            paths.append(run.to_csv(Path(directory) / name))
        return paths

    def plot(self, directory) -> list:
        """Per-frequency tracking figures and RMSE against frequency, as PNGs.

        Parameters
        ----------
        directory : str or Path
            Receives ``tracking_<freq>.png`` and ``rmse_vs_frequency.png``; a
            result with several plants draws ``montecarlo.png`` instead
            (:func:`sma_casadi.montecarlo.plot_summary`).

        Returns
        -------
        list of Path
            The figures written.
        """
        from .graphics import limit_line, new_figure, save_figure, series_styles

        directory = Path(directory)
        if self.monte_carlo is not None or any("plant" in r.extra for r in self.rows):
            from .montecarlo import plot_summary

            path = directory / "montecarlo.png"
            plot_summary([r.to_dict() for r in self.rows], self.settings.tmax, path)
            return [path]
        paths = []
        for freq in self.settings.freqs:
            runs = [self.runs[(c, freq)] for c in self.settings.controllers]
            path = directory / f"tracking_{freq}.png"
            runs[0].plot(path, others=runs[1:], title=f"sinusoid tracking at {freq:g} Hz",
                         tmax=self.settings.tmax)
            paths.append(path)
        styles = series_styles(self.settings.controllers)
        fig, axes = new_figure(1, 2, for_file=True, figsize=(10, 3.8))
        for c in self.settings.controllers:
            rows = [r for r in self.rows if r.controller == c]
            axes[0].loglog([r.freq_hz for r in rows], [r.rmse_mm for r in rows], "o-", label=c,
                           **styles[c])
            axes[1].semilogx([r.freq_hz for r in rows], [r.max_temperature_C for r in rows],
                             "o-", label=c, **styles[c])
        limit_line(axes[1], self.settings.tmax)
        axes[0].set(xlabel="frequency [Hz]", ylabel="RMSE, last period [mm]")
        axes[1].set(xlabel="frequency [Hz]", ylabel="max temperature [°C]")
        for ax in axes:
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(save_figure(fig, directory / "rmse_vs_frequency.png"))
        return paths


def trajectory_filename(controller: str, freq_hz: float) -> str:
    """``<controller>_<freq>.csv`` with the frequency as ``str(float)`` writes it.

    Parameters
    ----------
    controller : str
    freq_hz : float

    Returns
    -------
    str
        The file name (no directory).
    """
    return f"{controller}_{float(freq_hz)}.csv"


def machine_info() -> dict:
    """CPU model, Python and CasADi versions.

    Returns
    -------
    dict
        ``{"cpu", "python", "casadi"}`` (the CPU from ``/proc/cpuinfo`` when readable,
        else :func:`platform.processor` or :func:`platform.machine`).
    """
    import casadi

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "python": sys.version.split()[0], "casadi": casadi.__version__}




def _number(value, spec: str) -> str:
    return "—" if value is None or not math.isfinite(value) else format(value, spec)


def executor_workers(executor, jobs: int | None = None) -> int:
    """How many tasks an executor runs at once.

    Parameters
    ----------
    executor : concurrent.futures.Executor or None
        None or :class:`~sma_casadi.parallel.SerialExecutor`: 1; the Dask executor
        of :func:`~sma_casadi.parallel.make_executor`: its cluster's worker threads.
    jobs : int, optional
        The process count a local pool was made with (``--jobs``).

    Returns
    -------
    int
        0 when it cannot be told.
    """
    if executor is None or isinstance(executor, SerialExecutor):
        return 1
    client = getattr(executor, "client", None)  # the Dask executor of make_executor
    if client is not None:
        try:
            return max(1, sum(client.nthreads().values()))
        except Exception:  # a cluster that cannot say: count it as unknown
            return 0
    return int(jobs or 0)


def _gains_for(name: str, gains: dict | None):
    """Gains given for ``name``, else for the loop it wraps (``cascade`` for
    ``cascade_selfsensing``)."""
    gains = gains or {}
    return gains.get(name, gains.get(name.removesuffix("_selfsensing")))


def _tasks(settings, plants, model_params, gains, keep_runs, kinds, options, guesses=None):
    """The tasks of one stage: the others (guesses None) or the oracles (with guesses)."""
    oracle_stage = guesses is not None
    need_voltage = any(kinds.get(c, c) in ORACLES for c in settings.controllers)
    run_settings = settings.task_fields()
    tasks = []
    for name in settings.controllers:
        kind = kinds.get(name, name)
        if (kind in ORACLES) != oracle_stage:
            continue
        extra = tuple(sorted((options or {}).get(name, {}).items()))
        for plant in plants:
            for freq in settings.freqs:
                controller_gains = _gains_for(name, gains)
                # Only what defines this run: not the other controllers or frequencies
                # of the sweep, so a grown sweep keeps its finished tasks. What the
                # record must hold (the run's signals, its voltage) is no part of the
                # key: _serves checks it when a record is reused.
                defines = (run_settings, model_params, controller_gains, kind, extra)
                guess = guesses.get((plant.name, float(freq))) if oracle_stage else None
                if oracle_stage:
                    # An oracle starts from the best other run: a better one (a
                    # controller added to the sweep) is another oracle task.
                    defines += (("guess", None if guess is None
                                 else (guess[1], tuple(guess[2]))),)
                key = task_key(name, freq, plant, defines)
                tasks.append(BenchTask(
                    key=key, controller=name, freq_hz=float(freq), plant=plant,
                    model_params=model_params, gains=controller_gains, settings=settings,
                    seed=task_seed(key), keep_run=keep_runs,
                    keep_voltage=need_voltage and not oracle_stage,
                    guess_voltage=None if guess is None else tuple(guess[2]),
                    guess_controller=None if guess is None else guess[1],
                    kind=None if kind == name else kind, options=extra))
    return tasks


def _best_runs(tasks, results) -> dict:
    """``{(plant, freq): (rmse, controller, voltage)}``: the lowest-RMSE run of each."""
    best = {}
    for task, result in zip(tasks, results, strict=True):
        rmse = result["row"]["rmse_mm"]
        where = (task.plant.name, task.freq_hz)
        if rmse is None or not math.isfinite(rmse):
            continue
        if where not in best or rmse < best[where][0]:
            voltage = result["run"]["voltage"] if "run" in result else result["voltage"]
            best[where] = (rmse, task.controller, voltage)
    return best


def _serves(task: BenchTask, result) -> bool:
    """Whether a checkpointed record holds what ``task`` must return (its run's signals
    for trajectories and figures, its voltage for an oracle's guess)."""
    if not isinstance(result, dict) or "row" not in result:
        return False
    if task.keep_run:
        return "run" in result
    if task.keep_voltage:
        return "run" in result or "voltage" in result
    return True


def _run_stage(tasks, executor, checkpoint, resume, show_progress):
    try:
        return run_tasks(tasks, run_bench_task, executor, checkpoint=checkpoint, resume=resume,
                         progress=show_progress, desc="bench", reuse=_serves)
    except TaskError as err:
        first = err.failures[0]
        if isinstance(first.exception, InputError):
            raise first.exception from None
        raise


def run_benchmark(settings: BenchSettings, plant_params: Parameters,
                  model_params: Parameters | None = None, gains: dict | None = None,
                  progress=print, *, plant=None, plants=None, executor=None,
                  checkpoint=None, resume: bool = False, keep_runs: bool = True,
                  show_progress: bool = False, plant_label: dict | None = None,
                  workers: int | None = None, kinds: dict | None = None,
                  options: dict | None = None) -> BenchResult:
    """Run every controller at every frequency on every plant.

    Parameters
    ----------
    settings : BenchSettings
    plant_params : Parameters
        The true plant: the project's model with these parameters (the oracle
        knows them). With ``plant`` or ``plants`` it is only the default of
        ``model_params``.
    model_params : Parameters, optional
        What the controllers are designed on (default: ``plant_params``; differ
        for a mismatch study).
    gains : dict of str to gains, optional
        Gains per controller name (e.g. from ``--gains GAINS.json``).
    progress : callable or None
        Called with one line per run, in row order, once all ran.
    plant : callable, optional
        A plant factory ``make(sample_time)`` (a plug-in, :func:`sma_casadi.plants.load_plant`,
        or :func:`sma_casadi.plants.compose` of wrappers) run instead of the model
        through :class:`~sma_casadi.plants.CheckedPlant`; the runs hold what it
        reported. It must pickle for a process pool.
    plants : sequence of BenchPlant or Parameters, optional
        Several plants (Monte-Carlo, scenarios); Parameters become
        ``BenchPlant(str(k), params, index=k)``. With several plants each row gets
        ``plant``: the plant's index, else its name.
    executor : concurrent.futures.Executor, optional
        :func:`sma_casadi.parallel.make_executor`'s; default serial, in this process.
    checkpoint : str or Path, optional
        JSON-lines file each finished task is appended to (it survives a crash).
    resume : bool
        Keep the tasks already in ``checkpoint`` (same key: same controller,
        frequency, plant, settings of the run, model and gains — whatever the other
        controllers and frequencies of the sweep; an oracle also the same initial
        guess) and run only the others. A record without what this run needs (the
        run's signals with ``keep_runs``, the voltage when an oracle is benchmarked)
        is run again.
    keep_runs : bool
        Keep every run's signals in :attr:`BenchResult.runs` (for trajectories and
        figures; they go through the checkpoint too).
    show_progress : bool
        A progress bar or per-task lines on stderr (:func:`sma_casadi.parallel.run_tasks`).
    plant_label : dict, optional
        What to record as BENCH.json ``settings.plant``.
    workers : int, optional
        Worker processes of ``executor`` (recorded; default: :func:`executor_workers`).
    kinds : dict of str to str, optional
        Controller labels of ``settings.controllers`` that are not registry names,
        mapped to theirs (``{"cascade_tuned": "cascade", "oracle_window": "oracle"}``);
        ``gains`` are looked up by label.
    options : dict of str to dict, optional
        Extra keyword arguments of a label's factory (``{"oracle_window":
        {"lead_weight": 0.0}}``).

    Returns
    -------
    BenchResult
        Rows in the order controllers × plants × frequencies, built from the
        tasks' records only (identical whatever the executor, resumed or not).

    Raises
    ------
    InputError
        A plant's voltage check; a plug-in plant that misbehaved (one line).
    """
    model_params = model_params or plant_params
    if plants is not None:
        plants = [p if isinstance(p, BenchPlant) else BenchPlant(str(k), p, index=k)
                  for k, p in enumerate(plants)]
    elif plant is not None:
        name = getattr(plant, "spec", None) or getattr(plant, "__name__", None) or "plant"
        plants = [BenchPlant(str(name), None, plant)]
    else:
        plants = [BenchPlant("nominal", plant_params)]
    if len({p.name for p in plants}) != len(plants):
        raise InputError("run_benchmark: two plants have the same name")
    for p in plants:
        if p.params is not None and p.factory is None:
            check_voltage(p.params, settings.vmax, "vmax")
    settings = replace(settings, freqs=tuple(float(f) for f in settings.freqs))
    executor = executor or SerialExecutor()
    kinds = kinds or {}
    first = _tasks(settings, plants, model_params, gains, keep_runs, kinds, options)
    results = _run_stage(first, executor, checkpoint, resume, show_progress)
    tasks = list(first)
    if any(kinds.get(c, c) in ORACLES for c in settings.controllers):
        second = _tasks(settings, plants, model_params, gains, keep_runs, kinds, options,
                        guesses=_best_runs(first, results))
        # The oracles' records are appended to the same checkpoint: resume keeps stage 1.
        results += _run_stage(second, executor, checkpoint, True, show_progress)
        tasks += second
    order = {(c, p.name, f): i for i, (c, p, f) in enumerate(
        (c, p, f) for c in settings.controllers for p in plants for f in settings.freqs)}
    done = sorted(zip(tasks, results, strict=True),
                  key=lambda tr: order[(tr[0].controller, tr[0].plant.name, tr[0].freq_hz)])
    rows, runs = [], {}
    for task, result in done:
        # Non-finite numbers (a plug-in that reports no current: no energy) become null.
        row = BenchRow.from_dict(finite_document(result["row"]))
        if len(plants) > 1:
            row.extra.setdefault("plant", task.plant.name)
        rows.append(row)
        if keep_runs and "run" in result:
            key = (task.controller, task.freq_hz)
            runs[key if len(plants) == 1 else (*key, task.plant.name)] = run_from_record(
                result["run"])
        if progress:
            t = row.solve_time_ms
            where = f" plant {task.plant.name:>4s}" if len(plants) > 1 else ""
            progress(f"  {row.controller:>20s} {row.freq_hz:>7g} Hz{where}  RMSE "
                     f"{row.rmse_mm:7.3f} mm  max T {row.max_temperature_C:6.1f} °C  "
                     f"step {_number(t['median'], '.3f')} ms")
    return BenchResult(settings=settings, rows=rows, runs=runs,
                       workers=executor_workers(executor, workers), plant=plant_label,
                       model={"parameters": model_params.to_dict()},
                       gains=gains_record(gains))


def gains_record(gains: dict | None) -> dict:
    """BENCH.json's ``settings.gains``: the gains given, per controller kind, as numbers.

    Parameters
    ----------
    gains : dict or None
        ``{kind: PIDGains or CascadeGains}`` as :func:`run_benchmark` takes them.

    Returns
    -------
    dict
        ``{kind: gains}`` in GAINS.json's ``gains`` form; empty when none were given
        (every controller used the SIMC rule on the model).
    """
    return {kind: value.to_dict() for kind, value in (gains or {}).items()}


def run_monte_carlo(settings: BenchSettings, params: Parameters, spreads, n: int,
                    seed: int = 0, model_params: Parameters | None = None,
                    gains: dict | None = None, **options) -> BenchResult:
    """Every controller on ``n`` plants drawn around ``params`` (Latin hypercube).

    Parameters
    ----------
    settings : BenchSettings
    params : Parameters
        The centre of the draw (the nominal plant).
    spreads : list of Spread or str
        :func:`sma_casadi.montecarlo.parse_spread`'s, or its text
        (``h0=10%,mu_plus=2``).
    n : int
        Plants.
    seed : int
        Sampling seed (:func:`sma_casadi.montecarlo.draw_plants`).
    model_params : Parameters, optional
        The controllers' model (default ``params``: every controller keeps the nominal model).
    gains : dict, optional
    **options
        Keyword arguments of :func:`run_benchmark` (``executor``, ``checkpoint``,
        ``resume``, ``show_progress``, ``progress``); runs are not kept.

    Returns
    -------
    BenchResult
        Rows per plant (``plant`` = its number) and ``monte_carlo``: ``plants``,
        ``seed``, ``spreads`` (name, half-width, relative), ``drawn`` (each plant's
        spread parameters), ``tmax`` and ``summary``
        (:func:`sma_casadi.montecarlo.summarize_rows`: RMSE and peak-temperature
        percentiles 5/50/95, overheated fraction per controller and frequency).
    """
    from .montecarlo import draw_plants, parse_spread, summarize_rows

    if isinstance(spreads, str):
        spreads = parse_spread(spreads)
    drawn = draw_plants(params, spreads, n, seed)
    options.pop("keep_runs", None)
    result = run_benchmark(settings, params, model_params or params, gains, plants=drawn,
                           keep_runs=False, **options)
    rows = [r.to_dict() for r in result.rows]
    result.monte_carlo = {
        "plants": int(n), "seed": int(seed),
        "spreads": [{"name": s.name, "half_width": s.half_width, "relative": s.relative}
                    for s in spreads],
        "drawn": [{s.name: getattr(p, s.name) for s in spreads} for p in drawn],
        "tmax": settings.tmax, "summary": summarize_rows(rows, settings.tmax)}
    return result

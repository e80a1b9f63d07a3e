"""The bench's work units: one controller at one frequency on one plant, on any executor.

:func:`sma_casadi.bench.run_benchmark` cuts a benchmark into :class:`BenchTask`
records — small, picklable and deterministic (a seed per task) — and runs
:func:`run_bench_task` on each through :func:`sma_casadi.parallel.run_tasks`,
serially, on local processes or on a Dask cluster. A task carries only the
settings that define its run; the CasADi functions it needs (the closed-loop
graph, the NMPC's solver) are built once per worker process by the modules
that own them (``functools.lru_cache`` caches in :mod:`sma_casadi.closedloop`
and :mod:`mpc.nmpc`), never shipped.

Controllers are named; :data:`CONTROLLERS` maps each name to the factory that
builds it, imported only when used, so optional packages (``mpc``) plug in
without the core depending on them. A factory is called as
``factory(name, model_params, limits, gains)`` and returns a
:class:`~sma_casadi.protocols.SteppedController`. The controllers of
:data:`ORACLES` solve the whole run offline; they run after the others and
their factory also gets ``guess_voltage=`` (the best run's voltage at that
frequency on that plant) and ``reference=``.
"""

from __future__ import annotations

import hashlib
import importlib
import math
import time as _time
import zlib
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .closedloop import ClosedLoopResult, ClosedLoopSettings, run_closed_loop
from .controllers import ControllerLimits, SymbolicController, make_pid_controller
from .errors import InputError
from .model import ModelSettings
from .parameters import Parameters
from .plants import run_with_plant
from .reference import Sine
from .stepsize import step_count, substeps_for

__all__ = ["CONTROLLERS", "ORACLES", "pid_factory", "make_controller", "step_time_stats",
           "BenchRow", "BenchPlant", "BenchTask", "run_bench_task", "run_to_record",
           "run_from_record"]

#: controller name -> "module:factory"
CONTROLLERS = {
    "pid": "sma_casadi.bench:pid_factory",
    "cascade": "sma_casadi.bench:pid_factory",
    "nmpc": "mpc.nmpc:bench_factory",
    "nmpc_of": "mpc.nmpc:bench_factory",
    "nmpc_branch": "mpc.nmpc:bench_factory",
    "nmpc_of_branch": "mpc.nmpc:bench_factory",
    "oracle": "mpc.oracle:bench_factory",
    "cascade_selfsensing": "sma_casadi.estimation.selfsensing:bench_factory",
    "nmpc_selfsensing": "mpc.selfsensing:bench_factory",
}

#: Whole-run controllers: started from the best other run at the same frequency and plant.
ORACLES = ("oracle",)


def pid_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """PID or cascade with the given gains, else the SIMC rule of :mod:`.tuning_rules`.

    Parameters
    ----------
    name : {"pid", "cascade"}
        The controller kind (:func:`~sma_casadi.controllers.make_pid_controller`).
    model_params : Parameters
        The model the default gains are computed on.
    limits : ControllerLimits
    gains : PIDGains or CascadeGains, optional
        Default :func:`~sma_casadi.tuning_rules.default_gains`.

    Returns
    -------
    SymbolicController
        The PID or cascade controller.
    """
    from .tuning_rules import default_gains

    gains = gains if gains is not None else default_gains(name, model_params, limits)
    return make_pid_controller(name, gains, limits)


def make_controller(name: str, model_params: Parameters, limits: ControllerLimits, gains=None,
                    **context):
    """Build a named controller (see :data:`CONTROLLERS`).

    Parameters
    ----------
    name : str
    model_params : Parameters
        The model the controller is designed on (may differ from the plant).
    limits : ControllerLimits
    gains : PIDGains or CascadeGains, optional
        For ``pid`` and ``cascade`` (and controllers built on them).
    **context
        Extra keyword arguments of the factory (the :data:`ORACLES`' ``guess_voltage``
        and ``reference``); none for the others.

    Returns
    -------
    object
        What the controller's factory builds (a stepped controller, see
        :mod:`sma_casadi.protocols`).

    Raises
    ------
    InputError
        If ``name`` is not in :data:`CONTROLLERS`, or its module is not installed.
    """
    if name not in CONTROLLERS:
        raise InputError(f"unknown controller {name!r}; available: {', '.join(CONTROLLERS)}")
    module, _, factory = CONTROLLERS[name].partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError:
        raise InputError(f"controller {name!r} is not available in this installation") from None
    return getattr(mod, factory)(name, model_params, limits, gains, **context)


def step_time_stats(seconds) -> dict:
    """``{"median", "p99", "max"}`` in milliseconds.

    Parameters
    ----------
    seconds : array_like
        Durations [s].

    Returns
    -------
    dict of str to float
        Median, 99th percentile and largest duration [ms]; NaN for no durations.
    """
    ms = np.asarray(seconds, dtype=float) * 1e3
    if ms.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
            "max": float(np.max(ms))}


@dataclass
class BenchRow:
    """One controller at one frequency (a BENCH.json row).

    Attributes
    ----------
    controller : str
    freq_hz : float
    rmse_mm, max_abs_error_mm : float
        Over the last full reference period (the whole run if it is shorter).
    max_temperature_C, energy_J : float
        Over the whole run.
    solve_time_ms : dict
        ``{"median", "p99", "max"}`` of the controller's compute time per step [ms].
    failures : int
        Steps where the controller fell back (e.g. failed NMPC solves).
    build_time_s : float
        Time to build the controller (gain rule, solver construction) [s].
    cold_solve_ms : float
        The first step's compute time [ms] (a cold solver), also part of ``solve_time_ms``.
    extra : dict
        Further fields written to the row as they are: ``plant`` (the Monte-Carlo
        plant number), the oracle's ``improved``, ``oracle_status``, ``note``, ...
    """

    controller: str
    freq_hz: float
    rmse_mm: float
    max_abs_error_mm: float
    max_temperature_C: float
    energy_J: float
    solve_time_ms: dict
    failures: int = 0
    build_time_s: float = 0.0
    cold_solve_ms: float = float("nan")
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The row as written to BENCH.json (``extra`` merged in).

        Returns
        -------
        dict
            The row's fields, with the items of ``extra`` at the top level.
        """
        row = asdict(self)
        row.update(row.pop("extra"))
        return row

    @classmethod
    def from_dict(cls, row: dict) -> BenchRow:
        """A row back from its BENCH.json form.

        Parameters
        ----------
        row : dict

        Returns
        -------
        BenchRow
        """
        names = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in row.items() if k in names},
                   extra={k: v for k, v in row.items() if k not in names})


@dataclass(frozen=True)
class BenchPlant:
    """A plant of the bench: the project's model with some parameters, or a plug-in.

    Parameters
    ----------
    name : str
        How rows, keys and messages name it (``nominal``, a Monte-Carlo index, a
        ``--plant`` spec, a scenario).
    params : Parameters, optional
        The project's model as the plant (run by :func:`~sma_casadi.closedloop.run_closed_loop`);
        the :data:`ORACLES` know these parameters.
    factory : callable, optional
        ``make(sample_time) -> plant`` (:mod:`sma_casadi.plants`), run by
        :func:`~sma_casadi.plants.run_with_plant`; must pickle for a process pool
        (a :class:`~sma_casadi.plants.PluginFactory`, :func:`~sma_casadi.plants.compose`).
        Given, it is the plant and ``params`` only tell the oracle what it is.
    index : int, optional
        Monte-Carlo plant number (written to the rows as ``plant``).
    """

    name: str = "nominal"
    params: Parameters | None = None
    factory: object = None
    index: int | None = None

    def fingerprint(self) -> str:
        """A text that changes when the plant does (part of the task keys).

        Returns
        -------
        str
            ``name|params|factory``: the factory's ``fingerprint`` if it has one (a
            loaded plug-in: its spec and a hash of its source file), else its ``spec``,
            else its repr (its class name when the repr holds an address).
        """
        factory = (getattr(self.factory, "fingerprint", None)
                   or getattr(self.factory, "spec", None) or repr(self.factory))
        if "0x" in factory:  # an object's default repr: its address is not stable
            factory = type(self.factory).__qualname__
        return f"{self.name}|{self.params!r}|{factory if self.factory is not None else ''}"


@dataclass(frozen=True)
class BenchTask:
    """One run of the bench, as sent to a worker.

    Parameters
    ----------
    key : str
        Stable and unique (the checkpoint's key): controller, frequency, plant and
        a digest of everything else that defines the run.
    controller : str
    freq_hz : float
    plant : BenchPlant
    model_params : Parameters
        What the controllers are designed on.
    gains : PIDGains or CascadeGains or None
    settings : BenchSettings
    seed : int
        Seed of the run's measurement noise (:class:`ClosedLoopSettings`).
    keep_run : bool
        Return the run's signals (for ``--trajectories`` and figures).
    keep_voltage : bool
        Return the run's voltage (the oracles' initial guess).
    guess_voltage : tuple of float, optional
        An oracle's initial guess.
    guess_controller : str, optional
        Whose run the guess is.
    kind : str, optional
        The registry name (:data:`CONTROLLERS`) when ``controller`` is a label of
        its own (``cascade_tuned``, ``oracle_window``); default ``controller``.
    options : tuple of (str, object)
        Extra keyword arguments of the factory (e.g. ``(("lead_weight", 0.0),)``).
    """

    key: str
    controller: str
    freq_hz: float
    plant: BenchPlant
    model_params: Parameters
    gains: object
    settings: object
    seed: int = 0
    keep_run: bool = False
    keep_voltage: bool = False
    guess_voltage: tuple | None = None
    guess_controller: str | None = None
    kind: str | None = None
    options: tuple = ()

    @property
    def registered(self) -> str:
        """The registry name of the controller (``kind`` or ``controller``)."""
        return self.kind or self.controller


def task_key(controller: str, freq_hz: float, plant: BenchPlant, digest_of) -> str:
    """``controller@freqHz[/plant] #digest``; the digest covers what else defines the run.

    Only what defines this one run goes in — the settings of the run
    (:meth:`~sma_casadi.bench.BenchSettings.task_fields`), the controllers' model,
    the gains, the plant, an oracle's initial guess — never the sweep's other
    controllers or frequencies: a grown sweep keeps the keys of its finished tasks.
    The noise seed is derived from the key (:func:`task_seed`).

    Parameters
    ----------
    controller : str
    freq_hz : float
    plant : BenchPlant
        Its :meth:`~BenchPlant.fingerprint` is hashed.
    digest_of : tuple
        What else defines the run (its ``repr`` is hashed).

    Returns
    -------
    str
    """
    digest = hashlib.sha1(repr((digest_of, plant.fingerprint())).encode()).hexdigest()[:10]
    where = "" if plant.name == "nominal" and plant.index is None else f"/{plant.name}"
    return f"{controller}@{float(freq_hz)}Hz{where} #{digest}"


def task_seed(key: str) -> int:
    """A task's noise seed from its key (stable across processes and runs).

    Parameters
    ----------
    key : str

    Returns
    -------
    int
    """
    return zlib.crc32(key.encode()) & 0x7FFFFFFF


def _plant_substeps(plant_params: Parameters, settings) -> int | None:
    """RK4 steps per sample of the plant: None (the model's ``max_step`` rule) unless vmax
    needs shorter steps (:func:`sma_casadi.stepsize.substeps_for`)."""
    max_step = ModelSettings().max_step
    needed = substeps_for(plant_params, settings.sample_time, max_step, settings.vmax)
    default = step_count(settings.sample_time, max_step)
    return None if needed <= default else needed


def _time_symbolic(controller: SymbolicController, run: ClosedLoopResult, samples: int):
    """Time the controller's step function from Python on the run's own measurements."""
    controller.reset([run.position[0], run.temperature[0]])
    times = []
    for k in range(min(samples, len(run.time))):
        start = _time.perf_counter()
        controller.step(run.time[k], [run.position[k], run.temperature[k]], [run.reference[k]])
        times.append(_time.perf_counter() - start)
    return times


_ARRAYS = ("time", "reference", "position", "temperature", "voltage", "martensite_fraction",
           "current", "inner_reference")


def run_to_record(run: ClosedLoopResult) -> dict:
    """A run as JSON-ready lists (a task's result, a checkpoint line).

    Parameters
    ----------
    run : ClosedLoopResult

    Returns
    -------
    dict
    """
    record = {name: np.asarray(getattr(run, name), dtype=float).tolist() for name in _ARRAYS}
    record["solve_times"] = (None if run.solve_times is None
                             else np.asarray(run.solve_times, dtype=float).tolist())
    record.update(controller=run.controller, metrics_window=float(run.metrics_window),
                  failures=int(run.failures))
    return record


def run_from_record(record: dict) -> ClosedLoopResult:
    """The run back from :func:`run_to_record` (floats round-trip exactly through JSON).

    Parameters
    ----------
    record : dict

    Returns
    -------
    ClosedLoopResult
    """
    arrays = {name: np.asarray([math.nan if v is None else v for v in record[name]],
                               dtype=float) for name in _ARRAYS}
    times = record.get("solve_times")
    return ClosedLoopResult(controller=record["controller"], **arrays,
                            solve_times=None if times is None else np.asarray(times, dtype=float),
                            metrics_window=record["metrics_window"],
                            failures=record["failures"])


def _limits(task: BenchTask) -> ControllerLimits:
    s = task.settings
    return ControllerLimits.for_parameters(task.model_params, sample_time=s.sample_time,
                                           vmax=s.vmax, tmax=s.tmax)


def _build(task: BenchTask, limits: ControllerLimits):
    context = dict(task.options)
    if task.registered in ORACLES:
        # The oracle knows the true plant when it is the project's model.
        known = task.plant.params if task.plant.params is not None else task.model_params
        context.update(guess_voltage=(None if task.guess_voltage is None
                                      else np.asarray(task.guess_voltage, dtype=float)),
                       reference=Sine(task.freq_hz))
        return make_controller(task.registered, known, limits, task.gains, **context)
    return make_controller(task.registered, task.model_params, limits, task.gains, **context)


def _run(task: BenchTask, controller) -> ClosedLoopResult:
    s = task.settings
    plant = task.plant
    if plant.factory is not None:
        return run_with_plant(controller, plant.factory, Sine(task.freq_hz), s.sample_time,
                              duration=s.duration, vmax=s.vmax, name=plant.name)
    loop = ClosedLoopSettings(sample_time=s.sample_time, duration=s.duration,
                              noise=dict(s.noise), seed=task.seed, jit=s.jit,
                              substeps=_plant_substeps(plant.params, s))
    return run_closed_loop(controller, plant.params, Sine(task.freq_hz), loop)


def _oracle_fields(task: BenchTask, controller) -> dict:
    solution = getattr(controller, "solution", None)
    if solution is None:
        return {}
    fields = {"oracle_status": str(solution.status), "improved": bool(solution.improved),
              "guess_controller": task.guess_controller,
              "guess_rmse_mm": float(solution.guess_rmse_mm),
              "oracle_solve_time_s": float(getattr(controller, "solve_time", math.nan))}
    if task.plant.params is None:
        fields["note"] = ("the oracle optimised the controllers' model, not the plug-in "
                          "plant: no bound")
    elif task.plant.factory is not None:
        fields["note"] = ("the oracle optimised the plant's model parameters without the "
                          "plant's wrappers (delay, expansion, ...): no bound")
    elif not solution.improved:
        fields["note"] = f"Ipopt did not improve on the {task.guess_controller or 'guess'} run"
    return fields


def run_bench_task(task: BenchTask) -> dict:
    """Run one task: build the controller, run it on the plant, measure it.

    Parameters
    ----------
    task : BenchTask

    Returns
    -------
    dict
        ``{"row": BENCH.json row}``, plus ``"run"`` (:func:`run_to_record`) when
        ``keep_run``, else ``"voltage"`` when ``keep_voltage``. Oracle rows also
        hold ``oracle_status``, ``improved`` (whether Ipopt beat its initial
        guess), ``guess_controller``, ``guess_rmse_mm``, ``oracle_solve_time_s``
        and a ``note`` when the row is no bound; Monte-Carlo rows hold ``plant``.

    Raises
    ------
    PlantError
        A plug-in plant misbehaved (one line naming it).
    """
    limits = _limits(task)
    start = _time.perf_counter()
    controller = _build(task, limits)
    build = _time.perf_counter() - start
    run = _run(task, controller)
    if run.solve_times is not None:
        times = run.solve_times
    else:
        times = _time_symbolic(controller, run, task.settings.timing_samples)
    m = run.metrics
    row = BenchRow(controller=task.controller, freq_hz=float(task.freq_hz), rmse_mm=m.rmse_mm,
                   max_abs_error_mm=m.max_abs_error_mm,
                   max_temperature_C=m.max_temperature_C, energy_J=m.energy_J,
                   solve_time_ms=step_time_stats(times), failures=run.failures,
                   build_time_s=build, cold_solve_ms=float(times[0]) * 1e3).to_dict()
    if task.plant.index is not None:
        row["plant"] = task.plant.index
    if task.registered in ORACLES:
        row.update(_oracle_fields(task, controller))
    result = {"row": row}
    if task.keep_run:
        result["run"] = run_to_record(run)
    elif task.keep_voltage:
        result["voltage"] = np.asarray(run.voltage, dtype=float).tolist()
    return result

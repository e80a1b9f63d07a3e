"""Reproducible controller benchmark: sinusoid tracking over a frequency sweep.

Controllers are named; :data:`CONTROLLERS` maps each name to the factory that
builds it, imported only when used, so optional packages (``mpc``) plug in
without the core depending on them. A factory is called as
``factory(name, model_params, limits, gains)`` and returns a
:class:`~sma_casadi.protocols.SteppedController` for
:func:`~sma_casadi.closedloop.run_closed_loop`.
"""

from __future__ import annotations

import importlib
import math
import platform
import sys
import time as _time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .closedloop import ClosedLoopResult, ClosedLoopSettings, run_closed_loop
from .controllers import ControllerLimits, SymbolicController, make_pid_controller
from .data import write_json
from .errors import InputError
from .frames import bench_rows_frame
from .model import ModelSettings
from .parameters import Parameters
from .reference import Sine
from .stepsize import check_voltage, substeps_for

__all__ = ["BenchSettings", "BenchRow", "BenchResult", "run_benchmark", "CONTROLLERS",
           "make_controller", "trajectory_filename", "machine_info", "step_time_stats"]

#: controller name -> "module:factory"
CONTROLLERS = {
    "pid": "sma_casadi.bench:pid_factory",
    "cascade": "sma_casadi.bench:pid_factory",
    "nmpc": "mpc.nmpc:bench_factory",
    "nmpc_of": "mpc.nmpc:bench_factory_offset_free",
    "oracle": "mpc.oracle:bench_factory",
    "cascade_selfsensing": "sma_casadi.estimation.selfsensing:bench_factory",
    "nmpc_selfsensing": "mpc.selfsensing:bench_factory",
}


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
    """
    from .tuning_rules import default_gains

    gains = gains if gains is not None else default_gains(name, model_params, limits)
    return make_pid_controller(name, gains, limits)


def make_controller(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """Build a named controller (see :data:`CONTROLLERS`).

    Parameters
    ----------
    name : str
    model_params : Parameters
        The model the controller is designed on (may differ from the plant).
    limits : ControllerLimits
    gains : PIDGains or CascadeGains, optional
        For ``pid`` and ``cascade`` (and controllers built on them).
    """
    if name not in CONTROLLERS:
        raise InputError(f"unknown controller {name!r}; available: {', '.join(CONTROLLERS)}")
    module, _, factory = CONTROLLERS[name].partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError:
        raise InputError(f"controller {name!r} is not available in this installation") from None
    return getattr(mod, factory)(name, model_params, limits, gains)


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


@dataclass
class BenchRow:
    """One controller at one frequency (a BENCH.json row).

    Attributes
    ----------
    controller : str
    freq_hz : float
    rmse_mm, max_abs_error_mm : float
        Over the last full reference period.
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

    def to_dict(self) -> dict:
        """The row as written to BENCH.json."""
        return asdict(self)


@dataclass
class BenchResult:
    """Rows and the runs behind them.

    Attributes
    ----------
    settings : BenchSettings
    rows : list of BenchRow
    runs : dict of (str, float) to ClosedLoopResult
    """

    settings: BenchSettings
    rows: list
    runs: dict

    to_dataframe = bench_rows_frame

    def to_json(self) -> dict:
        """BENCH.json content (design contract)."""
        settings = asdict(self.settings)
        settings["controllers"] = list(settings["controllers"])
        settings["freqs"] = list(settings["freqs"])
        return {"settings": settings, "machine": machine_info(),
                "rows": [r.to_dict() for r in self.rows]}

    def write(self, path) -> Path:
        """Write BENCH.json atomically.

        Parameters
        ----------
        path : str or Path
        """
        return write_json(path, self.to_json())

    def table(self) -> str:
        """A Markdown table of the rows."""
        lines = ["| controller | f [Hz] | RMSE [mm] | max err [mm] | max T [°C] | energy [J] |"
                 " step median [ms] | p99 [ms] |", "|---|---|---|---|---|---|---|---|"]
        for r in self.rows:
            lines.append(f"| {r.controller} | {r.freq_hz:g} | {r.rmse_mm:.3f} | "
                         f"{r.max_abs_error_mm:.3f} | {r.max_temperature_C:.1f} | "
                         f"{r.energy_J:.2f} | {r.solve_time_ms['median']:.3f} | "
                         f"{r.solve_time_ms['p99']:.3f} |")
        return "\n".join(lines)

    def write_trajectories(self, directory) -> list:
        """Write ``DIR/<controller>_<freq>.csv`` for every run.

        Parameters
        ----------
        directory : str or Path
        """
        return [run.to_csv(Path(directory) / trajectory_filename(name, freq))
                for (name, freq), run in self.runs.items()]

    def plot(self, directory) -> list:
        """Per-frequency tracking figures and RMSE against frequency, as PNGs.

        Parameters
        ----------
        directory : str or Path
            Receives ``tracking_<freq>.png`` and ``rmse_vs_frequency.png``.
        """
        from .graphics import limit_line, new_figure, save_figure, series_styles

        directory = Path(directory)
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
    """
    return f"{controller}_{float(freq_hz)}.csv"


def machine_info() -> dict:
    """CPU model, Python and CasADi versions."""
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


def step_time_stats(seconds) -> dict:
    """``{"median", "p99", "max"}`` in milliseconds.

    Parameters
    ----------
    seconds : array_like
        Durations [s].
    """
    ms = np.asarray(seconds, dtype=float) * 1e3
    if ms.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
            "max": float(np.max(ms))}


def _time_symbolic(controller: SymbolicController, run: ClosedLoopResult, samples: int):
    """Time the controller's step function from Python on the run's own measurements."""
    controller.reset([run.position[0], run.temperature[0]])
    times = []
    for k in range(min(samples, len(run.time))):
        start = _time.perf_counter()
        controller.step(run.time[k], [run.position[k], run.temperature[k]], [run.reference[k]])
        times.append(_time.perf_counter() - start)
    return times


def _gains_for(name: str, gains: dict | None):
    """Gains given for ``name``, else for the loop it wraps (``cascade`` for
    ``cascade_selfsensing``)."""
    gains = gains or {}
    return gains.get(name, gains.get(name.removesuffix("_selfsensing")))


def _plant_substeps(plant_params: Parameters, settings: BenchSettings) -> int | None:
    """RK4 steps per sample of the plant: None (the model's ``max_step`` rule) unless vmax
    needs shorter steps (:func:`sma_casadi.stepsize.substeps_for`)."""
    max_step = ModelSettings().max_step
    needed = substeps_for(plant_params, settings.sample_time, max_step, settings.vmax)
    default = max(1, math.ceil(settings.sample_time / max_step - 1e-9))
    return None if needed <= default else needed


def run_benchmark(settings: BenchSettings, plant_params: Parameters,
                  model_params: Parameters | None = None, gains: dict | None = None,
                  progress=print) -> BenchResult:
    """Run every controller at every frequency.

    Parameters
    ----------
    settings : BenchSettings
    plant_params : Parameters
        The true plant.
    model_params : Parameters, optional
        What the controllers are designed on (default: the plant; differ for a
        mismatch study).
    gains : dict of str to gains, optional
        Gains per controller name (e.g. from ``--gains GAINS.json``).
    progress : callable or None
        Called with one line per finished run.

    Returns
    -------
    BenchResult
    """
    model_params = model_params or plant_params
    limits = ControllerLimits.for_parameters(model_params, sample_time=settings.sample_time,
                                             vmax=settings.vmax, tmax=settings.tmax)
    check_voltage(plant_params, settings.vmax, "vmax")
    loop = ClosedLoopSettings(sample_time=settings.sample_time, duration=settings.duration,
                              noise=dict(settings.noise), jit=settings.jit,
                              substeps=_plant_substeps(plant_params, settings))
    rows, runs = [], {}
    for name in settings.controllers:
        for freq in settings.freqs:
            start = _time.perf_counter()
            controller = make_controller(name, model_params, limits, _gains_for(name, gains))
            build = _time.perf_counter() - start
            run = run_closed_loop(controller, plant_params, Sine(freq), loop)
            if run.solve_times is not None:
                times = run.solve_times
            else:
                times = _time_symbolic(controller, run, settings.timing_samples)
            m = run.metrics
            row = BenchRow(controller=name, freq_hz=float(freq), rmse_mm=m.rmse_mm,
                           max_abs_error_mm=m.max_abs_error_mm,
                           max_temperature_C=m.max_temperature_C, energy_J=m.energy_J,
                           solve_time_ms=step_time_stats(times), failures=run.failures,
                           build_time_s=build, cold_solve_ms=float(times[0]) * 1e3)
            rows.append(row)
            runs[(name, float(freq))] = run
            if progress:
                progress(f"  {name:>20s} {freq:>7g} Hz  RMSE {m.rmse_mm:7.3f} mm  "
                         f"max T {m.max_temperature_C:6.1f} °C  "
                         f"step {row.solve_time_ms['median']:.3f} ms")
    settings = replace(settings, freqs=tuple(float(f) for f in settings.freqs))
    return BenchResult(settings=settings, rows=rows, runs=runs)

"""Closed-loop runs: plant, controller, reference, sample time, measurement noise, metrics.

Row k of a run holds the plant state at ``time[k]`` and the voltage held from
``time[k]`` to ``time[k+1]``. A :class:`~sma_casadi.controllers.SymbolicController`
runs as one CasADi ``mapaccum`` over the whole run (plant and controller in a
single compiled graph); any other controller (NMPC, estimators) is a
:class:`~sma_casadi.protocols.SteppedController`, stepped from Python through the
same plant step function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from .compile import compiled
from .controllers import SymbolicController
from .data import write_csv
from .frames import DataFrameMixin
from .model import ModelSettings, SMAModel
from .parameters import Parameters
from .protocols import SteppedController, as_stepped_controller
from .stepping import (
    metrics_window,
    metrics_window_mask,
    noise_draws,
    step_controller,
)

__all__ = ["ClosedLoopSettings", "ClosedLoopResult", "Metrics", "run_closed_loop",
           "closed_loop_function", "TRAJECTORY_COLUMNS"]

TRAJECTORY_COLUMNS = ("time_s", "reference_mm", "position_mm", "temperature_C", "voltage_V")
_POSITION, _TEMPERATURE = 4, 0  # rows of SMAModel.outputs


@dataclass(frozen=True)
class ClosedLoopSettings:
    """How a closed-loop run is set up.

    Parameters
    ----------
    sample_time : float
        Controller period [s] (design default 10 ms).
    duration : float or None
        Simulated time [s]; None: the reference's default (two periods, ≥ 20 s).
    noise : dict of str to float
        Measurement noise standard deviations by channel (``position_mm``,
        ``temperature_C``, ``current_A``); absent channels are noise-free.
    seed : int
        Seed of the noise generator (runs are reproducible).
    substeps : int or None
        Plant RK4 steps per sample; None: ``ceil(sample_time / model max_step)``.
    initial_state : (float, float) or None
        Plant (T, ξ) at t = 0; None: ambient and fully martensitic.
    jit : bool
        Compile the closed-loop step with the system C compiler (a one-off build,
        then faster runs, same numbers; measured with
        ``benchmarks/closed_loop_speed.py`` in the README, "Speed of the closed-loop
        simulation").
    """

    sample_time: float = 0.01
    duration: float | None = None
    noise: dict = field(default_factory=dict)
    seed: int = 0
    substeps: int | None = None
    initial_state: tuple | None = None
    jit: bool = False


@dataclass(frozen=True)
class Metrics:
    """Tracking metrics of a run.

    Attributes
    ----------
    rmse_mm, max_abs_error_mm : float
        Over the last full reference period (the whole run if it is shorter).
    max_temperature_C : float
        Over the whole run.
    energy_J : float
        Electrical energy Σ v²/R · Ts over the whole run.
    """

    rmse_mm: float
    max_abs_error_mm: float
    max_temperature_C: float
    energy_J: float

    def to_dict(self) -> dict[str, float]:
        """The metrics under BENCH.json's names.

        Returns
        -------
        dict of str to float
            ``rmse_mm``, ``max_abs_error_mm``, ``max_temperature_C``, ``energy_J``.
        """
        return {"rmse_mm": self.rmse_mm, "max_abs_error_mm": self.max_abs_error_mm,
                "max_temperature_C": self.max_temperature_C, "energy_J": self.energy_J}


@dataclass
class ClosedLoopResult(DataFrameMixin):
    """Signals of a closed-loop run (true plant values, whatever the controller saw).

    Attributes
    ----------
    controller : str
    time, reference, position, temperature, voltage, martensite_fraction, current : ndarray
        Per sample; position and reference [mm], temperature [°C], voltage [V], current [A].
    inner_reference : ndarray
        The cascade's temperature reference [°C] (NaN for controllers without one).
    solve_times : ndarray or None
        Wall time of each controller call [s], where measured.
    metrics_window : float
        Length of the trailing window the tracking metrics use [s].
    failures : int
        Controller steps that fell back (e.g. failed NMPC solves).
    """

    controller: str
    time: np.ndarray
    reference: np.ndarray
    position: np.ndarray
    temperature: np.ndarray
    voltage: np.ndarray
    martensite_fraction: np.ndarray
    current: np.ndarray
    inner_reference: np.ndarray
    solve_times: np.ndarray | None
    metrics_window: float
    failures: int = 0

    @property
    def error(self) -> np.ndarray:
        """Position minus reference [mm]."""
        return self.position - self.reference

    @property
    def metrics(self) -> Metrics:
        """Tracking metrics (see :class:`Metrics`)."""
        sample_time = self.time[1] - self.time[0] if len(self.time) > 1 else self.metrics_window
        window = metrics_window_mask(self.time, sample_time, self.metrics_window)
        error = self.error[window]
        power = self.voltage * self.current
        return Metrics(rmse_mm=float(np.sqrt(np.mean(error**2))),
                       max_abs_error_mm=float(np.max(np.abs(error))),
                       max_temperature_C=float(np.max(self.temperature)),
                       energy_J=float(np.sum(power) * sample_time))

    def columns(self) -> dict[str, np.ndarray]:
        """The trajectory columns of the design (``--trajectories``).

        Returns
        -------
        dict of str to ndarray
            :data:`TRAJECTORY_COLUMNS` → time, reference, position, temperature, voltage.
        """
        return dict(zip(TRAJECTORY_COLUMNS, (self.time, self.reference, self.position,
                                             self.temperature, self.voltage), strict=True))

    def to_csv(self, path):
        """Write ``time_s, reference_mm, position_mm, temperature_C, voltage_V`` (atomically).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
            The file written.
        """
        return write_csv(path, self.columns())

    def plot(self, path=None, title=None, others=(), tmax=None):
        """Position vs reference, temperature and voltage.

        Each controller keeps one colour in every panel; the reference is black
        dashed, on top (:func:`~sma_casadi.graphics.series_styles`).

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there (drawn off-screen, pyplot untouched); without a path
            the figure is a pyplot one, for the user's backend to show.
        title : str, optional
            Figure title.
        others : sequence of ClosedLoopResult
            Runs overlaid on the same axes (e.g. other controllers).
        tmax : float, optional
            Temperature limit [°C], drawn in the temperature panel with a legend entry.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .graphics import REFERENCE_LABEL, plot_signals

        runs = [self, *others]
        position = {r.controller: (r.time, r.position) for r in runs}
        position[REFERENCE_LABEL] = self.reference
        temperature = {r.controller: (r.time, r.temperature) for r in runs}
        voltage = {r.controller: (r.time, r.voltage) for r in runs}
        return plot_signals(self.time, [("position [mm]", position, None),
                                        ("temperature [°C]", temperature, None),
                                        ("voltage [V]", voltage, "steps")],
                            path=path, title=title,
                            limits=None if tmax is None else {1: (tmax, "tmax")})


@lru_cache(maxsize=1)
def default_model() -> SMAModel:
    """A shared :class:`SMAModel` with default settings, built once per process.

    Building one is not free (docs/sweeps.md, "Build costs of the model"), and the
    closed-loop and batch functions that need the default model all take this one.

    Returns
    -------
    SMAModel
        The same object at every call (cached).
    """
    return SMAModel()


def closed_loop_function(step_function: ca.Function, sample_time: float, substeps: int | None,
                         model_settings: ModelSettings | None = None,
                         jit: bool = False) -> ca.Function:
    """One closed-loop sample as a CasADi function, for simulation and for tuning.

    ``(z, reference, noise, gains, theta) -> (z_next, voltage, inner_reference, power)``
    with ``z = [T, ξ, controller memory]`` and ``noise = [position, temperature]``.

    Parameters
    ----------
    step_function : casadi.Function
        A controller's step function (:class:`SymbolicController.step_function`).
    sample_time : float
        [s]
    substeps : int or None
        Plant RK4 steps per sample (None: from the model's ``max_step``).
    model_settings : ModelSettings, optional
    jit : bool
        Compile with the system C compiler (:func:`sma_casadi.compile.compiled`).

    Returns
    -------
    casadi.Function
        The sample function above, cached per controller graph, sample time,
        substeps, model settings and ``jit``.
    """
    # Gains are inputs, so every controller of one kind and limits has the same
    # graph: key the cache on the graph, and a JIT build happens once per process.
    return _closed_loop_function(step_function.serialize(), sample_time, substeps,
                                 model_settings, jit)


@lru_cache(maxsize=32)
def _closed_loop_function(serialized_step: str, sample_time: float, substeps: int | None,
                          model_settings: ModelSettings | None, jit: bool) -> ca.Function:
    step_function = ca.Function.deserialize(serialized_step)
    model = SMAModel(model_settings) if model_settings else default_model()
    plant = model.discrete_step(sample_time, substeps)
    n_memory = step_function.size1_in(0)
    z = ca.SX.sym("z", 2 + n_memory)
    reference = ca.SX.sym("reference")
    noise = ca.SX.sym("noise", 2)
    gains = ca.SX.sym("gains", step_function.size1_in(3))
    theta = ca.SX.sym("theta", model.n_parameters)
    x, memory = z[:2], z[2:]
    outputs = model.outputs(x, 0, theta)
    measurement = ca.vertcat(outputs[_POSITION], outputs[_TEMPERATURE]) + noise
    voltage, memory_next, inner = step_function(memory, measurement, reference, gains)
    power = voltage**2 / outputs[2]
    x_next = plant(x, voltage, theta)
    function = ca.Function("closed_loop_step", [z, reference, noise, gains, theta],
                           [ca.vertcat(x_next, memory_next), voltage, inner, power],
                           ["z", "reference", "noise", "gains", "theta"],
                           ["z_next", "voltage", "inner_reference", "power"], {"cse": True})
    # compile.py's policy: the same -O2 flags, the library cached on disk; without a
    # C compiler the step stays interpreted (same numbers, slower).
    return compiled(function, ("-O2",)) if jit else function


#: Samples per mapaccum call: building a mapaccum costs ~10 µs per sample, so one
#: chunk function is built once and called repeatedly, whatever the run length.
CHUNK = 500


@lru_cache(maxsize=32)
def _chunk_function(step: ca.Function) -> ca.Function:
    return step.mapaccum(f"{step.name()}_chunk", CHUNK, [0], [0])


def _run_chunked(step, z0, reference, noise, gains, theta):
    n = reference.size
    chunks = -(-n // CHUNK)
    pad = chunks * CHUNK - n
    reference = np.concatenate([reference, np.full(pad, reference[-1])])[None, :]
    noise = np.hstack([noise, np.zeros((2, pad))])
    run = _chunk_function(step)
    z_all, v_all, inner_all = [], [], []
    z = np.asarray(z0, dtype=float)
    for c in range(chunks):
        window = slice(c * CHUNK, (c + 1) * CHUNK)
        zc, vc, ic, _ = run(z, reference[:, window], noise[:, window], gains, theta)
        zc = np.asarray(zc)
        z = zc[:, -1]
        z_all.append(zc)
        v_all.append(np.asarray(vc).ravel())
        inner_all.append(np.asarray(ic).ravel())
    return (np.hstack(z_all)[:, :n], np.concatenate(v_all)[:n], np.concatenate(inner_all)[:n])


def _noise(settings: ClosedLoopSettings, n: int) -> dict[str, np.ndarray]:
    return noise_draws(settings.noise, settings.seed, n)


def run_closed_loop(controller, params: Parameters, reference,
                    settings: ClosedLoopSettings | None = None,
                    model: SMAModel | None = None) -> ClosedLoopResult:
    """Simulate a controller on the plant tracking a reference.

    Parameters
    ----------
    controller : SymbolicController or SteppedController
        A symbolic controller runs as one CasADi graph. Any other
        :class:`~sma_casadi.protocols.SteppedController` is first given the whole
        sample grid and reference (``prepare``), then stepped from Python with
        ``sample``, a dict of the measured ``position_mm``, ``temperature_C``,
        ``current_A`` (flowing under the previous voltage) and ``voltage_V`` (that
        previous voltage), and the reference over its ``preview_length`` samples.
        An object with ``reset`` and ``step`` only gets the protocol's defaults
        (:func:`~sma_casadi.protocols.as_stepped_controller`).
    params : Parameters
        The true plant.
    reference : callable
        Position reference [mm] of time, with ``period`` and ``default_duration()``
        (see :mod:`sma_casadi.reference`).
    settings : ClosedLoopSettings, optional
    model : SMAModel, optional

    Returns
    -------
    ClosedLoopResult
    """
    settings = settings or ClosedLoopSettings()
    model = model or default_model()
    ts = settings.sample_time
    duration = settings.duration or reference.default_duration()
    n = int(round(duration / ts))
    time = np.arange(n) * ts
    ref = np.asarray(reference(time), dtype=float)
    noise = _noise(settings, n)
    theta = params.to_vector()
    x0 = list(settings.initial_state or model.initial_state(params))
    window = metrics_window(reference, duration)
    controller = as_stepped_controller(controller)
    if isinstance(controller, SymbolicController):
        step = closed_loop_function(controller.step_function, ts, settings.substeps,
                                    model.settings, settings.jit)
        y0 = np.asarray(model.outputs(x0, 0, theta)).ravel()
        first = [y0[_POSITION] + noise["position_mm"][0],
                 y0[_TEMPERATURE] + noise["temperature_C"][0]]
        z0 = np.concatenate([x0, controller.initial_memory(first)])
        z, voltage, inner = _run_chunked(step, z0, ref, np.vstack(
            [noise["position_mm"], noise["temperature_C"]]), controller.gain_vector, theta)
        states = np.hstack([np.asarray(z0)[:2, None], z[:2, :-1]])
        solve_times, failures = None, 0
    else:
        states, voltage, inner, solve_times, failures = _step_from_python(
            controller, model, params, reference, time, ref, noise, x0, settings)
    outputs = np.asarray(model.outputs.map(n)(states, voltage[None, :], theta))
    if inner is None or np.all(inner == ref):
        inner = np.full(n, np.nan)
    return ClosedLoopResult(controller=controller.name,
                            time=time, reference=ref, position=outputs[_POSITION],
                            temperature=outputs[_TEMPERATURE], voltage=voltage,
                            martensite_fraction=outputs[1], current=outputs[3],
                            inner_reference=inner, solve_times=solve_times,
                            metrics_window=window, failures=failures)


def _step_from_python(controller: SteppedController, model, params, reference, time, ref, noise,
                      x0, settings):
    ts = settings.sample_time
    theta = params.to_vector()
    plant = model.discrete_step(ts, settings.substeps)
    n = len(time)
    states = np.empty((2, n))
    state = {"x": np.asarray(x0, dtype=float)}

    def measure(k, x, voltage):
        states[:, k] = x
        y = np.asarray(model.outputs(x, voltage, theta)).ravel()
        return {"position_mm": y[_POSITION] + noise["position_mm"][k],
                "temperature_C": y[_TEMPERATURE] + noise["temperature_C"][k],
                "current_A": y[3] + noise["current_A"][k]}

    def advance(k, v):
        state["x"] = np.asarray(plant(state["x"], v, theta)).ravel()
        return measure(k + 1, state["x"], v) if k + 1 < n else {}

    first = measure(0, state["x"], 0.0)
    voltage, solve_times = step_controller(controller, time, ts, ref, reference, first, advance)
    inner = controller.inner_references
    return states, voltage, inner, solve_times, int(controller.failures)

"""Many wires in one call: closed-loop PID/cascade runs of a batch of plants.

:func:`run_closed_loop_batch` simulates one symbolic controller (PID, cascade)
on many plants — a Monte-Carlo draw (:func:`~sma_casadi.montecarlo.draw_plants`)
— tracking one reference. Two kernels evaluate the same closed-loop step
(:func:`~sma_casadi.closedloop.closed_loop_function`: plant RK4 + controller):

``"casadi"``
    the step mapped over the plants (``Function.map(P, "serial"|"thread"|"openmp")``
    over the parameter columns) inside chunks of time steps, interpreted or
    JIT-compiled whole (:func:`sma_casadi.compile.compiled`). The very graph
    :func:`~sma_casadi.closedloop.run_closed_loop` evaluates, so interpreted
    results equal it bit for bit.
``"simd"``
    the step written out as a C loop over plants that the compiler vectorises
    (:mod:`sma_casadi.batchkernel`: 8 plants per instruction with AVX-512).
    ``exp``/``erf``/``tanh`` come from glibc's vector maths library, a few ulp
    from the scalar ones: results within 1e-12 mm of ``run_closed_loop``.
``"auto"``
    ``"simd"`` where it builds, else ``"casadi"`` (JIT-compiled when
    ``ClosedLoopSettings.jit``).

Plant ``j`` of a batch gives what ``run_closed_loop(controller, plants[j],
reference, replace(settings, seed=seeds[j]))`` gives (``seeds`` default: every
plant ``settings.seed``). :func:`batch_metrics` keeps no per-sample arrays
(the metrics are accumulated as the run goes), for 1000-plant studies;
:func:`monte_carlo_rows` gives BENCH.json-style rows per controller, frequency
and plant.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from .closedloop import (
    ClosedLoopResult,
    ClosedLoopSettings,
    Metrics,
    closed_loop_function,
    default_model,
)
from .compile import compiled
from .controllers import ControllerLimits, SymbolicController, make_pid_controller
from .errors import InputError
from .model import ModelSettings, SMAModel
from .parameters import Parameters
from .reference import Sine
from .stepping import metrics_window, metrics_window_mask, noise_streams

__all__ = ["KERNELS", "BatchOptions", "run_closed_loop_batch", "batch_metrics",
           "monte_carlo_rows", "batch_step_function"]

KERNELS = ("auto", "casadi", "simd")
_POSITION, _TEMPERATURE, _CURRENT = 4, 0, 3  # rows of SMAModel.outputs


@dataclass(frozen=True)
class BatchOptions:
    """How a batch is evaluated (not what is simulated: that is ClosedLoopSettings).

    Parameters
    ----------
    kernel : {"auto", "casadi", "simd"}
        See the module docstring.
    parallelization : {"serial", "thread", "openmp"}
        ``Function.map``'s mode over the plants (``"casadi"`` kernel only; the
        ``"simd"`` kernel runs on one core: spread batches over cores with
        :mod:`sma_casadi.parallel`).
    chunk : int
        Time samples per call: CasADi chunks are unrolled graphs of this many
        steps (built, and JIT-compiled, once per size); the SIMD kernel takes
        ``10 × chunk`` samples per call (its noise buffer is 2 × that × plants).

    Raises
    ------
    InputError
        If ``kernel``, ``parallelization`` or ``chunk`` is not one of the accepted
        values.
    """

    kernel: str = "auto"
    parallelization: str = "serial"
    chunk: int = 100

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise InputError(f"kernel: expected one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if self.parallelization not in ("serial", "thread", "openmp"):
            raise InputError(f"parallelization: expected serial, thread or openmp, got "
                             f"{self.parallelization!r}")
        if isinstance(self.chunk, bool) or not isinstance(self.chunk, int) or self.chunk < 1:
            raise InputError(f"chunk: expected a whole number ≥ 1, got {self.chunk!r}")


def batch_step_function(controller: SymbolicController, sample_time: float,
                        substeps: int | None, model_settings: ModelSettings | None = None
                        ) -> ca.Function:
    """The closed-loop step with the per-sample metrics terms, for the SIMD kernel.

    ``(z, reference, noise, gains, theta) -> (z_next, voltage, inner_reference,
    temperature, position, electric_power, current)``: :func:`closed_loop_function`'s
    step, and the plant's temperature [°C], position [mm], v·i [W] and current [A]
    at the sample's start under its voltage (what :class:`ClosedLoopResult` holds
    and its :attr:`~ClosedLoopResult.metrics` average).

    Parameters
    ----------
    controller : SymbolicController
    sample_time : float
        [s]
    substeps : int or None
        Plant RK4 steps per sample.
    model_settings : ModelSettings, optional

    Returns
    -------
    casadi.Function
    """
    return _batch_step(controller.step_function.serialize(), sample_time, substeps,
                       model_settings)


@lru_cache(maxsize=16)
def _batch_step(serialized, sample_time, substeps, model_settings):
    step = closed_loop_function(ca.Function.deserialize(serialized), sample_time, substeps,
                                model_settings)
    model = SMAModel(model_settings) if model_settings else default_model()
    inputs = [ca.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
    z_next, voltage, inner, _ = step(*inputs)
    y = model.outputs(inputs[0][:2], voltage, inputs[4])
    return ca.Function("batch_step", inputs,
                       [z_next, voltage, inner, y[_TEMPERATURE], y[_POSITION],
                        voltage * y[_CURRENT], y[_CURRENT]],
                       step.name_in(), ["z_next", "voltage", "inner_reference", "temperature",
                                        "position", "electric_power", "current"])


@lru_cache(maxsize=16)
def _casadi_chunk(step: ca.Function, plants: int, samples: int, parallelization: str,
                  jit: bool, metrics: bool) -> ca.Function:
    """``samples`` steps of ``step`` mapped over ``plants``, unrolled in one MX graph.

    ``(Z0 (nz, P), R (1, n), W (2, n·P), G (ng, P), T (np, P))`` to ``(Z (nz, n·P), V, I)``
    (``metrics`` False: the closed-loop step's states, voltages and inner references)
    or to ``(Z_last (nz, P), temperature, position, electric power)`` (``metrics``: the
    :func:`batch_step_function`'s terms), column ``k·P + j`` for sample k of plant j.
    """
    mapped = step.map(plants, parallelization)
    nz, ng, npar = step.size1_in(0), step.size1_in(3), step.size1_in(4)
    z0 = ca.MX.sym("z0", nz, plants)
    ref = ca.MX.sym("reference", 1, samples)
    noise = ca.MX.sym("noise", 2, samples * plants)
    gains = ca.MX.sym("gains", ng, plants)
    theta = ca.MX.sym("theta", npar, plants)
    z, columns = z0, []
    for k in range(samples):
        z, *out = mapped(z, ref[k], noise[:, k * plants:(k + 1) * plants], gains, theta)
        columns.append(out[2:5] if metrics else [z, *out[:2]])
    outputs = [ca.horzcat(*series) for series in zip(*columns, strict=True)]
    chunk = ca.Function(f"{step.name()}_batch", [z0, ref, noise, gains, theta],
                        [z, *outputs] if metrics else outputs)
    return compiled(chunk) if jit else chunk


class _Batch:
    """What every kernel needs: the time grid, reference, noise streams, start states."""

    def __init__(self, controller, plants, reference, settings, seeds, model):
        if not isinstance(controller, SymbolicController):
            raise InputError("run_closed_loop_batch: the controller must be a symbolic one "
                             "(pid or cascade); step other controllers with run_closed_loop")
        if not plants:
            raise InputError("run_closed_loop_batch: expected at least one plant")
        self.controller, self.plants, self.settings, self.model = (controller, list(plants),
                                                                   settings, model)
        self.seeds = [settings.seed] * len(plants) if seeds is None else [int(s) for s in seeds]
        if len(self.seeds) != len(plants):
            raise InputError(f"run_closed_loop_batch: {len(self.seeds)} seeds for "
                             f"{len(plants)} plants")
        ts = settings.sample_time
        duration = settings.duration or reference.default_duration()
        self.n = int(round(duration / ts))
        self.time = np.arange(self.n) * ts
        self.reference = np.asarray(reference(self.time), dtype=float)
        self.window = metrics_window(reference, duration)
        self.window_start = int(np.argmax(metrics_window_mask(self.time, ts, self.window)))
        self.theta = np.column_stack([p.to_vector() for p in self.plants])
        self.gains = np.repeat(np.asarray(controller.gain_vector, dtype=float)[:, None],
                               len(plants), axis=1)
        self.noisy = any(settings.noise.get(c, 0.0) for c in ("position_mm", "temperature_C"))
        self._streams = [self._streams_of(seed) for seed in self.seeds] if self.noisy else None
        self.z0 = np.column_stack([self._initial(j) for j in range(len(plants))])

    def _streams_of(self, seed):
        """Two generators, position and temperature noise, in ``run_closed_loop``'s order."""
        streams = noise_streams(self.settings.noise, seed, self.n)
        return streams["position_mm"], streams["temperature_C"]

    def _initial(self, j):
        x0 = list(self.settings.initial_state or self.model.initial_state(self.plants[j]))
        y0 = np.asarray(self.model.outputs(x0, 0, self.theta[:, j])).ravel()
        first = [y0[_POSITION], y0[_TEMPERATURE]]
        if self.noisy:  # the controller starts from the first sample's noisy measurement
            for c, name in enumerate(("position_mm", "temperature_C")):
                peek = copy.deepcopy(self._streams[j][c])
                first[c] += peek.normal(0.0, self.settings.noise.get(name, 0.0), 1)[0]
        else:
            first = [first[0] + 0.0, first[1] + 0.0]
        return np.concatenate([x0, self.controller.initial_memory(first)])

    def noise(self, samples: int) -> np.ndarray:
        """The next ``samples`` noise draws of every plant, (2, samples, P)."""
        out = np.zeros((2, samples, len(self.plants)))
        if self.noisy:
            sigma = [self.settings.noise.get(c, 0.0) for c in ("position_mm", "temperature_C")]
            for j, streams in enumerate(self._streams):
                for c in (0, 1):
                    out[c, :, j] = streams[c].normal(0.0, sigma[c], samples)
        return out


def _resolve_kernel(options: BatchOptions, batch: _Batch):
    from .batchkernel import KernelUnavailable, plant_kernel

    if options.kernel == "casadi":
        return None
    step = batch_step_function(batch.controller, batch.settings.sample_time,
                               batch.settings.substeps, batch.model.settings)
    try:
        return plant_kernel(step)
    except KernelUnavailable:
        if options.kernel == "simd":
            raise
        return None


def _run_casadi(batch: _Batch, options: BatchOptions, metrics: bool):
    """Yield per chunk ``(start, count, states (2, count, P), voltage (count, P), inner)``
    (states at each sample's start), or with ``metrics`` ``(start, count, temperature,
    position, electric_power)``, each (count, P)."""
    settings = batch.settings
    if metrics:
        step = batch_step_function(batch.controller, settings.sample_time, settings.substeps,
                                   batch.model.settings)
    else:
        step = closed_loop_function(batch.controller.step_function, settings.sample_time,
                                    settings.substeps, batch.model.settings)
    plants, n, size = len(batch.plants), batch.n, options.chunk
    chunk = _casadi_chunk(step, plants, size, options.parallelization, settings.jit, metrics)
    z = batch.z0
    for start in range(0, n, size):
        count = min(size, n - start)
        ref = np.concatenate([batch.reference[start:start + count],
                              np.full(size - count, batch.reference[-1])])
        noise = np.zeros((2, size, plants))
        noise[:, :count] = batch.noise(count)
        out = chunk(z, ref[None, :], noise.reshape(2, size * plants), batch.gains, batch.theta)
        series = [np.asarray(o).reshape(size, plants)[:count] for o in out[1:]]
        if metrics:
            # a padded last chunk runs past the end; its final state is never used
            z = np.asarray(out[0])
            yield (start, count, *series)
            continue
        zc = np.asarray(out[0]).reshape(-1, size, plants)[:, :count]
        states = np.concatenate([z[:2, None], zc[:2, :count - 1]], axis=1)
        yield (start, count, states, *series)
        z = zc[:, -1]


_SIGNALS = ("temperature", "martensite_fraction", "position", "current", "voltage", "inner")


def _run_simd(kernel, batch: _Batch, options: BatchOptions, keep: bool, acc: np.ndarray):
    """Run the SIMD kernel; with ``keep``, return the signals of :data:`_SIGNALS`, each
    (n, P), else only accumulate the metrics in ``acc``."""
    plants, n, size = len(batch.plants), batch.n, 10 * options.chunk
    z0 = np.ascontiguousarray(batch.z0)
    ring = np.empty((2, kernel.n_state, plants))
    gains = np.ascontiguousarray(batch.gains)
    theta = np.ascontiguousarray(batch.theta)
    if keep:  # (T, ξ) at each sample's start; the controller memory is not kept
        signals = {name: np.empty((n, plants)) for name in _SIGNALS}
        signals["temperature"][0], signals["martensite_fraction"][0] = batch.z0[:2]
        z_chunk = np.empty((min(size, n), kernel.n_state, plants))
    for start in range(0, n, size):
        count = min(size, n - start)
        ref = np.ascontiguousarray(batch.reference[start:start + count])
        noise = np.ascontiguousarray(batch.noise(count))
        if keep:
            window = slice(start, start + count)
            kernel("full", start, batch.window_start, z0, ref, noise, gains, theta,
                   z_chunk[:count], signals["voltage"][window], signals["inner"][window],
                   signals["position"][window], signals["current"][window], acc)
            z0 = z_chunk[count - 1].copy()
            later = min(count, n - start - 1)  # the state after sample k is row k + 1's
            signals["temperature"][start + 1:start + 1 + later] = z_chunk[:later, 0]
            signals["martensite_fraction"][start + 1:start + 1 + later] = z_chunk[:later, 1]
        else:
            kernel("metrics", start, batch.window_start, z0, ref, noise, gains, theta, ring,
                   acc=acc)
            z0 = ring[(count - 1) & 1].copy()
    return signals if keep else None


def _casadi_signals(batch: _Batch, options: BatchOptions) -> dict:
    """The signals of :data:`_SIGNALS` from the CasADi kernel, the outputs evaluated
    per plant as ``run_closed_loop`` evaluates them."""
    chunks = list(_run_casadi(batch, options, metrics=False))
    states = np.concatenate([c[2] for c in chunks], axis=1)
    signals = {"voltage": np.concatenate([c[3] for c in chunks]),
               "inner": np.concatenate([c[4] for c in chunks])}
    outputs_map = batch.model.outputs.map(batch.n)
    rows = {"temperature": _TEMPERATURE, "martensite_fraction": 1, "position": _POSITION,
            "current": _CURRENT}
    for name in rows:
        signals[name] = np.empty((batch.n, len(batch.plants)))
    for j in range(len(batch.plants)):
        y = np.asarray(outputs_map(np.ascontiguousarray(states[:, :, j]),
                                   np.ascontiguousarray(signals["voltage"][:, j])[None, :],
                                   batch.theta[:, j]))
        for name, row in rows.items():
            signals[name][:, j] = y[row]
    return signals


def _results(batch: _Batch, signals: dict) -> list[ClosedLoopResult]:
    """One result per plant, as run_closed_loop builds it."""
    per_plant = {name: np.ascontiguousarray(value.T) for name, value in signals.items()}
    results = []
    for j in range(len(batch.plants)):
        inner = per_plant["inner"][j]
        if np.all(inner == batch.reference):
            inner = np.full(batch.n, np.nan)
        results.append(ClosedLoopResult(
            controller=batch.controller.name, time=batch.time, reference=batch.reference,
            position=per_plant["position"][j], temperature=per_plant["temperature"][j],
            voltage=per_plant["voltage"][j],
            martensite_fraction=per_plant["martensite_fraction"][j],
            current=per_plant["current"][j], inner_reference=inner, solve_times=None,
            metrics_window=batch.window))
    return results


def run_closed_loop_batch(controller, plants, reference,
                          settings: ClosedLoopSettings | None = None, seeds=None,
                          options: BatchOptions | None = None,
                          model: SMAModel | None = None) -> list[ClosedLoopResult]:
    """Simulate one symbolic controller on many plants at once (see module docstring).

    Parameters
    ----------
    controller : SymbolicController
        PID or cascade (:func:`~sma_casadi.controllers.make_pid_controller`).
    plants : sequence of Parameters
        The true plants.
    reference : callable
        Position reference [mm] of time, with ``period`` and ``default_duration()``.
    settings : ClosedLoopSettings, optional
        As for :func:`~sma_casadi.closedloop.run_closed_loop`; ``jit`` compiles the
        ``"casadi"`` kernel's chunk.
    seeds : sequence of int, optional
        Noise seed per plant (default ``settings.seed`` for every plant).
    options : BatchOptions, optional
        Kernel, map parallelisation, chunk size.
    model : SMAModel, optional

    Returns
    -------
    list of ClosedLoopResult
        One per plant, in order; each equal to ``run_closed_loop`` on that plant
        (bit for bit with the interpreted ``"casadi"`` kernel, within 1e-12 mm with
        ``"simd"``).

    Raises
    ------
    InputError
        A controller that is not symbolic, no plants, seeds of another length.
    """
    settings = settings or ClosedLoopSettings()
    options = options or BatchOptions()
    batch = _Batch(controller, plants, reference, settings, seeds, model or default_model())
    kernel = _resolve_kernel(options, batch)
    if kernel is None:
        signals = _casadi_signals(batch, options)
    else:
        signals = _run_simd(kernel, batch, options, True, np.zeros((4, len(batch.plants))))
    return _results(batch, signals)


def batch_metrics(controller, plants, reference, settings: ClosedLoopSettings | None = None,
                  seeds=None, options: BatchOptions | None = None,
                  model: SMAModel | None = None) -> list[Metrics]:
    """Tracking metrics of many plants, no per-sample arrays kept (metrics-only path).

    Memory is a chunk of samples × plants, whatever the run length: the sums of
    squared errors, of electric power and the peaks are accumulated as the run goes.
    The values equal :attr:`ClosedLoopResult.metrics` of
    :func:`run_closed_loop_batch` up to the order of the sums (relative 1e-12).

    Parameters
    ----------
    controller : SymbolicController
    plants : sequence of Parameters
    reference : callable
    settings : ClosedLoopSettings, optional
    seeds : sequence of int, optional
        Noise seed per plant (default ``settings.seed``).
    options : BatchOptions, optional
    model : SMAModel, optional

    Returns
    -------
    list of Metrics
        One per plant.
    """
    settings = settings or ClosedLoopSettings()
    options = options or BatchOptions()
    batch = _Batch(controller, plants, reference, settings, seeds, model or default_model())
    kernel = _resolve_kernel(options, batch)
    acc = np.zeros((4, len(batch.plants)))
    if kernel is not None:
        _run_simd(kernel, batch, options, False, acc)
    else:
        for start, count, temperature, position, power in _run_casadi(batch, options, True):
            error = position - batch.reference[start:start + count, None]
            on = np.arange(start, start + count) >= batch.window_start
            if on.any():
                acc[0] += np.sum(error[on] ** 2, axis=0)
                acc[1] = np.maximum(acc[1], np.max(np.abs(error[on]), axis=0))
            acc[2] = np.maximum(acc[2], np.max(temperature, axis=0))
            acc[3] += np.sum(power, axis=0)
    count = batch.n - batch.window_start
    ts = settings.sample_time
    return [Metrics(rmse_mm=float(np.sqrt(acc[0, j] / count)),
                    max_abs_error_mm=float(acc[1, j]), max_temperature_C=float(acc[2, j]),
                    energy_J=float(acc[3, j] * ts)) for j in range(len(batch.plants))]


def _common_substeps(plants, settings: ClosedLoopSettings, vmax: float,
                     model: SMAModel) -> int | None:
    """The RK4 steps per sample every plant allows at vmax (the bench's rule for one
    plant, taken over the batch): ``settings.substeps`` unless a plant needs more."""
    from .stepsize import check_voltage, step_count, substeps_for

    max_step = model.settings.max_step
    default = settings.substeps or step_count(settings.sample_time, max_step)
    needed = default
    for plant in plants:
        check_voltage(plant, vmax, "vmax")
        needed = max(needed, substeps_for(plant, settings.sample_time, max_step, vmax))
    return settings.substeps if needed <= default else needed


def monte_carlo_rows(controller_kind: str, gains, limits: ControllerLimits, plants, freqs,
                     settings: ClosedLoopSettings | None = None, seeds=None,
                     options: BatchOptions | None = None,
                     model_params: Parameters | None = None, exact: bool = False,
                     block: int = 100) -> list[dict]:
    """BENCH.json-style rows of one PID/cascade on Monte-Carlo plants over frequencies.

    Parameters
    ----------
    controller_kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains or None
        None: the SIMC rule on ``model_params``
        (:func:`~sma_casadi.tuning_rules.default_gains`).
    limits : ControllerLimits
        The controller's limits; its ``sample_time`` is the loop's.
    plants : sequence of Parameters
        E.g. :func:`~sma_casadi.montecarlo.draw_plants`.
    freqs : sequence of float
        Reference frequencies [Hz], reference ``Sine(f)`` (4 + 3 sin(2π f t) mm).
    settings : ClosedLoopSettings, optional
        Duration, noise, seed, substeps, jit; the sample time is taken from
        ``limits``. When a plant needs shorter RK4 steps at ``limits.vmax``
        (:func:`~sma_casadi.stepsize.substeps_for`), the whole batch uses them.
    seeds : sequence of int, optional
        Noise seed per plant (default ``settings.seed``).
    options : BatchOptions, optional
    model_params : Parameters, optional
        What the default gains are designed on (default: the first plant).
    exact : bool
        False: :func:`batch_metrics` (no per-sample arrays; sums in another order
        than numpy's, so within relative 1e-12 of ``run_closed_loop``'s metrics).
        True: full results of ``block`` plants at a time
        (:func:`run_closed_loop_batch`) and their :attr:`ClosedLoopResult.metrics`,
        the very numbers ``run_benchmark`` gives on each plant (bit for bit with
        the ``"casadi"`` kernel).
    block : int
        Plants per call with ``exact`` (memory: about 100 bytes per plant and sample).

    Returns
    -------
    list of dict
        Per frequency, per plant (in that order): ``controller``, ``freq_hz``,
        ``plant`` (index in ``plants``), ``rmse_mm``, ``max_abs_error_mm``,
        ``max_temperature_C``, ``energy_J``.

    Raises
    ------
    InputError
        Unknown kind, no plants, a plant that vmax would overheat beyond the model.
    """
    if not plants:
        raise InputError("monte_carlo_rows: expected at least one plant")
    if gains is None:
        from .tuning_rules import default_gains

        gains = default_gains(controller_kind, model_params or plants[0], limits)
    controller = make_pid_controller(controller_kind, gains, limits)
    settings = replace(settings or ClosedLoopSettings(), sample_time=limits.sample_time)
    model = default_model()
    settings = replace(settings, substeps=_common_substeps(plants, settings, limits.vmax, model))
    rows = []
    seeds = [settings.seed] * len(plants) if seeds is None else list(seeds)
    for freq in freqs:
        if exact:
            metrics = [run.metrics for first in range(0, len(plants), block)
                       for run in run_closed_loop_batch(
                           controller, plants[first:first + block], Sine(freq), settings,
                           seeds[first:first + block], options, model)]
        else:
            metrics = batch_metrics(controller, plants, Sine(freq), settings, seeds, options,
                                    model)
        rows.extend({"controller": controller_kind, "freq_hz": float(freq), "plant": j,
                     **m.to_dict()} for j, m in enumerate(metrics))
    return rows

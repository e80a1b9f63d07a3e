"""The discretised model integrated along a log, with exact forward sensitivities.

The state is integrated with fixed-step RK4 (the model's
:meth:`~sma_casadi.model.SMAModel.rk4`) accumulated with CasADi's ``mapaccum``,
and the state sensitivities ∂x/∂z are propagated with it (forward mode, exact
derivatives of the discretised model, no finite differences). The initial state
is on the major heating curve, shifted by the bias load
(:meth:`~sma_casadi.model.SMAModel.heating_curve_fraction`; ξ0 = 1 − h+(T0) without one).

:func:`model_functions` builds the CasADi functions once per estimated set and
process (compiled to C through :func:`sma_casadi.compile.jit_options` when a
compiler is found); :class:`SamplingGrid` plans the RK4 steps of one log.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import casadi as ca
import numpy as np

from sma_casadi.compile import CompileError, compiled_many, find_c_compiler
from sma_casadi.model import ModelSettings, SMAModel
from sma_casadi.simulator import refine_grid

__all__ = ["model_functions", "SamplingGrid", "BufferedFunction"]

_FUNCTION_CACHE: dict = {}
#: Trajectory functions per (step, output, samples, steps per interval) and their maps:
#: built once per process (the step functions they wrap live in ``_FUNCTION_CACHE``).
_TRAJECTORY_CACHE: dict = {}


def model_functions(est_index: tuple[int, ...], model: ModelSettings, jit: bool | None,
                    initial_direction: bool = False) -> dict:
    """CasADi functions of the fit: RK4 step, outputs, initial state (with sensitivities).

    All take ``(…, z, scale, theta_base, …)``: θ is ``theta_base`` with the
    entries ``est_index`` replaced by ``scale · z``.

    Parameters
    ----------
    est_index : tuple of int
        Indices of the estimated parameters in the full parameter vector θ.
    model : ModelSettings
        Numerical settings of the model (switch width, band projection).
    jit : bool or None
        Compile to C (``None``: if a compiler is found; ``True`` warns without one).
    initial_direction : bool
        Add the initial temperature T0 as a last sensitivity direction.

    Returns
    -------
    dict of str to casadi.Function
        ``step_sens``, ``step``, ``output_sens``, ``output``, ``initial``.
    """
    # the RK4 step length is an input: functions differing only in max_step are shared
    model = replace(model, max_step=ModelSettings().max_step)
    key = (est_index, model, jit, initial_direction)
    if key in _FUNCTION_CACHE:
        return _FUNCTION_CACHE[key]
    sma = SMAModel(model)
    n_est = len(est_index)
    n_theta = SMAModel.n_parameters
    x = ca.SX.sym("x", 2)
    n_dir = n_est + int(initial_direction)
    sens = ca.SX.sym("S", 2, n_dir)
    v = ca.SX.sym("v")
    z = ca.SX.sym("z", n_est)
    scale = ca.SX.sym("scale", n_est)
    base = ca.SX.sym("theta_base", n_theta)
    h = ca.SX.sym("h")
    t0 = ca.SX.sym("T0")
    use_t0 = ca.SX.sym("use_T0")
    entries = [base[i] for i in range(n_theta)]
    for j, i in enumerate(est_index):
        entries[i] = scale[j] * z[j]
    theta = ca.vertcat(*entries)
    # sensitivity directions: the scaled parameters, then (optionally) the initial temperature
    directions = ca.vertcat(z, t0) if initial_direction else z
    xa = ca.vertcat(x, ca.vec(sens))
    x_next = sma.rk4(x, v, theta, h)
    sens_next = ca.jacobian(x_next, x) @ sens + ca.jacobian(x_next, directions)
    y = sma.outputs(x, v, theta)
    dy = ca.jacobian(y, x) @ sens + ca.jacobian(y, directions)
    p = SMAModel.unpack(theta)
    temp0 = use_t0 * t0 + (1 - use_t0) * p["ambient_temperature"]
    # on the heating curve shifted by the bias load (exactly 1 − h+(T0) without one)
    x0 = ca.vertcat(temp0, SMAModel.heating_curve_fraction(temp0, p))
    xa0 = ca.vertcat(x0, ca.vec(ca.jacobian(x0, directions)))
    common = [v, z, scale, base]
    specs = {
        "step_sens": ([xa, *common, h], [ca.vertcat(x_next, ca.vec(sens_next))]),
        "step": ([x, *common, h], [x_next]),
        "output_sens": ([xa, *common], [ca.vertcat(y, ca.vec(dy))]),
        "output": ([x, *common], [y]),
        "initial": ([z, scale, base, t0, use_t0], [xa0]),
    }
    functions = {name: ca.Function(f"fit_{name}", inputs, outputs)
                 for name, (inputs, outputs) in specs.items()}
    if jit in (None, True):
        if find_c_compiler() is None:
            if jit is True:
                warnings.warn("jit requested but no C compiler (gcc) found: running "
                              "interpreted", stacklevel=3)
        else:
            try:
                # one build of the four per-sample ones, in parallel, cached on disk
                # across processes; the initial state (once per log and evaluation, its
                # loaded heating curve a bisection: most of the C) stays interpreted
                names = [name for name in functions if name != "initial"]
                built = compiled_many([functions[name] for name in names], cse=False)
                functions.update(zip(names, built, strict=True))
            except CompileError as err:
                # A compiler is there but failed (or was killed by a signal: the CLI's
                # interrupt watcher raises KeyboardInterrupt right after). Say so.
                warnings.warn(f"C compilation of the fit failed ({str(err)[:160]}): running "
                              "interpreted", stacklevel=3)
    _FUNCTION_CACHE[key] = functions
    return functions


class BufferedFunction:
    """A CasADi function evaluated on preallocated numpy buffers (``Function.buffer``).

    Converting large matrices between numpy and CasADi's DM costs far more than
    integrating a log (tens of ms for a 3000-sample trajectory with sensitivities,
    against well under a millisecond through bound buffers); this wrapper binds one
    contiguous array per input and output once and copies the arguments in.

    Parameters
    ----------
    function : casadi.Function
        Dense inputs and outputs.

    Notes
    -----
    Not thread-safe: one instance per thread (each problem builds its own).
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._in = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._out = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._shape = [(function.size1_out(i), function.size2_out(i))
                       for i in range(function.n_out())]
        self._buffer, self._evaluate = function.buffer()
        for i, a in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *args) -> np.ndarray:
        """Evaluate; the first output as a new ``(rows, columns)`` array.

        Parameters
        ----------
        *args : array_like
            One per input, any shape with the input's number of entries (column-major).

        Returns
        -------
        ndarray

        Raises
        ------
        RuntimeError
            The evaluation failed (non-zero return code).
        """
        for buf, a in zip(self._in, args, strict=True):
            buf[:] = np.ravel(np.asarray(a, dtype=float), order="F")
        self._evaluate()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"{self.function.name()}: evaluation failed")
        return self._out[0].reshape(self._shape[0], order="F").copy()


class SamplingGrid:
    """RK4 plan of one log: K equal steps per interval (fold) or a refined step list.

    Parameters
    ----------
    time : ndarray
        Sample times [s].
    max_step : float
        Largest RK4 step [s].

    Attributes
    ----------
    n : int
        Number of samples.
    dt : ndarray
        Sample intervals [s].
    mode : str
        ``"fold"`` (every interval takes ``k`` equal steps) or ``"steps"`` (a
        refined list of step lengths, when the intervals are too uneven).
    k : int
        RK4 steps per interval in ``"fold"`` mode (1 otherwise).
    """

    def __init__(self, time: np.ndarray, max_step: float):
        dt = np.diff(time)
        self.n = len(time)
        self.dt = dt
        interval, lengths, end = refine_grid(time, max_step)
        counts = np.diff(np.r_[-1, end])
        k = int(counts.max()) if len(counts) else 1
        if len(dt) and k * len(dt) <= 1.5 * len(lengths):
            self.mode, self.k = "fold", k
        else:
            self.mode, self.k = "steps", 1
            self._interval, self._lengths, self._end = interval, lengths, end
        self._cache: dict = {}

    def interval_function(self, step: ca.Function, tag: str) -> ca.Function:
        """``step`` folded ``k`` times over one sample interval (``"fold"`` mode only).

        Parameters
        ----------
        step : casadi.Function
            ``step(x, v, z, scale, base, h)``, e.g. ``model_functions(…)["step"]``.
        tag : str
            Name prefix of the function.

        Returns
        -------
        casadi.Function
            Same inputs, ``h`` the whole interval.
        """
        fold = step.fold(self.k)
        args = [ca.MX.sym(step.name_in(i), step.size_in(i)) for i in range(step.n_in())]
        xa, v, z, scale, base, h = args
        out = fold(xa, ca.repmat(v, 1, self.k), z, scale, base, ca.repmat(h / self.k, 1, self.k))
        return ca.Function(f"{tag}_interval", args, [out])

    def trajectory(self, step: ca.Function, output: ca.Function, tag: str) -> BufferedFunction:
        """Integration and outputs at every sample in one buffered function (``"fold"`` mode).

        Parameters
        ----------
        step : casadi.Function
            ``step`` or ``step_sens`` of :func:`model_functions`.
        output : casadi.Function
            The matching ``output`` or ``output_sens``.
        tag : str
            Cache key.

        Returns
        -------
        BufferedFunction
            ``f(xa0, voltage (1, n), z, scale, base, dt (1, n − 1))`` → outputs ``(rows, n)``.
        """
        key = ("trajectory", tag)
        if key in self._cache:
            return self._cache[key]
        shared = (id(step), id(output), self.n, self.k)
        if shared not in _TRAJECTORY_CACHE:
            acc = self.interval_function(step, tag).mapaccum(self.n - 1)
            xa0 = ca.MX.sym("xa0", step.size1_in(0))
            volt = ca.MX.sym("v", 1, self.n)
            z = ca.MX.sym("z", step.size_in(2))
            scale = ca.MX.sym("scale", step.size_in(3))
            base = ca.MX.sym("base", step.size_in(4))
            dt = ca.MX.sym("dt", 1, self.n - 1)
            states = ca.horzcat(xa0, acc(xa0, volt[:, :-1], z, scale, base, dt))
            y = output.map(self.n)(states, volt, z, scale, base)
            _TRAJECTORY_CACHE[shared] = (step, output, ca.Function(
                f"{tag}_trajectory", [xa0, volt, z, scale, base, dt], [y]))
        self._cache[key] = BufferedFunction(_TRAJECTORY_CACHE[shared][2])
        return self._cache[key]

    def trajectory_map(self, step: ca.Function, output: ca.Function, tag: str,
                       count: int) -> BufferedFunction:
        """:meth:`trajectory` mapped over ``count`` logs of this grid's shape, one thread each.

        Parameters
        ----------
        step, output : casadi.Function
            As :meth:`trajectory`.
        tag : str
            Cache key.
        count : int
            Logs evaluated together.

        Returns
        -------
        BufferedFunction
            ``f(xa0 (nx, count), voltage (1, n·count), z, scale, base, dt (1, (n − 1)·count))``
            → outputs ``(rows, n·count)``, the logs side by side.
        """
        key = ("map", tag, count)
        if key in self._cache:
            return self._cache[key]
        single = self.trajectory(step, output, tag).function
        shared = (id(single), count)
        if shared not in _TRAJECTORY_CACHE:
            _TRAJECTORY_CACHE[shared] = (single, None, single.map(
                f"{tag}_threads", "thread", count, [2, 3, 4], []))
        self._cache[key] = BufferedFunction(_TRAJECTORY_CACHE[shared][2])
        return self._cache[key]

    def _accumulator(self, step: ca.Function, tag: str) -> ca.Function:
        if tag not in self._cache:
            if self.mode == "fold":
                self._cache[tag] = self.interval_function(step, tag).mapaccum(self.n - 1)
            else:
                self._cache[tag] = step.mapaccum(len(self._lengths))
        return self._cache[tag]

    def integrate(self, step, tag, xa0, voltage, z, scale, base) -> np.ndarray:
        """States at every sample (columns), starting from ``xa0``.

        Parameters
        ----------
        step : casadi.Function
            ``step`` or ``step_sens`` of :func:`model_functions`.
        tag : str
            Cache key of the accumulated function (one per ``step``).
        xa0 : array_like
            Initial (augmented) state.
        voltage : ndarray
            Voltage at every sample [V] (held over the following interval).
        z, scale, base : ndarray
            Scaled estimates, their scales and the base parameter vector.

        Returns
        -------
        ndarray
            ``(len(xa0), n)``.
        """
        xa0 = np.asarray(xa0, dtype=float).ravel()
        if self.n == 1:
            return xa0[:, None]
        acc = self._accumulator(step, tag)
        if self.mode == "fold":
            traj = acc(xa0, voltage[None, :-1], z, scale, base, self.dt[None, :])
            traj = np.asarray(traj)
        else:
            traj = np.asarray(acc(xa0, voltage[self._interval][None, :], z, scale, base,
                                  self._lengths[None, :]))[:, self._end]
        return np.hstack([xa0[:, None], traj])

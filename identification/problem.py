"""The least-squares problem: residuals of logs and their exact Jacobian.

Single shooting over each whole log: the state is integrated along the log's
samples with exact forward sensitivities (:mod:`identification.integration`).

Unknowns ``u = (z, offsets)``: ``z`` the estimated canonical parameters divided by
their scale (so that ``z ≈ 1``), then one additive offset per experiment and
offset channel (CSV units, e.g. mm).

Initial state of every experiment: a given T0 (``FitSettings.initial_temperatures``
or the log's ``# initial_temperature_C:`` comment), else the temperature of the
first sample where ``temperature_C`` is measured, else the ambient temperature; the
martensite fraction on the major heating curve at that temperature, shifted by
the bias load (:meth:`~sma_casadi.model.SMAModel.heating_curve_fraction`;
ξ0 = 1 − h+(T0) without one), which is fully martensitic (ξ0 = 1) for a wire
starting cold.
With ``initial_temperature="estimate"`` (``"shared"``) the logs without a given T0
get one T0 unknown each (one for all), bounded by
``FitSettings.initial_temperature_bounds``.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import replace

import numpy as np

from sma_casadi.data import ExperimentLog
from sma_casadi.model import OUTPUT_NAMES
from sma_casadi.parameters import ParameterError, Parameters
from sma_casadi.stepsize import check_voltage

from .initial_state import REST_TOLERANCE, baseline_length, log_initial_temperature, starts_at_rest
from .inputs import (
    ExperimentData,
    FitInputError,
    fitted_channels,
    parse_names,
    prepare_experiments,
    search_bounds,
)
from .integration import SamplingGrid, model_functions
from .noise import data_noise
from .settings import FitSettings
from .stepchoice import auto_max_step

__all__ = ["FitProblem", "ExperimentData", "FitInputError", "parse_names",
           "log_initial_temperature", "baseline_length", "starts_at_rest"]


class FitProblem:
    """Weighted least-squares problem of a multi-experiment fit.

    Parameters
    ----------
    logs : list of ExperimentLog
        Experiments to fit (each with at least one fitted channel measured).
    estimate : list of str
        Canonical names of the estimated parameters (order kept).
    base : Parameters
        Values of the fixed parameters and start of the estimated ones.
    settings : FitSettings
        Channels, noise, offsets, bounds, model settings (see :class:`FitSettings`).

    Attributes
    ----------
    settings : FitSettings
        The settings given.
    base : Parameters
        The base parameter set.
    estimate : list of str
        Estimated parameter names.
    est_index : tuple of int
        Their indices in the full parameter vector θ.
    base_vector : ndarray
        θ of ``base``.
    channels : list of str
        Fitted channels, in :data:`~sma_casadi.data.MEASUREMENT_COLUMNS` order.
    logs : list of ExperimentLog
        The logs given.
    experiments : list of ExperimentData
        The logs prepared for fitting (unique names).
    offset_keys : list of (str, str)
        ``(experiment name, channel)`` of each offset unknown.
    fit_initial : bool
        Whether some initial temperature is an unknown.
    t0_slots : list of int or None
        Per experiment, the index of its T0 unknown (``None``: T0 given or first sample).
    layout : list of (int, str, slice)
        ``(experiment index, channel, slice of the residual vector)``.
    n_residuals : int
        Length of the residual vector.
    lower, upper : ndarray
        Bounds of the unknowns ``u`` (scaled parameters, then offsets, then T0s).
    scale : ndarray
        Scale of each estimated parameter (value = scale · z).
    bounds : dict of str to (float, float)
        Bounds of each estimated parameter (canonical units).
    model_settings : ModelSettings
        Numerical settings of the model (:meth:`FitSettings.model_settings`).
    max_step : float
        Largest RK4 step [s].
    functions : dict of str to casadi.Function
        The model functions (:func:`~identification.integration.model_functions`).
    grids : list of SamplingGrid
        RK4 plan of each experiment.
    n_evaluations, n_jacobians : int
        Counters of residual and Jacobian evaluations.

    Raises
    ------
    FitInputError
        If no parameter is estimated or a name is unknown,
        ``settings.initial_temperature`` is not ``first``, ``estimate`` or ``shared``,
        or the RK4 step is not positive.
    """

    def __init__(self, logs: list[ExperimentLog], estimate: list[str], base: Parameters,
                 settings: FitSettings):
        self.settings = settings
        self.base = base
        self.logs = list(logs)
        names = Parameters.names()
        unknown = [n for n in estimate if n not in names]
        if unknown:
            raise FitInputError(f"--estimate: unknown parameter name(s) {', '.join(unknown)}; "
                                f"known: {', '.join(names)}")
        if not estimate:
            raise FitInputError("--estimate: give at least one parameter to estimate")
        self.estimate = list(estimate)
        self.est_index = tuple(names.index(n) for n in self.estimate)
        self.base_vector = np.asarray(base.to_vector(), dtype=float)
        if settings.initial_temperature not in ("first", "estimate", "shared"):
            raise FitInputError("initial_temperature must be 'first', 'estimate' or 'shared', "
                                f"got {settings.initial_temperature!r}")
        self._setup_channels(logs)
        self._setup_initial(logs)
        self._setup_bounds()
        # The real-wire terms only when the base has them or the fit estimates them.
        self.model_settings = settings.model_settings().for_parameters(base, self.estimate)
        if settings.automatic_step:
            self.model_settings = replace(self.model_settings, max_step=auto_max_step(
                base, [e.time for e in self.experiments],
                [e.voltage for e in self.experiments]))
        self.max_step = self.model_settings.max_step
        if not self.max_step > 0:
            raise FitInputError(f"max_step must be positive, got {self.max_step}")
        self.functions = model_functions(self.est_index, self.model_settings, settings.jit,
                                         self.fit_initial)
        self.grids = [SamplingGrid(e.time, self.max_step) for e in self.experiments]
        self._map_cache: dict = {}
        self.n_evaluations = 0
        self.n_jacobians = 0

    # -- set-up ------------------------------------------------------------------------------
    def _setup_channels(self, logs):
        self.channels = fitted_channels(logs, self.settings)
        self.experiments = prepare_experiments(logs, self.channels)
        for log in logs:   # the fixed RK4 step is stable only below the melting bound
            if len(log.voltage):
                check_voltage(self.base, float(np.max(np.abs(log.voltage))),
                              f"{log.path}: column voltage_V")
        channels = self.channels
        self.offset_keys = [(e.name, c) for e in self.experiments for c in self.settings.offsets
                            if c in e.measured]
        # residual layout: (experiment index, channel, slice)
        self.layout = []
        start = 0
        for i, e in enumerate(self.experiments):
            for c in channels:
                if c in e.measured:
                    n = len(e.measured[c][0])
                    self.layout.append((i, c, slice(start, start + n)))
                    start += n
        self.n_residuals = start

    def _setup_initial(self, logs):
        """Given T0s (settings, then the logs' comments) and the slots of estimated ones."""
        given = dict(self.settings.initial_temperatures)
        names = [e.name for e in self.experiments]
        unknown = [n for n in given if n not in names]
        if unknown:
            raise FitInputError(f"--initial-temperature: no log named {', '.join(unknown)} "
                                f"(logs: {', '.join(names)})")
        self.t0_given = []
        for e, log in zip(self.experiments, logs, strict=True):
            value, source = given.get(e.name), "given"
            if value is None:
                value, source = log_initial_temperature(log), "comment"
            if value is not None and not (math.isfinite(value) and -100.0 < value < 1300.0):
                raise FitInputError(f"{log.path}: initial temperature {value!r} °C is not a "
                                    "temperature")
            self.t0_given.append(None if value is None else (float(value), source))
        mode = self.settings.initial_temperature
        self.t0_slots = [None] * len(self.experiments)
        free = [i for i, g in enumerate(self.t0_given) if g is None]
        if mode == "estimate":
            for k, i in enumerate(free):
                self.t0_slots[i] = k
        elif mode == "shared" and free:
            for i in free:
                self.t0_slots[i] = 0
        self.fit_initial = any(s is not None for s in self.t0_slots)
        amb = self.base.ambient_temperature
        bounds = self.settings.initial_temperature_bounds or (amb - 5.0, amb + 60.0)
        lo, hi = float(bounds[0]), float(bounds[1])
        if not lo < hi:
            raise FitInputError(f"--initial-temperature-bounds: {lo:g}:{hi:g} is empty")
        self.t0_bounds = (lo, hi)
        self.rest = [starts_at_rest(log) for log in logs]

    def _setup_bounds(self):
        self.scale, lo, hi, self.bounds = search_bounds(self.estimate, self.base,
                                                        self.settings.bounds)
        n_off = len(self.offset_keys)
        self.lower = np.r_[lo, np.full(n_off, -np.inf), np.full(self.n_initial, self.t0_bounds[0])]
        self.upper = np.r_[hi, np.full(n_off, np.inf), np.full(self.n_initial, self.t0_bounds[1])]

    # -- unknowns ----------------------------------------------------------------------------
    @property
    def n_z(self) -> int:
        """Number of estimated canonical parameters."""
        return len(self.estimate)

    @property
    def n_initial(self) -> int:
        """Number of estimated initial temperatures (per log without a given T0, one, or none)."""
        slots = [s for s in self.t0_slots if s is not None]
        return max(slots) + 1 if slots else 0

    @property
    def n_unknowns(self) -> int:
        """Number of unknowns (parameters, offsets, initial temperatures)."""
        return self.n_z + len(self.offset_keys) + self.n_initial

    def initial_guess(self, index: int) -> float:
        """T0 of an experiment without estimation: given, else first measured, else ambient.

        Parameters
        ----------
        index : int
            Experiment index.

        Returns
        -------
        float
            T0 [°C].
        """
        t0, _ = self.fixed_initial_temperature(index)
        return self.base.ambient_temperature if t0 is None else t0

    def fixed_initial_temperature(self, index: int) -> tuple:
        """T0 of an experiment when it is not estimated, and where it comes from.

        The one order of the rule: given (option or the log's comment), else the
        first measured temperature, else ``(None, "ambient")`` (the model's ambient,
        estimated or not, is then T0).

        Parameters
        ----------
        index : int
            Experiment index.

        Returns
        -------
        (float or None, str)
            Source ``given``, ``comment``, ``first sample`` or ``ambient``.
        """
        if self.t0_given[index] is not None:
            return self.t0_given[index]
        t0 = self.experiments[index].initial_temperature
        return (None, "ambient") if t0 is None else (t0, "first sample")

    def initial_temperature_used(self, index: int, u=None) -> tuple:
        """T0 of an experiment in the fit: its unknown when estimated, else the fixed rule.

        Parameters
        ----------
        index : int
            Experiment index.
        u : ndarray or casadi.MX, optional
            Unknowns (needed when this experiment's T0 is estimated; symbolic allowed).

        Returns
        -------
        (float or casadi.MX or None, str)
            Value (None: the model's ambient) and source (``estimated`` or as
            :meth:`fixed_initial_temperature`).
        """
        slot = self.t0_slots[index]
        if slot is None:
            return self.fixed_initial_temperature(index)
        return u[self.n_z + len(self.offset_keys) + slot], "estimated"

    def initial_start(self) -> np.ndarray:
        """Start values of the T0 unknowns (the first experiment's guess of each, in bounds).

        Returns
        -------
        ndarray
            ``(n_initial,)`` [°C].
        """
        start = np.zeros(self.n_initial)
        for i in reversed(range(len(self.experiments))):
            if self.t0_slots[i] is not None:
                start[self.t0_slots[i]] = self.initial_guess(i)
        return np.clip(start, *self.t0_bounds)

    def initial_slots(self) -> dict:
        """``{experiment: index of its T0 unknown}`` for the estimated ones.

        Returns
        -------
        dict of str to int
        """
        return {e.name: s for e, s in zip(self.experiments, self.t0_slots, strict=True)
                if s is not None}

    def initial_temperatures(self, u) -> dict:
        """``{experiment: T0}`` estimated (empty unless T0 is estimated).

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        dict of str to float
        """
        first = self.n_z + len(self.offset_keys)
        return {name: float(u[first + s]) for name, s in self.initial_slots().items()}

    def initial_temperature_report(self, u) -> list:
        """Per experiment, ``(T0 used [°C], source)``.

        Sources: ``estimated``, ``given`` (option), ``comment`` (the log's
        ``# initial_temperature_C:``), ``first sample`` (temperature_C), ``ambient``.

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        list of (float, str)
        """
        out = []
        ambient = None
        for i in range(len(self.experiments)):
            t0, source = self.initial_temperature_used(i, u)
            if t0 is None:  # the model's ambient: the fitted one when it is estimated
                ambient = ambient if ambient is not None else (
                    self.parameters(u).ambient_temperature if "ambient_temperature"
                    in self.estimate else self.base.ambient_temperature)
                t0 = ambient
            out.append((float(t0), source))
        return out

    def initial_state_warnings(self, u) -> list[str]:
        """Warnings for logs that start at rest but got an estimated T0 far from ambient.

        Parameters
        ----------
        u : ndarray
            Unknowns at the optimum.

        Returns
        -------
        list of str
        """
        amb = float(self.parameters(u).ambient_temperature)
        out = []
        for (t0, source), e, rest in zip(self.initial_temperature_report(u), self.experiments,
                                         self.rest, strict=True):
            if source == "estimated" and rest and abs(t0 - amb) > REST_TOLERANCE:
                out.append(f"{e.name} starts at rest (0 V and a steady position over its first "
                           f"samples) but its estimated T0 = {t0:.4g} °C is {t0 - amb:+.3g} °C "
                           f"from the ambient {amb:.4g} °C: a wire at rest is near ambient; "
                           "give T0 (# initial_temperature_C: comment or --initial-temperature "
                           "LOG=T) or narrow --initial-temperature-bounds")
        return out

    def start_vector(self, values: dict | None = None) -> np.ndarray:
        """Unknowns for the base values (or ``values``), offsets from a linear fit to them.

        Parameters
        ----------
        values : dict of str to float, optional
            Values of estimated parameters replacing the base ones.

        Returns
        -------
        ndarray
            ``u``.
        """
        z = np.asarray([(values or {}).get(n, getattr(self.base, n)) for n in self.estimate])
        u = np.r_[z / self.scale, np.zeros(len(self.offset_keys)), self.initial_start()]
        if self.offset_keys:
            u = self.best_offsets(u)
        return u

    def theta(self, u) -> np.ndarray:
        """Full parameter vector θ for the unknowns ``u``.

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        ndarray
        """
        theta = self.base_vector.copy()
        theta[list(self.est_index)] = self.scale * np.asarray(u[: self.n_z])
        return theta

    def parameters(self, u) -> Parameters:
        """The :class:`Parameters` of the unknowns ``u``.

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        Parameters
        """
        return Parameters.from_vector(self.theta(u))

    def is_valid(self, u) -> bool:
        """Whether ``u`` gives a physically valid parameter set (μ+ > μ−, positive σ, …).

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        bool
        """
        if not np.all(np.isfinite(u)):
            return False
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.parameters(u).validate()
        except ParameterError:
            return False
        return True

    def offsets(self, u) -> dict:
        """``{(experiment, channel): offset}`` of the unknowns ``u``.

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        dict of (str, str) to float
        """
        n_off = len(self.offset_keys)
        return dict(zip(self.offset_keys, np.asarray(u[self.n_z:self.n_z + n_off]).tolist(),
                        strict=True))

    # -- evaluation ----------------------------------------------------------------------------
    def _args(self, u):
        return (np.asarray(u[: self.n_z], float), self.scale, self.base_vector)

    def _initial(self, e: ExperimentData, z, scale, base, u=None):
        t0, source = self.initial_temperature_used(self.experiments.index(e), u)
        t0 = float(t0) if source == "estimated" else t0
        return np.asarray(self.functions["initial"](z, scale, base, 0.0 if t0 is None else t0,
                                                    0.0 if t0 is None else 1.0)).ravel()

    def outputs(self, u, index: int, sensitivities: bool = False) -> np.ndarray:
        """Model outputs of experiment ``index`` at its samples (rows :data:`OUTPUT_NAMES`).

        Parameters
        ----------
        u : ndarray
            Unknowns.
        index : int
            Experiment index.
        sensitivities : bool
            Also return the sensitivities: rows ``5 + 5 j + k`` hold ∂y_k/∂z_j
            (then ∂y_k/∂T0 when the initial temperature is estimated).

        Returns
        -------
        ndarray
            ``(5, n)``, or ``(5 (1 + n_directions), n)`` with ``sensitivities``.
        """
        z, scale, base = self._args(u)
        e, grid = self.experiments[index], self.grids[index]
        xa0 = self._initial(e, z, scale, base, u)
        if grid.mode == "fold" and grid.n > 1:
            # integration and outputs in one call on bound numpy buffers (no DM conversion)
            names = ("step_sens", "output_sens", "sens") if sensitivities else (
                "step", "output", "plain")
            fn = grid.trajectory(self.functions[names[0]], self.functions[names[1]], names[2])
            return fn(xa0 if sensitivities else xa0[:2], e.voltage, z, scale, base, grid.dt)
        if sensitivities:
            states = grid.integrate(self.functions["step_sens"], "sens", xa0, e.voltage, z, scale,
                                    base)
            out = self.functions["output_sens"].map(grid.n)
        else:
            states = grid.integrate(self.functions["step"], "plain", xa0[:2], e.voltage, z,
                                    scale, base)
            out = self.functions["output"].map(grid.n)
        return np.asarray(out(states, e.voltage[None, :], z, scale, base))

    def _grouped_outputs(self, u, sensitivities: bool) -> dict:
        """Outputs of experiments sharing a sampling grid shape, evaluated together.

        Experiments whose grids have the same samples and RK4 steps per interval are
        integrated by one CasADi ``map`` with ``"thread"`` parallelization (one thread
        per experiment, at most ``FitSettings.threads``); the others are left to
        :meth:`outputs`. Same arithmetic, so the same numbers either way.
        """
        threads = self.settings.threads or os.cpu_count() or 1
        if threads < 2:
            return {}
        groups: dict = {}
        for i, grid in enumerate(self.grids):
            if grid.mode == "fold" and grid.n > 1:
                groups.setdefault((grid.n, grid.k), []).append(i)
        names = ("step_sens", "output_sens", "sens") if sensitivities else (
            "step", "output", "plain")
        z, scale, base = self._args(u)
        out = {}
        for (n, _), members in groups.items():
            for start in range(0, len(members), threads):
                chunk = members[start:start + threads]
                if len(chunk) < 2:
                    continue
                fn = self._mapped(chunk, names)
                xa0 = np.column_stack([self._initial(self.experiments[i], z, scale, base, u)
                                       [: None if sensitivities else 2] for i in chunk])
                volt = np.concatenate([self.experiments[i].voltage for i in chunk])
                dt = np.concatenate([self.grids[i].dt for i in chunk])
                y = fn(xa0, volt, z, scale, base, dt)
                for k, i in enumerate(chunk):
                    out[i] = y[:, k * n:(k + 1) * n]
        return out

    def _mapped(self, chunk: list, names: tuple):
        """The buffered threaded map of the trajectory over the experiments ``chunk``."""
        key = (names[2], tuple(chunk))
        if key not in self._map_cache:
            self._map_cache[key] = self.grids[chunk[0]].trajectory_map(
                self.functions[names[0]], self.functions[names[1]], names[2], len(chunk))
        return self._map_cache[key]

    def raw_residuals(self, u, jacobian: bool = False):
        """Unweighted residuals model − measurement (and their Jacobian w.r.t. ``u``).

        Parameters
        ----------
        u : ndarray
            Unknowns.
        jacobian : bool
            Also return the Jacobian.

        Returns
        -------
        r : ndarray
            Stacked as :attr:`layout`.
        J : ndarray, optional
            ``(n_residuals, n_unknowns)``, only with ``jacobian``.
        """
        self.n_evaluations += 1
        self.n_jacobians += int(jacobian)
        r = np.empty(self.n_residuals)
        jac = np.zeros((self.n_residuals, self.n_unknowns)) if jacobian else None
        offsets = self.offsets(u)
        cache = self._grouped_outputs(u, jacobian)
        for i, channel, sl in self.layout:
            if i not in cache:
                cache[i] = self.outputs(u, i, sensitivities=jacobian)
            out = cache[i]
            e = self.experiments[i]
            idx, values = e.measured[channel]
            row = OUTPUT_NAMES.index(channel)
            key = (e.name, channel)
            r[sl] = out[row, idx] + offsets.get(key, 0.0) - values
            if jacobian:
                rows = 5 + 5 * np.arange(self.n_z) + row
                jac[sl, : self.n_z] = out[np.ix_(rows, idx)].T
                if self.t0_slots[i] is not None:
                    jac[sl, self.n_z + len(self.offset_keys) + self.t0_slots[i]] = out[
                        5 + 5 * self.n_z + row, idx]
                if key in offsets:
                    jac[sl, self.n_z + self.offset_keys.index(key)] = 1.0
        return (r, jac) if jacobian else r

    def weights(self, sigma: dict) -> np.ndarray:
        """1/σ of each residual for the per-channel noise ``sigma``.

        Parameters
        ----------
        sigma : dict of str to float
            Noise std per fitted channel.

        Returns
        -------
        ndarray
            ``(n_residuals,)``.
        """
        w = np.empty(self.n_residuals)
        for _, channel, sl in self.layout:
            w[sl] = 1.0 / sigma[channel]
        return w

    def channel_rmse(self, r) -> dict:
        """Root-mean-square of the unweighted residuals ``r`` per channel.

        Parameters
        ----------
        r : ndarray
            Unweighted residuals (:meth:`raw_residuals`).

        Returns
        -------
        dict of str to float
        """
        out = {}
        for c in self.channels:
            parts = [r[sl] for _, ch, sl in self.layout if ch == c]
            if parts:
                out[c] = float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))
        return out

    def channel_counts(self) -> dict:
        """Number of measured samples per fitted channel.

        Returns
        -------
        dict of str to int
        """
        counts = dict.fromkeys(self.channels, 0)
        for _, c, sl in self.layout:
            counts[c] += sl.stop - sl.start
        return counts

    def best_offsets(self, u) -> np.ndarray:
        """``u`` with every offset set to the mean residual (its least-squares value).

        Parameters
        ----------
        u : ndarray
            Unknowns.

        Returns
        -------
        ndarray
            A copy of ``u``.
        """
        u = np.array(u, dtype=float)
        if not self.offset_keys:
            return u
        u[self.n_z:self.n_z + len(self.offset_keys)] = 0.0
        r = self.raw_residuals(u)
        for k, (name, channel) in enumerate(self.offset_keys):
            for i, c, sl in self.layout:
                if c == channel and self.experiments[i].name == name:
                    res = r[sl]
                    u[self.n_z + k] = -float(np.mean(res)) if np.all(np.isfinite(res)) else 0.0
        return u

    def data_noise(self) -> dict:
        """Noise of each channel from the data alone (:func:`~identification.noise.data_noise`).

        Returns
        -------
        dict of str to float
        """
        return data_noise(self.experiments, self.channels)


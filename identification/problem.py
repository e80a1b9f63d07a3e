"""The least-squares problem: weighted residuals of logs and their exact Jacobian.

Single shooting over each whole log: the state is integrated with fixed-step
RK4 (the model's :meth:`~sma_casadi.model.SMAModel.rk4`) accumulated with
CasADi's ``mapaccum``, and the state sensitivities ∂x/∂z are propagated with it
(forward mode, exact derivatives of the discretised model, no finite differences).

Unknowns ``u = (z, offsets)``: ``z`` the estimated canonical parameters divided by
their scale (so that ``z ≈ 1``), then one additive offset per experiment and
offset channel (CSV units, e.g. mm).

Initial state of every experiment: the temperature of the first sample where
``temperature_C`` is measured, else the ambient temperature; the martensite
fraction on the major heating curve at that temperature, ξ0 = 1 − h+(T0), which
is fully martensitic (ξ0 = 1) for a wire starting cold.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from sma_casadi.compile import jit_options
from sma_casadi.data import MEASUREMENT_COLUMNS, ExperimentLog
from sma_casadi.errors import InputError
from sma_casadi.hysteresis import austenite_curve
from sma_casadi.model import OUTPUT_NAMES, ModelSettings, SMAModel
from sma_casadi.parameters import ParameterError, Parameters
from sma_casadi.simulator import refine_grid

from .settings import OFFSET_CHANNELS, FitSettings, default_bounds, typical_scale

__all__ = ["FitProblem", "ExperimentData", "FitInputError", "parse_names"]


class FitInputError(InputError):
    """Bad fit input (names, channels, bounds); the message is one line."""


def parse_names(text, what: str = "--estimate") -> list[str]:
    """Split ``"h0,h2, mu_plus"`` (or a list of such strings) into names, keeping order.

    Parameters
    ----------
    text : str or iterable of str
    what : str
        Option name used in error messages.

    Returns
    -------
    list of str
    """
    items = [text] if isinstance(text, str) else list(text)
    names: list[str] = []
    for item in items:
        for name in str(item).split(","):
            name = name.strip()
            if name and name not in names:
                names.append(name)
    if not names:
        raise FitInputError(f"{what}: no names given")
    return names


@dataclass
class ExperimentData:
    """One log prepared for fitting.

    Attributes
    ----------
    name : str
        Label (file stem).
    time, voltage : ndarray
        Sample times [s] and heating-equivalent voltage [V].
    measured : dict of str to (ndarray, ndarray)
        Per fitted channel, the sample indices where it is measured and the values.
    initial_temperature : float or None
        First measured temperature, used as T0 (else the ambient is used).
    """

    name: str
    time: np.ndarray
    voltage: np.ndarray
    measured: dict
    initial_temperature: float | None


# ---------------------------------------------------------------------------
# Symbolic functions (built once per estimated set and process, optionally compiled)

_FUNCTION_CACHE: dict = {}


def _symbolic_functions(est_index: tuple[int, ...], smoothing: float, jit: bool | None,
                        initial_direction: bool = False):
    key = (est_index, smoothing, jit, initial_direction)
    if key in _FUNCTION_CACHE:
        return _FUNCTION_CACHE[key]
    model = SMAModel(ModelSettings(switch_smoothing=smoothing))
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
    x_next = model.rk4(x, v, theta, h)
    sens_next = ca.jacobian(x_next, x) @ sens + ca.jacobian(x_next, directions)
    y = model.outputs(x, v, theta)
    dy = ca.jacobian(y, x) @ sens + ca.jacobian(y, directions)
    p = SMAModel.unpack(theta)
    temp0 = use_t0 * t0 + (1 - use_t0) * p["ambient_temperature"]
    x0 = ca.vertcat(temp0, 1.0 - austenite_curve(temp0, p["mu_plus"], p["sigma_plus"]))
    xa0 = ca.vertcat(x0, ca.vec(ca.jacobian(x0, directions)))
    common = [v, z, scale, base]
    specs = {
        "step_sens": ([xa, *common, h], [ca.vertcat(x_next, ca.vec(sens_next))]),
        "step": ([x, *common, h], [x_next]),
        "output_sens": ([xa, *common], [ca.vertcat(y, ca.vec(dy))]),
        "output": ([x, *common], [y]),
        "initial": ([z, scale, base, t0, use_t0], [xa0]),
    }
    options = jit_options() if jit in (None, True) else None
    if jit is True and options is None:
        warnings.warn("jit requested but no C compiler (gcc) found: running interpreted",
                      stacklevel=3)
    functions = {}
    for name, (inputs, outputs) in specs.items():
        built = None
        if options is not None:
            try:
                built = ca.Function(f"fit_{name}", inputs, outputs, options)
            except RuntimeError:
                options = None
        functions[name] = built or ca.Function(f"fit_{name}", inputs, outputs)
    _FUNCTION_CACHE[key] = functions
    return functions


class _Grid:
    """RK4 plan of one experiment: K equal steps per interval (fold) or a refined step list."""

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
            self.interval, self.lengths, self.end = interval, lengths, end
        self._cache: dict = {}

    def accumulator(self, step: ca.Function, tag: str) -> ca.Function:
        if tag not in self._cache:
            if self.mode == "fold":
                fold = step.fold(self.k)
                args = [ca.MX.sym(step.name_in(i), step.size_in(i)) for i in range(step.n_in())]
                xa, v, z, scale, base, h = args
                out = fold(xa, ca.repmat(v, 1, self.k), z, scale, base,
                           ca.repmat(h / self.k, 1, self.k))
                interval = ca.Function(f"{tag}_interval", args, [out])
                self._cache[tag] = interval.mapaccum(self.n - 1)
            else:
                self._cache[tag] = step.mapaccum(len(self.lengths))
        return self._cache[tag]

    def integrate(self, step, tag, xa0, voltage, z, scale, base):
        """States at every sample (columns), starting from ``xa0``."""
        xa0 = np.asarray(xa0, dtype=float).ravel()
        if self.n == 1:
            return xa0[:, None]
        acc = self.accumulator(step, tag)
        if self.mode == "fold":
            traj = acc(xa0, voltage[None, :-1], z, scale, base, self.dt[None, :])
            traj = np.asarray(traj)
        else:
            traj = np.asarray(acc(xa0, voltage[self.interval][None, :], z, scale, base,
                                  self.lengths[None, :]))[:, self.end]
        return np.hstack([xa0[:, None], traj])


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

    Attributes
    ----------
    estimate : list of str
    channels : list of str
        Fitted channels, in :data:`~sma_casadi.data.MEASUREMENT_COLUMNS` order.
    offset_keys : list of (str, str)
        ``(experiment name, channel)`` of each offset unknown.
    lower, upper : ndarray
        Bounds of the unknowns ``u`` (scaled parameters, then offsets).
    scale : ndarray
        Scale of each estimated parameter (value = scale · z).
    """

    def __init__(self, logs: list[ExperimentLog], estimate: list[str], base: Parameters,
                 settings: FitSettings):
        self.settings = settings
        self.base = base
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
        if settings.initial_temperature not in ("first", "estimate"):
            raise FitInputError("initial_temperature must be 'first' or 'estimate', got "
                                f"{settings.initial_temperature!r}")
        self.fit_initial = settings.initial_temperature == "estimate"
        self._setup_channels(logs)
        self._setup_bounds()
        model_defaults = ModelSettings()
        self.max_step = settings.max_step or model_defaults.max_step
        if not self.max_step > 0:
            raise FitInputError(f"max_step must be positive, got {self.max_step}")
        smoothing = settings.switch_smoothing or model_defaults.switch_smoothing
        self.functions = _symbolic_functions(self.est_index, smoothing, settings.jit,
                                             self.fit_initial)
        self.grids = [_Grid(e.time, self.max_step) for e in self.experiments]
        self.n_evaluations = 0
        self.n_jacobians = 0

    # -- set-up ------------------------------------------------------------------------------
    def _setup_channels(self, logs):
        if not logs:
            raise FitInputError("no experiment log given")
        present = [c for c in MEASUREMENT_COLUMNS
                   if any(c in lg.channels and np.isfinite(lg.channels[c]).any() for lg in logs)]
        requested = self.settings.channels
        if requested:
            bad = [c for c in requested if c not in MEASUREMENT_COLUMNS]
            if bad:
                raise FitInputError(f"--channels: unknown channel(s) {', '.join(bad)}; "
                                    f"known: {', '.join(MEASUREMENT_COLUMNS)}")
            missing = [c for c in requested if c not in present]
            if missing:
                raise FitInputError(f"--channels: {', '.join(missing)} not measured in any log")
            channels = [c for c in MEASUREMENT_COLUMNS if c in requested]
        else:
            channels = present
        if not channels:
            raise FitInputError(f"{logs[0].path}: no measured channel in any log: need one of "
                                + ", ".join(MEASUREMENT_COLUMNS))
        for name in self.settings.sigma:
            if name not in channels:
                raise FitInputError(f"--sigma: {name} is not a fitted channel "
                                    f"({', '.join(channels)})")
            if not (self.settings.sigma[name] > 0 and math.isfinite(self.settings.sigma[name])):
                raise FitInputError(f"--sigma {name}: must be a positive number")
        for name in self.settings.offsets:
            if name not in OFFSET_CHANNELS:
                raise FitInputError(f"--offsets: unknown channel {name!r}; "
                                    f"choose from {', '.join(OFFSET_CHANNELS)}")
            if name not in channels:
                raise FitInputError(f"--offsets: {name} is not a fitted channel")
        self.channels = channels
        self.experiments: list[ExperimentData] = []
        seen = {}
        for log in logs:
            measured = {}
            for c in channels:
                values = log.channels.get(c)
                if values is None:
                    continue
                idx = np.flatnonzero(np.isfinite(values))
                if len(idx):
                    measured[c] = (idx, np.asarray(values, dtype=float)[idx])
            if not measured:
                raise FitInputError(f"{log.path}: no measured channel among "
                                    f"{', '.join(channels)}")
            temp = log.channels.get("temperature_C")
            t0 = None
            if temp is not None and np.isfinite(temp).any():
                t0 = float(temp[np.flatnonzero(np.isfinite(temp))[0]])
            name = log.name
            if name in seen:
                seen[name] += 1
                name = f"{name}#{seen[name]}"
            else:
                seen[name] = 1
            self.experiments.append(ExperimentData(name=name, time=np.asarray(log.time, float),
                                                   voltage=np.asarray(log.voltage, float),
                                                   measured=measured, initial_temperature=t0))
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

    def _setup_bounds(self):
        bounds = dict(self.settings.bounds)
        extra = [n for n in bounds if n not in self.estimate]
        if extra:
            raise FitInputError(f"--bounds: {', '.join(extra)} not estimated (add to --estimate)")
        lo, hi, scale = [], [], []
        for name in self.estimate:
            start = getattr(self.base, name)
            b = bounds.get(name, default_bounds(name, start))
            b = (float(b[0]), float(b[1]))
            if not b[0] < b[1]:
                raise FitInputError(f"--bounds {name}: lower bound {b[0]:g} must be below the "
                                    f"upper bound {b[1]:g}")
            if not b[0] <= start <= b[1]:
                raise FitInputError(f"--bounds {name}: [{b[0]:g}, {b[1]:g}] excludes the start "
                                    f"value {start:g}")
            s = typical_scale(start, b)
            scale.append(s)
            lo.append(b[0] / s)
            hi.append(b[1] / s)
        n_nuisance = len(self.offset_keys) + self.n_initial
        self.scale = np.asarray(scale)
        self.lower = np.r_[lo, np.full(n_nuisance, -np.inf)]
        self.upper = np.r_[hi, np.full(n_nuisance, np.inf)]
        self.bounds = {n: (lo[j] * scale[j], hi[j] * scale[j]) for j, n in enumerate(self.estimate)}

    # -- unknowns ----------------------------------------------------------------------------
    @property
    def n_z(self) -> int:
        """Number of estimated canonical parameters."""
        return len(self.estimate)

    @property
    def n_initial(self) -> int:
        """Number of estimated initial temperatures (one per experiment, or none)."""
        return len(self.experiments) if self.fit_initial else 0

    @property
    def n_unknowns(self) -> int:
        """Number of unknowns (parameters, offsets, initial temperatures)."""
        return self.n_z + len(self.offset_keys) + self.n_initial

    def initial_guess(self, index: int) -> float:
        """First measured temperature of an experiment, else the (base) ambient."""
        t0 = self.experiments[index].initial_temperature
        return self.base.ambient_temperature if t0 is None else t0

    def initial_temperatures(self, u) -> dict:
        """``{experiment: T0}`` estimated (empty unless ``initial_temperature="estimate"``)."""
        first = self.n_z + len(self.offset_keys)
        return {e.name: float(u[first + i]) for i, e in enumerate(self.experiments)
                if self.fit_initial}

    def start_vector(self, values: dict | None = None) -> np.ndarray:
        """Unknowns for the base values (or ``values``), offsets from a linear fit to them."""
        z = np.asarray([(values or {}).get(n, getattr(self.base, n)) for n in self.estimate])
        u = np.r_[z / self.scale, np.zeros(len(self.offset_keys)),
                  [self.initial_guess(i) for i in range(self.n_initial)]]
        if self.offset_keys:
            u = self.best_offsets(u)
        return u

    def theta(self, u) -> np.ndarray:
        """Full parameter vector θ for the unknowns ``u``."""
        theta = self.base_vector.copy()
        theta[list(self.est_index)] = self.scale * np.asarray(u[: self.n_z])
        return theta

    def parameters(self, u) -> Parameters:
        """The :class:`Parameters` of the unknowns ``u``."""
        return Parameters.from_vector(self.theta(u))

    def is_valid(self, u) -> bool:
        """Whether ``u`` gives a physically valid parameter set (μ+ > μ−, positive σ, …)."""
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
        """``{(experiment, channel): offset}`` of the unknowns ``u``."""
        n_off = len(self.offset_keys)
        return dict(zip(self.offset_keys, np.asarray(u[self.n_z:self.n_z + n_off]).tolist(),
                        strict=True))

    # -- evaluation ----------------------------------------------------------------------------
    def _args(self, u):
        return (np.asarray(u[: self.n_z], float), self.scale, self.base_vector)

    def _initial(self, e: ExperimentData, z, scale, base, u=None):
        t0 = e.initial_temperature
        if self.fit_initial:
            t0 = float(u[self.n_z + len(self.offset_keys) + self.experiments.index(e)])
        return np.asarray(self.functions["initial"](z, scale, base, 0.0 if t0 is None else t0,
                                                    0.0 if t0 is None else 1.0)).ravel()

    def outputs(self, u, index: int, sensitivities: bool = False) -> np.ndarray:
        """Model outputs of experiment ``index`` at its samples (rows :data:`OUTPUT_NAMES`).

        With ``sensitivities``, the rows ``5 + 5 j + k`` hold ∂y_k/∂z_j.
        """
        z, scale, base = self._args(u)
        e, grid = self.experiments[index], self.grids[index]
        xa0 = self._initial(e, z, scale, base, u)
        if sensitivities:
            states = grid.integrate(self.functions["step_sens"], "sens", xa0, e.voltage, z, scale,
                                    base)
            out = self.functions["output_sens"].map(grid.n)
        else:
            states = grid.integrate(self.functions["step"], "plain", xa0[:2], e.voltage, z,
                                    scale, base)
            out = self.functions["output"].map(grid.n)
        return np.asarray(out(states, e.voltage[None, :], z, scale, base))

    def raw_residuals(self, u, jacobian: bool = False):
        """Unweighted residuals model − measurement (and their Jacobian w.r.t. ``u``).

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
        cache = {}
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
                if self.fit_initial:
                    jac[sl, self.n_z + len(self.offset_keys) + i] = out[5 + 5 * self.n_z + row,
                                                                        idx]
                if key in offsets:
                    jac[sl, self.n_z + self.offset_keys.index(key)] = 1.0
        return (r, jac) if jacobian else r

    def weights(self, sigma: dict) -> np.ndarray:
        """1/σ of each residual for the per-channel noise ``sigma``."""
        w = np.empty(self.n_residuals)
        for _, channel, sl in self.layout:
            w[sl] = 1.0 / sigma[channel]
        return w

    def channel_rmse(self, r) -> dict:
        """Root-mean-square of the unweighted residuals ``r`` per channel."""
        out = {}
        for c in self.channels:
            parts = [r[sl] for _, ch, sl in self.layout if ch == c]
            if parts:
                out[c] = float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))
        return out

    def channel_counts(self) -> dict:
        """Number of measured samples per fitted channel."""
        counts = dict.fromkeys(self.channels, 0)
        for _, c, sl in self.layout:
            counts[c] += sl.stop - sl.start
        return counts

    def best_offsets(self, u) -> np.ndarray:
        """``u`` with every offset set to the mean residual (its least-squares value)."""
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
        """Noise of each channel estimated from the data alone (robust, from differences).

        σ ≈ 1.4826 · MAD(Δy) / √2 over consecutive measured samples, pooled over
        experiments: a model-free start for the weights before residuals exist.
        """
        out = {}
        for c in self.channels:
            diffs = []
            scale = 0.0
            for e in self.experiments:
                if c in e.measured:
                    idx, values = e.measured[c]
                    consecutive = np.diff(idx) == 1
                    diffs.append(np.diff(values)[consecutive])
                    scale = max(scale, float(np.ptp(values)) if len(values) else 0.0)
            d = np.concatenate(diffs) if diffs else np.zeros(0)
            sigma = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2) if len(
                d) else 0.0
            out[c] = max(sigma, 1e-6 * scale, 1e-12)
        return out

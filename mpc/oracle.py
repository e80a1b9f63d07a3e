"""The physical limit: offline optimal control of a whole run (the benchmark's ``oracle`` row).

One optimisation over the whole run with full knowledge of the reference and the
exact plant model (the plant's own RK4 step, same sample time, same limits
0 ≤ v ≤ vmax and T ≤ tmax as a hard constraint), minimising the squared position
error over the run; the benchmark reports it, like every row, over the last full
period. With ``OracleSettings.lead_weight = 0`` only that period counts, which no
controller with the same limits can beat (up to the solver finding a local
optimum), but which exploits the scoring window (see ``lead_weight``).

Tractability on long runs (0.005 Hz: 40 000 samples): the input is piecewise
constant on blocks of samples, at most ``window_intervals`` blocks over the
metrics window and ``lead_intervals`` blocks over the lead-in before it. Where
a block is one sample (the window of every run at ≥ 0.05 Hz with the defaults)
the input is free at every sample, as a controller's; coarser blocks restrict
it, which at those slow references is a negligible restriction. Each block's
position error is summed over every sample inside it, and T ≤ tmax is imposed at
block boundaries (under a constant input the temperature is monotone within a block).

The initial guess is a feasible closed-loop run on the same plant and reference
(the NMPC's when given — the benchmark passes its run —, else the cascade PID's;
the dead zone of the hysteresis makes u = 0 a stationary point). The optimised
input is played back on the exact plant, and the guess's own input is kept if
Ipopt did not improve on it (both are feasible open-loop inputs of the same
deterministic plant), so the oracle is never worse than the run it started from;
``OracleSolution.improved`` and ``status`` say what happened. The input is
u = (v / vmax)², as in :mod:`mpc.nmpc`.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.model import ModelSettings, SMAModel
from sma_casadi.parameters import Parameters
from sma_casadi.reference import Sine

from .nmpc.guides import cooling_time_constant, voltage_of_power

__all__ = ["OracleSettings", "OracleSolution", "solve_oracle", "OracleController",
           "bench_factory", "settings_for_period", "sine_from_preview"]

_POWER_FLOOR = 1e-9


@dataclass(frozen=True)
class OracleSettings:
    """How the whole-run optimal control is transcribed and solved.

    Parameters
    ----------
    window_intervals : int
        Most input blocks over the metrics window (the last period).
    lead_intervals : int
        Most input blocks before the window.
    max_iter : int
        Ipopt iteration limit.
    tolerance : float
        Ipopt tolerance.
    max_preview : int
        Unused (the harness now gives the whole run to ``prepare``); kept for
        compatibility.
    model : ModelSettings
        Numerical settings of the model *optimised*: its heating/cooling switch
        width ε is 0.5 °C/s here; the plant's own switch (0.01 °C/s) makes Ipopt
        crawl. The solution is played back, and its RMSE reported, on the exact plant.
    substeps : int or None
        RK4 steps per sample of the model *optimised* (None: the plant's, 10 at
        10 ms); fewer keep long runs tractable, the playback is on the exact plant.
    hessian : {"exact", "limited-memory"}
        Ipopt's Hessian (limited-memory is cheaper per iteration on long runs).
    lead_time : float or None
        Optimise only the last ``lead_time`` seconds before the window; before them
        the initial guess's input is replayed (None: optimise the whole run). The
        state at the window's start is what matters, and a few thermal time
        constants suffice to reach any state; restricting the search keeps the
        input feasible and the playback exact, at a fraction of the cost.
    mu_init : tuple of float
        Ipopt's initial barrier parameter: Ipopt runs once from the guess with each,
        and the best played-back result is kept if it beats the initial guess
        (Ipopt's default is 0.1). The guess is a good feasible run, and a small
        value keeps the first iterates near it; which value finds the better local
        optimum differs from run to run (docs/nmpc.md, "Oracle"), so all are tried
        (the time adds up).
    lead_weight : float
        Weight of the squared error over the optimised part before the window,
        relative to the window's (attempts are still kept, and compared with the
        guess, by the window's RMSE: the oracle is never worse than its guess on the
        benchmark's metric). 1 (the default): the oracle tracks the whole
        optimised run, as a controller does. 0: only the window counts, a strict
        bound on the benchmark's metric, but not what the wire allows while it
        tracks: it may arrive at the window's start from the other side of the
        hysteresis, on an inner branch no tracking controller reaches
        (docs/nmpc.md, "Oracle").
    verbose : bool
        Print Ipopt's iterations.
    """

    window_intervals: int = 2000
    lead_intervals: int = 400
    max_iter: int = 150
    tolerance: float = 1e-8
    max_preview: int = 40001
    model: ModelSettings = field(default_factory=lambda: ModelSettings(switch_smoothing=0.5))
    substeps: int | None = None
    hessian: str = "exact"
    lead_time: float | None = None
    mu_init: tuple = (1e-5, 1e-3)
    lead_weight: float = 1.0
    verbose: bool = False


def settings_for_period(period: float, params: Parameters,
                        lead_weight: float = 1.0) -> OracleSettings:
    """The settings the full benchmark uses for a sinusoid of this period.

    Ipopt optimises a model with 2 RK4 steps per sample (the playback is on the exact
    plant) over the window and max(one period, 5 cooling time constants) before it
    (enough to reach any state; the guess's input is replayed before them). Periods
    up to 10 s: exact Hessian on one block per sample, up to 600 iterations at
    periods ≤ 2 s, 300 above. Slower runs: coarser blocks and a limited-memory
    Hessian keep Ipopt to about a minute per attempt (docs/nmpc.md, "Oracle").

    Parameters
    ----------
    period : float
        [s].
    params : Parameters
        The plant (its cooling time constant sets the lead-in).
    lead_weight : float
        See :class:`OracleSettings` (0: the ``oracle_window`` of the full benchmark).

    Returns
    -------
    OracleSettings
    """
    lead = max(period, 5 * cooling_time_constant(params))
    if period > 10.0:
        return OracleSettings(max_iter=100, substeps=2, window_intervals=500,
                              lead_intervals=100, hessian="limited-memory", lead_time=lead,
                              lead_weight=lead_weight)
    return OracleSettings(max_iter=600 if period <= 2.0 else 300, substeps=2,
                          window_intervals=1000, lead_time=lead, lead_weight=lead_weight)


@dataclass
class OracleSolution:
    """The optimal whole-run input and its predicted result.

    Attributes
    ----------
    voltage : ndarray
        Per sample [V].
    position, temperature : ndarray
        Predicted at the sample times [mm], [°C].
    rmse_mm : float
        Predicted RMSE over the window.
    status : str
        Ipopt's return status of the attempt kept (else of the last attempt).
    solve_time_s : float
    blocks : (int, int)
        Samples per block in the lead-in and in the window.
    improved : bool
        Whether Ipopt's input beat the initial guess on the exact plant (else the
        guess's input is the solution).
    guess_rmse_mm : float
        The initial guess's RMSE over the window, on the exact plant.
    """

    voltage: np.ndarray
    position: np.ndarray
    temperature: np.ndarray
    rmse_mm: float
    status: str
    solve_time_s: float
    blocks: tuple
    improved: bool = True
    guess_rmse_mm: float = float("nan")


@lru_cache(maxsize=8)
def _block_function(samples: int, sample_time: float, vmax: float,
                    model_settings: ModelSettings, substeps: int | None = None):
    """``(x, u, r[samples], theta) -> (x_next, sse)`` for one held input."""
    model = SMAModel(model_settings)
    step = model.discrete_step(sample_time, substeps)
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    r = ca.SX.sym("r", samples)
    theta = ca.SX.sym("theta", model.n_parameters)
    p = SMAModel.unpack(theta)
    voltage = voltage_of_power(u, vmax, _POWER_FLOOR)
    sse = 0
    xk = x
    for i in range(samples):
        position = 1e3 * p["stroke"] * (1 - xk[1])
        sse += (position - r[i]) ** 2
        xk = step(xk, voltage, theta)
    return ca.Function("oracle_block", [x, u, r, theta], [xk, sse])


def solve_oracle(model_params: Parameters, limits: ControllerLimits, reference,
                 window_samples: int, initial_state=None, settings: OracleSettings | None = None,
                 guess_voltage=None) -> OracleSolution:
    """Optimal open-loop input of a whole run (module docstring).

    Parameters
    ----------
    model_params : Parameters
        The exact plant.
    limits : ControllerLimits
    reference : array_like
        Position reference [mm] at every sample of the run.
    window_samples : int
        Trailing samples whose squared error is minimised (the metrics window).
    initial_state : (float, float), optional
        Default: ambient, fully martensitic.
    settings : OracleSettings, optional
    guess_voltage : array_like, optional
        Initial guess of the voltage per sample (default: a cascade PID run).

    Returns
    -------
    OracleSolution
    """
    settings = settings or OracleSettings()
    ts, vmax = limits.sample_time, limits.vmax
    reference = np.asarray(reference, dtype=float)
    n = reference.size
    window_samples = min(int(window_samples), n)
    lead = n - window_samples
    m_win = max(1, math.ceil(window_samples / settings.window_intervals))
    theta = model_params.to_vector()
    model = SMAModel()
    x0 = np.asarray(initial_state or model.initial_state(model_params), dtype=float)
    if guess_voltage is None:
        from sma_casadi.tuning_rules import default_controller

        class _Replay:
            period = n * ts

            def __call__(self, t):
                return reference[np.minimum(np.round(np.asarray(t) / ts).astype(int), n - 1)]

            def default_duration(self):
                return n * ts

        guess = run_closed_loop(default_controller("cascade", model_params, limits),
                                model_params, _Replay(), ClosedLoopSettings(sample_time=ts))
        guess_voltage = guess.voltage
    guess_voltage = np.clip(np.asarray(guess_voltage, dtype=float), 0, vmax)
    step = model.discrete_step(ts).mapaccum(n)

    def simulate(voltage):
        """The exact plant's state at every sample (before its input) [2 × n]."""
        return np.hstack([x0[:, None], np.asarray(step(x0, voltage[None, :], theta))[:, :-1]])

    guess_states = simulate(guess_voltage)
    first = 0  # the first sample whose input is optimised
    if settings.lead_time is not None:
        first = max(0, lead - int(round(settings.lead_time / ts)))
    x_start = guess_states[:, first]
    full_reference, full_lead = reference, lead
    reference, lead = reference[first:], lead - first
    n = reference.size
    m_lead = max(1, math.ceil(lead / settings.lead_intervals)) if lead else 1
    # Block boundaries: lead-in blocks (last may be short), then window blocks.
    edges = list(range(0, lead, m_lead)) + list(range(lead, n, m_win)) + [n]
    lengths = np.diff(edges)
    opti = ca.Opti()
    nb = len(lengths)
    X = opti.variable(2, nb + 1)
    U = opti.variable(1, nb)
    cost = 0
    opti.subject_to(X[:, 0] == x_start)
    for length in sorted(set(lengths.tolist())):
        idx = [b for b in range(nb) if lengths[b] == length]
        block = _block_function(int(length), ts, vmax, settings.model,
                                settings.substeps).map(len(idx))
        refs = np.stack([reference[edges[b]:edges[b] + length] for b in idx], axis=1)
        x_next, sse = block(X[:, idx], U[:, idx], refs, np.tile(np.asarray(theta)[:, None],
                                                                (1, len(idx))))
        opti.subject_to(X[:, [b + 1 for b in idx]] == x_next)
        weights = np.array([1.0 if edges[b] >= lead else settings.lead_weight
                            for b in idx])
        cost += ca.dot(ca.DM(weights), sse.T)
    cost = cost / window_samples
    # A tiny regulariser on input changes keeps the lead-in well posed (with lead_weight 0).
    cost += 1e-6 * ca.sumsqr(U[:, 1:] - U[:, :-1])
    opti.minimize(cost)
    opti.subject_to(opti.bounded(0, U, 1))
    opti.subject_to(X[0, 1:] <= limits.tmax)
    # Initial guess: the guess voltage averaged over each block, simulated.
    u_guess = np.array([np.mean((guess_voltage[first + edges[b]:first + edges[b + 1]] / vmax)
                                ** 2) for b in range(nb)])
    x_guess = np.empty((2, nb + 1))
    x_guess[:, 0] = x_start
    for b in range(nb):
        out = _block_function(int(lengths[b]), ts, vmax, settings.model,
                              settings.substeps)(x_guess[:, b], u_guess[b],
                                                         reference[edges[b]:edges[b + 1]], theta)
        x_guess[:, b + 1] = np.asarray(out[0]).ravel()
    opti.set_initial(U, u_guess[None, :])
    opti.set_initial(X, x_guess)
    # Playback on the exact plant, sample by sample (what the run will give).
    def playback(states):
        position = 1e3 * model_params.stroke * (1 - states[1])
        error = position[full_lead:] - full_reference[full_lead:]
        feasible = states[0].max() <= limits.tmax + 1e-6
        return position, states[0], float(np.sqrt(np.mean(error**2))), feasible

    guess_position, guess_temperature, guess_rmse, _ = playback(guess_states)
    voltage, position, temperature, rmse = (guess_voltage, guess_position, guess_temperature,
                                            guess_rmse)
    status, kept_status, elapsed = "not solved", None, 0.0  # kept: the attempt applied
    for mu_init in settings.mu_init:
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 5 if settings.verbose else 0, "sb": "yes",
                     "max_iter": settings.max_iter, "tol": settings.tolerance,
                     "mu_init": mu_init, "hessian_approximation": settings.hessian})
        start = _time.perf_counter()
        try:
            sol = opti.solve()
            u_opt = np.asarray(sol.value(U)).ravel()
        except RuntimeError:
            u_opt = np.asarray(opti.debug.value(U)).ravel()
        elapsed += _time.perf_counter() - start
        status = opti.stats()["return_status"]
        trial = np.concatenate([guess_voltage[:first],
                                np.repeat(vmax * np.sqrt(np.clip(u_opt, 0.0, 1.0)), lengths)])
        trial_position, trial_temperature, trial_rmse, feasible = playback(simulate(trial))
        if feasible and trial_rmse <= rmse:
            voltage, position, temperature, rmse = (trial, trial_position, trial_temperature,
                                                    trial_rmse)
            kept_status = status
    return OracleSolution(voltage=voltage, position=position, temperature=temperature,
                          rmse_mm=rmse, status=kept_status or status, solve_time_s=elapsed,
                          blocks=(m_lead, m_win), improved=kept_status is not None,
                          guess_rmse_mm=guess_rmse)


def sine_from_preview(preview, sample_time: float) -> Sine:
    """Frequency, offset and amplitude of a sinusoid sampled in ``preview``.

    Parameters
    ----------
    preview : array_like
        At least one period of the reference, one value per sample [mm].
    sample_time : float
        [s].

    Returns
    -------
    Sine

    Raises
    ------
    InputError
        When the preview holds less than one period.
    """
    preview = np.asarray(preview, dtype=float)
    offset = 0.5 * (preview.max() + preview.min())
    amplitude = 0.5 * (preview.max() - preview.min())
    sign = np.signbit(preview - offset)
    crossings = np.flatnonzero(sign[1:] != sign[:-1])
    if crossings.size < 2:
        raise InputError("oracle: the reference preview holds less than one period")
    half_period = np.mean(np.diff(crossings)) * sample_time
    return Sine(1.0 / (2.0 * half_period), offset, amplitude)


class OracleController:
    """Plays back the whole-run optimum (a Python-stepped controller).

    The harness calls :meth:`prepare` with the run's sample times and reference
    before the run; the whole-run problem is solved there (the sinusoid's period,
    hence the metrics window, is recognised from the reference unless
    ``reference`` is given).

    Parameters
    ----------
    model_params : Parameters
        The exact plant (the oracle knows it).
    limits : ControllerLimits
    settings : OracleSettings, optional
        Default: :func:`settings_for_period` of the run's period (the full benchmark's).
    reference : Sine, optional
        The run's reference (its ``period`` sets the window); default: recognised.
    duration : float, optional
        Unused (kept for compatibility: the run length comes from :meth:`prepare`).
    guess_voltage : array_like, optional
        A feasible run's voltage per sample as the initial guess (default: the
        cascade PID's run, simulated in :meth:`prepare`).
    name : str

    Attributes
    ----------
    solution : OracleSolution or None
    solve_time : float
        Wall time of the whole-run solve [s] (spent in :meth:`prepare`).
    failures : int
        1 when the attempt kept (else the last attempt) did not converge; the
        solution is then the best played-back attempt or, if none beat it on the
        window, the guess.
    """

    preview_length = 1

    def __init__(self, model_params: Parameters, limits: ControllerLimits | None = None,
                 settings: OracleSettings | None = None, reference=None,
                 duration: float | None = None, guess_voltage=None, name: str = "oracle"):
        self.params = model_params
        self.limits = limits or ControllerLimits()
        self.settings = settings
        self.reference = reference
        self.duration = duration
        self.guess_voltage = guess_voltage
        self.name = name
        self.failures = 0
        self.solution = None
        self.solve_time = float("nan")
        self._k = 0

    def prepare(self, time, reference) -> None:
        """Solve the whole run (called by the harness before the run).

        Parameters
        ----------
        time : array_like
            Sample times of the run [s].
        reference : array_like
            Reference [mm] at each sample.
        """
        ts = self.limits.sample_time
        reference = np.asarray(reference, dtype=float)
        period = (self.reference.period if self.reference is not None
                  else sine_from_preview(reference, ts).period)
        window = int(round(min(period, reference.size * ts) / ts))
        guess = self.guess_voltage
        if guess is not None and len(guess) != reference.size:
            guess = None
        start = _time.perf_counter()
        self.solution = solve_oracle(self.params, self.limits, reference, window,
                                     settings=self.settings or settings_for_period(
                                         period, self.params), guess_voltage=guess)
        self.solve_time = _time.perf_counter() - start
        self.failures = int(self.solution.status not in ("Solve_Succeeded",
                                                         "Solved_To_Acceptable_Level"))

    def reset(self, sample=None, time: float = 0.0) -> None:
        """Start the playback from the first sample (the solution is kept).

        Parameters
        ----------
        sample : dict, optional
            First measurement (unused: the oracle plays back open loop).
        time : float
            Start time [s] (unused).
        """
        self._k = 0

    def step(self, time: float, sample, reference_preview) -> float:
        """The optimal voltage of this sample.

        Parameters
        ----------
        time, sample, reference_preview
            Unused: the oracle plays back the input solved in :meth:`prepare`.

        Returns
        -------
        float
            Voltage [V].
        """
        if self.solution is None:
            raise RuntimeError("oracle: prepare(time, reference) was not called")
        k = min(self._k, self.solution.voltage.size - 1)
        self._k += 1
        return float(self.solution.voltage[k])


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """Bench registry entry (``oracle``): see :class:`OracleController`.

    Parameters
    ----------
    name : str
        Controller name in the benchmark.
    model_params : Parameters
        The true plant (the oracle knows it).
    limits : ControllerLimits
    gains : None
        Unused (the registry's common signature).
    """
    return OracleController(model_params, limits, name=name)

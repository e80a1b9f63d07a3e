"""The whole-run optimal control problem, its solve by Ipopt and the playback on the plant."""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.model import ModelSettings, SMAModel
from sma_casadi.parameters import Parameters

from ..nmpc.guides import voltage_of_power
from .settings import OracleSettings

__all__ = ["OracleSolution", "solve_oracle"]

_POWER_FLOOR = 1e-9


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

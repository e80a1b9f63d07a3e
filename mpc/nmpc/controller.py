"""The NMPC as a stepped controller for the closed loop and the benchmark."""

from __future__ import annotations

import time as _time

import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import Parameters

from .problem import NMPC
from .settings import NMPCSettings

__all__ = ["NMPCController", "bench_factory"]


class NMPCController:
    """The NMPC as a Python-stepped controller for :func:`sma_casadi.closedloop.run_closed_loop`.

    Parameters
    ----------
    model_params : Parameters
        The prediction model.
    limits : ControllerLimits
        Sample time, vmax, tmax.
    settings : NMPCSettings, optional
    name : str
        Controller name (bench rows, plots).
    keep_plans : bool
        Keep every solve's :class:`~mpc.nmpc.problem.NMPCPlan` in :attr:`plans`.

    Attributes
    ----------
    problem : NMPC
        The problem and its solver.
    warm : ndarray or None
        The warm start of the next solve (None before the first measurement).
    failures : int
        Samples whose solve failed; the shifted previous plan was applied
        (``problem.fallback_step``).
    plans : list of NMPCPlan
        Every solve of the current run (when ``keep_plans``).
    build_time : float
        Wall time to build the problem and its solver [s].
    cold_solve_time : float
        Wall time of the first solve of the run [s].
    """

    def __init__(self, model_params: Parameters, limits: ControllerLimits | None = None,
                 settings: NMPCSettings | None = None, name: str = "nmpc",
                 keep_plans: bool = False):
        start = _time.perf_counter()
        self.problem = NMPC(model_params, limits, settings)
        self.problem.solver  # noqa: B018  (build now, so that build time is not a solve)
        self.problem.fallback_step  # noqa: B018
        self.build_time = _time.perf_counter() - start
        self.name = name
        self.keep_plans = keep_plans
        self.reset()

    @property
    def preview_length(self) -> int:
        """Reference samples needed per step (the horizon at the sample rate, plus now)."""
        return self.problem.preview_length

    @property
    def warm(self) -> np.ndarray | None:
        """The warm start ``[w, λ_x, λ_g, u_previous]`` of the next solve."""
        return self._warm

    @warm.setter
    def warm(self, value) -> None:
        self._warm = None if value is None else np.array(value, dtype=float)

    def reset(self, sample=None, time: float = 0.0) -> None:
        """Start a run: cold warm start from the first measurement (if given).

        Parameters
        ----------
        sample : dict, optional
            The first measurement (``position_mm``, ``temperature_C``).
        time : float
            Start time [s] (unused).
        """
        self.failures = 0
        self.plans = []
        self.cold_solve_time = float("nan")
        self._warm = None
        self._samples = 0
        if sample is not None:
            state = self.problem.model_state(sample["temperature_C"], sample["position_mm"])
            self._warm = self.problem.initial_warm_start(state)

    def step(self, time: float, sample, reference_preview) -> float:
        """Voltage for this sample from the measured position and temperature.

        Parameters
        ----------
        time : float
            Sample time [s] (unused: the reference preview carries the timing).
        sample : dict
            ``position_mm`` and ``temperature_C`` measured now.
        reference_preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples.

        Returns
        -------
        float
            Voltage [V] in [0, vmax].
        """
        problem = self.problem
        state = problem.model_state(sample["temperature_C"], sample["position_mm"])
        if self._warm is None:
            self._warm = problem.initial_warm_start(state)
        start = _time.perf_counter()
        plan, solution = problem.solve(state, problem.node_reference(reference_preview),
                                       self._warm)
        if self._samples == 0:
            self.cold_solve_time = _time.perf_counter() - start
        self._samples += 1
        if self.keep_plans:
            self.plans.append(plan)
        if not plan.success:
            # Fallback: the previous plan, shifted, is still a good open-loop guess.
            self.failures += 1
            voltage, warm_next = problem.fallback_step(self._warm)
            self._warm = np.asarray(warm_next).ravel()
            return float(voltage)
        # The RTI step has shifted its solution already (the same shift_matrices).
        self._warm = plan.warm_next if plan.warm_next is not None else problem.shift(solution)
        return plan.voltage


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """Bench registry entry (``nmpc``): the NMPC with default settings.

    Parameters
    ----------
    name : str
        Controller name in the benchmark.
    model_params : Parameters
        The prediction model.
    limits : ControllerLimits
        Sample time, vmax, tmax.
    gains : None
        Unused (the registry's common signature).

    Returns
    -------
    NMPCController
    """
    return NMPCController(model_params, limits, NMPCSettings(), name=name)

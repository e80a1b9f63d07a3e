"""The NMPC as a stepped controller for the closed loop and the benchmark."""

from __future__ import annotations

import time as _time

import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.parameters import Parameters

from .disturbance import DisturbanceEstimator
from .errors import NMPCError
from .problem import NMPC
from .settings import NMPCSettings

__all__ = ["NMPCController", "BENCH_VARIANTS", "bench_factory", "bench_factory_offset_free"]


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
    estimator : DisturbanceEstimator or None
        The offset-free NMPC's disturbance estimator (``settings.offset_free``):
        each sample it predicts the last one with the applied voltage and corrects
        with the readings; the NMPC starts from its (T, ξ, d_a) and tracks the
        reference minus its d_y. None: the state from the sensors.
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
        self.estimator = (DisturbanceEstimator(self.problem.formulation)
                          if self.problem.settings.offset_free else None)
        self.build_time = _time.perf_counter() - start
        self.name = name
        self.keep_plans = keep_plans
        self.reset()

    @property
    def limits(self) -> ControllerLimits:
        """Sample time, vmax, tmax (the problem's)."""
        return self.problem.limits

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
        self._estimated = False
        if sample is not None:
            state = self._state(sample, first=True)
            self._warm = self.problem.initial_warm_start(state)

    def _state(self, sample, first: bool) -> np.ndarray:
        """The prediction's initial state: from the sensors, or the estimator's."""
        if self.estimator is None:
            return self.problem.model_state(sample["temperature_C"], sample["position_mm"])
        position = sample.get("position_mm", float("nan"))
        if not np.isfinite(position):
            raise NMPCError("the offset-free NMPC needs a position reading (position_mm) "
                            "every sample")
        temperature = sample.get("temperature_C", float("nan"))
        if first or not self._estimated:
            self.estimator.reset(temperature, position)
            self._estimated = True
        else:
            self.estimator.update(sample.get("voltage_V", 0.0), temperature, position)
        return self.estimator.prediction_state

    def _first_state(self, sample) -> np.ndarray:
        # The first step after reset(sample): that sample is already in the estimate.
        if self.estimator is None:
            return self.problem.model_state(sample["temperature_C"], sample["position_mm"])
        return self.estimator.prediction_state

    def step(self, time: float, sample, reference_preview) -> float:
        """Voltage for this sample from the measured position and temperature.

        Parameters
        ----------
        time : float
            Sample time [s] (unused: the reference preview carries the timing).
        sample : dict
            ``position_mm`` and ``temperature_C`` measured now (offset-free: also
            ``voltage_V``, the voltage held over the last sample; a missing or NaN
            temperature is predicted open-loop).
        reference_preview : array_like
            Reference [mm] at the next :attr:`preview_length` samples.

        Returns
        -------
        float
            Voltage [V] in [0, vmax].
        """
        problem = self.problem
        state = self._state(sample, first=False) if self._samples > 0 or self._warm is None \
            else self._first_state(sample)
        if self._warm is None:
            self._warm = problem.initial_warm_start(state)
        reference = problem.node_reference(reference_preview)
        if self.estimator is not None:
            reference = reference - self.estimator.output_offset
        start = _time.perf_counter()
        plan, solution = problem.solve(state, reference, self._warm)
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


#: Bench registry names served by :func:`bench_factory` and the settings each changes.
BENCH_VARIANTS = {
    "nmpc": {},
    "nmpc_of": {"offset_free": True},
    "nmpc_branch": {"branch_constraints": "fallback"},
    "nmpc_of_branch": {"offset_free": True, "branch_constraints": "fallback"},
}


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None):
    """Bench registry entry: the NMPC with the settings of :data:`BENCH_VARIANTS` [name].

    ``nmpc`` (defaults), ``nmpc_of`` (``offset_free=True``), ``nmpc_branch``
    (``branch_constraints="fallback"``, docs/nmpc.md "Slow references"),
    ``nmpc_of_branch`` (both).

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

    Raises
    ------
    InputError
        A name that is not in :data:`BENCH_VARIANTS`.
    """
    if name not in BENCH_VARIANTS:
        raise InputError(f"NMPC bench variant {name!r}: expected one of "
                         f"{', '.join(BENCH_VARIANTS)}")
    return NMPCController(model_params, limits, NMPCSettings(**BENCH_VARIANTS[name]),
                          name=name)


def bench_factory_offset_free(name: str, model_params: Parameters, limits: ControllerLimits,
                              gains=None):
    """Bench registry entry (``nmpc_of``): the offset-free NMPC, otherwise default settings.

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
    return NMPCController(model_params, limits, NMPCSettings(**BENCH_VARIANTS["nmpc_of"]),
                          name=name)

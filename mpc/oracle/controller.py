"""The oracle as a stepped controller: solves the run in ``prepare``, then plays it back."""

from __future__ import annotations

import time as _time

import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.parameters import Parameters
from sma_casadi.reference import Sine

from .settings import OracleSettings, settings_for_period
from .solve import solve_oracle

__all__ = ["OracleController", "bench_factory", "sine_from_preview"]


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

        Raises
        ------
        RuntimeError
            If :meth:`prepare` was not called first.
        """
        if self.solution is None:
            raise RuntimeError("oracle: prepare(time, reference) was not called")
        k = min(self._k, self.solution.voltage.size - 1)
        self._k += 1
        return float(self.solution.voltage[k])


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None,
                  guess_voltage=None, reference=None, lead_weight=None):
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
    guess_voltage : array_like, optional
        The initial guess: the bench passes the best run at the same frequency
        and plant (default: the SIMC cascade's run).
    reference : Sine, optional
        The run's reference (default: recognised from the run's samples).
    lead_weight : float, optional
        :func:`settings_for_period`'s (0: the full benchmark's ``oracle_window``);
        needs ``reference``. Default: its default.

    Returns
    -------
    OracleController

    Raises
    ------
    InputError
        If ``lead_weight`` is given without ``reference``.
    """
    settings = None
    if lead_weight is not None:
        if reference is None:
            raise InputError("oracle: lead_weight needs the run's reference")
        settings = settings_for_period(reference.period, model_params, lead_weight)
    return OracleController(model_params, limits, settings=settings, reference=reference,
                            guess_voltage=guess_voltage, name=name)

"""What the closed loop and the benchmark drive: the :class:`SteppedController` protocol.

A controller is stepped once per sample from Python (or, for a
:class:`~sma_casadi.controllers.SymbolicController`, run as one CasADi graph with
the same arithmetic). :func:`~sma_casadi.closedloop.run_closed_loop` and
:func:`~sma_casadi.bench.run_benchmark` use exactly the members listed in
:class:`SteppedController`; :class:`ControllerBase` supplies the optional ones
with their defaults, so a new controller subclasses it and writes ``reset`` and
``step`` only.

Measurements
    ``reset`` and ``step`` receive a sample: a dict of the measured
    ``position_mm``, ``temperature_C``, ``current_A`` (flowing under the previous
    voltage) and ``voltage_V`` (that previous voltage). Symbolic controllers also
    accept the vector ``[position_mm, temperature_C]``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["SteppedController", "ControllerBase", "as_stepped_controller"]


@runtime_checkable
class SteppedController(Protocol):
    """A controller the closed loop steps once per sample.

    Attributes
    ----------
    name : str
        Reported name (a benchmark row's ``controller``).
    preview_length : int
        Samples of the reference ``step`` receives (1: the current one only).
    failures : int
        Steps that fell back since the last ``reset`` (e.g. failed NMPC solves).
    inner_references : numpy.ndarray or None
        The cascade's temperature references of the run [°C], one per step, or
        None for a controller without an inner loop.
    """

    name: str
    preview_length: int
    failures: int
    inner_references: np.ndarray | None

    def prepare(self, time: np.ndarray, reference: np.ndarray) -> None:
        """Be given the run's whole sample grid and reference before the first step.

        Parameters
        ----------
        time : numpy.ndarray
            Sample times [s].
        reference : numpy.ndarray
            Reference at those times [mm].
        """

    def reset(self, measurement: Any, time: float = 0.0) -> None:
        """Start a run from the first measurement.

        Parameters
        ----------
        measurement : dict or array_like
            The first sample (see the module docstring).
        time : float
            Start time [s].
        """

    def step(self, time: float, measurement: Any, reference_preview: Any) -> float:
        """The voltage to hold until the next sample.

        Parameters
        ----------
        time : float
            Sample time [s].
        measurement : dict or array_like
            This sample (see the module docstring).
        reference_preview : array_like
            Reference [mm] over ``preview_length`` samples; element 0 is now.

        Returns
        -------
        float
            Voltage [V].
        """


class ControllerBase:
    """Defaults of the optional members of :class:`SteppedController`.

    ``name = "controller"``, ``preview_length = 1``, ``failures = 0``,
    ``inner_references = None`` and a ``prepare`` that does nothing; subclasses
    override what they have and implement ``reset`` and ``step``.
    """

    name: str = "controller"
    preview_length: int = 1
    failures: int = 0
    inner_references: np.ndarray | None = None

    def prepare(self, time, reference) -> None:
        """Nothing to precompute (see :meth:`SteppedController.prepare`).

        Parameters
        ----------
        time : numpy.ndarray
            Sample times [s].
        reference : numpy.ndarray
            Reference at those times [mm].
        """


class _WithDefaults(ControllerBase):
    """A controller that has ``reset`` and ``step`` only, given the protocol's defaults."""

    def __init__(self, controller):
        self._controller = controller
        self.name = getattr(controller, "name", type(controller).__name__)
        self.preview_length = int(getattr(controller, "preview_length", 1))

    @property
    def failures(self) -> int:
        return int(getattr(self._controller, "failures", 0))

    @property
    def inner_references(self):
        return getattr(self._controller, "inner_references", None)

    def prepare(self, time, reference) -> None:
        prepare = getattr(self._controller, "prepare", None)
        if prepare is not None:
            prepare(time, reference)

    def reset(self, measurement, time: float = 0.0) -> None:
        self._controller.reset(measurement, time)

    def step(self, time: float, measurement, reference_preview) -> float:
        return self._controller.step(time, measurement, reference_preview)


def as_stepped_controller(controller) -> SteppedController:
    """``controller`` itself if it has every member of :class:`SteppedController`.

    Otherwise (an object with ``reset`` and ``step`` only, written before the
    protocol) a view of it that supplies the missing members with the defaults
    of :class:`ControllerBase`. This is the one place that probes a controller.

    Parameters
    ----------
    controller : object
        Has at least ``reset(measurement, time)`` and
        ``step(time, measurement, reference_preview)``.

    Returns
    -------
    SteppedController

    Raises
    ------
    TypeError
        If ``controller`` lacks a callable ``reset`` or ``step``.
    """
    if isinstance(controller, SteppedController):
        return controller
    if not (callable(getattr(controller, "reset", None))
            and callable(getattr(controller, "step", None))):
        raise TypeError(f"{type(controller).__name__} is not a controller: it needs "
                        "reset(measurement, time) and step(time, measurement, reference_preview)")
    return _WithDefaults(controller)

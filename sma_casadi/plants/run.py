"""A closed loop on any plant: the controllers' Python interface against ``reset``/``step``."""

from __future__ import annotations

import math

import numpy as np

from ..closedloop import ClosedLoopResult
from ..errors import InputError
from ..limits import check_sample_time
from ..stepping import metrics_window, step_controller
from .base import CheckedPlant

__all__ = ["run_with_plant"]


def _column(measurements, key) -> np.ndarray:
    return np.array([m.get(key, np.nan) for m in measurements], dtype=float)


def run_with_plant(controller, plant_factory, reference, sample_time: float,
                   duration: float | None = None, vmax: float | None = None,
                   name: str | None = None,
                   required=("position_mm", "temperature_C")) -> ClosedLoopResult:
    """Run a controller against a plant made by a factory, tracking a reference.

    The controller sees what :func:`sma_casadi.closedloop.run_closed_loop` gives a
    Python controller: ``reset(sample, t0)`` then ``step(t, sample,
    reference_preview)`` each sample, ``sample`` being the plant's measurement
    plus ``voltage_V`` (the voltage held over the previous sample), the preview
    ``preview_length`` samples long (attribute, default 1); a ``prepare(time,
    reference)`` method is called first. The voltage is clipped to [0, vmax]
    before ``plant.step``. Every measurement goes through :class:`CheckedPlant`.

    Parameters
    ----------
    controller : object
        ``reset``/``step`` as above (every controller of the project has them).
    plant_factory : callable
        ``make(sample_time) -> plant`` (see :class:`~sma_casadi.plants.Plant`).
    reference : callable
        Position reference [mm] of time, with ``period`` and ``default_duration()``.
    sample_time : float
        [s], positive; the controller's ``limits.sample_time`` when it has one
        (its gains, filters and predictions are built for that period).
    duration : float, optional
        [s]; default ``reference.default_duration()``.
    vmax : float, optional
        Supply voltage [V]; default ``controller.limits.vmax``.
    name : str, optional
        The plant's name in error messages (default its type's name).
    required : sequence of str
        Measurement keys the plant must report (the project's controllers read
        ``position_mm`` and ``temperature_C``).

    Returns
    -------
    ClosedLoopResult
        Signals as the plant reported them: row k holds the measurement at
        ``time[k]`` (``reset`` for k = 0, the (k−1)-th ``step`` after) and the
        voltage held from ``time[k]`` on; ``current`` is the current reported at
        the end of sample k (flowing under ``voltage[k]``); channels the plant
        does not report, and ``martensite_fraction``, are NaN.

    Raises
    ------
    InputError
        A ``sample_time`` that is not positive and finite or differs from the
        controller's ``limits.sample_time``; no ``vmax`` and no controller limits;
        a duration shorter than one sample.
    PlantError
        The plant raised, returned a non-dict, a non-finite value or missed a key.
    """
    sample_time = check_sample_time(sample_time, "run_with_plant")
    limits = getattr(controller, "limits", None)
    built_for = getattr(limits, "sample_time", None)
    if built_for is not None and not math.isclose(built_for, sample_time, rel_tol=1e-9):
        raise InputError(f"run_with_plant: sample_time {sample_time:g} s, but the controller "
                         f"was built for limits.sample_time {built_for:g} s; run it at that "
                         f"period or build it with ControllerLimits(sample_time="
                         f"{sample_time:g})")
    if vmax is None:
        if limits is None:
            raise InputError("run_with_plant: give vmax (the controller has no limits)")
        vmax = limits.vmax
    duration = duration or reference.default_duration()
    n = int(round(duration / sample_time))
    if n < 1:
        raise InputError(f"run_with_plant: duration {duration} s is shorter than one sample")
    time = np.arange(n) * sample_time
    ref = np.asarray(reference(time), dtype=float)
    raw = plant_factory(sample_time)
    plant = raw if isinstance(raw, CheckedPlant) else CheckedPlant(
        raw, name or type(raw).__name__, required)
    measured = [plant.reset()]

    def advance(k, v):
        measured.append(plant.step(v))
        return measured[-1]

    voltage, solve_times = step_controller(controller, time, sample_time, ref, reference,
                                           measured[0], advance, clip=(0.0, float(vmax)))
    rows = measured[:n]
    inner = getattr(controller, "inner_references", None)
    inner = np.full(n, np.nan) if inner is None else np.asarray(inner, dtype=float)
    return ClosedLoopResult(controller=getattr(controller, "name", type(controller).__name__),
                            time=time, reference=ref, position=_column(rows, "position_mm"),
                            temperature=_column(rows, "temperature_C"), voltage=voltage,
                            martensite_fraction=np.full(n, np.nan),
                            current=_column(measured[1:], "current_A"),
                            inner_reference=inner, solve_times=solve_times,
                            metrics_window=metrics_window(reference, duration),
                            failures=int(getattr(controller, "failures", 0)))

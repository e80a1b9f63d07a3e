"""Bounded work: the one limit on the samples and RK4 steps of a run, and the sample-time check.

Every command and the library's integrators refuse, up front and in one line, a run
that would take more than :func:`max_samples` samples or RK4 steps (the CLI's
options, a log's gaps, the steps the wire's rates need: :mod:`sma_casadi.stepsize`),
rather than try to allocate it. The bound is :data:`MAX_SAMPLES`; the environment
variable ``SMA_CASADI_MAX_SAMPLES`` raises or lowers it. :func:`check_sample_time`
is the one check of a library call's sample time (positive and finite).
"""

from __future__ import annotations

import math
import numbers
import os

from .errors import InputError

__all__ = ["MAX_SAMPLES", "max_samples", "check_work", "check_sample_time"]

#: Default bound on the samples (or RK4 steps) of one run; ``SMA_CASADI_MAX_SAMPLES``
#: overrides it.
MAX_SAMPLES = 10**7


def max_samples() -> int:
    """The bound on samples per run: ``SMA_CASADI_MAX_SAMPLES`` or :data:`MAX_SAMPLES`.

    Returns
    -------
    int

    Raises
    ------
    InputError
        If ``SMA_CASADI_MAX_SAMPLES`` is set and not an integer.
    """
    text = os.environ.get("SMA_CASADI_MAX_SAMPLES")
    if not text:
        return MAX_SAMPLES
    try:
        value = int(float(text))
    except (ValueError, OverflowError):
        raise InputError(f"SMA_CASADI_MAX_SAMPLES {text!r}: expected an integer") from None
    return max(1, value)


def check_work(samples: float, what: str, change: str, limit: int | None = None) -> None:
    """Refuse a run of more than the sample bound, up front.

    Parameters
    ----------
    samples : float
        Samples (or integration steps) the run would take.
    what : str
        Which options give it, e.g. ``"--duration 1e9 s at --dt 0.01 s"``.
    change : str
        How to reduce it, e.g. ``"lower --duration or raise --dt"``.
    limit : int, optional
        A command's own bound (default :func:`max_samples`).

    Raises
    ------
    InputError
    """
    bound = max_samples() if limit is None else limit
    if not samples <= bound:
        raise InputError(f"{what} is {samples:.3g} samples, above the limit of {bound:.3g} "
                         f"({change}, or set SMA_CASADI_MAX_SAMPLES)")


def check_sample_time(sample_time, where: str) -> float:
    """A sample time as a float, or one line refusing it (zero, negative, NaN, not a number).

    Parameters
    ----------
    sample_time : float
        [s]
    where : str
        The call it was given to, named by the error (e.g. ``"to_control"``).

    Returns
    -------
    float

    Raises
    ------
    InputError
        (a ``ValueError``) unless ``sample_time`` is a finite real number > 0 (text and
        bools are refused).
    """
    numeric = isinstance(sample_time, numbers.Real) and not isinstance(sample_time, bool)
    value = float(sample_time) if numeric else math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{where}: sample time must be positive and finite [s], "
                         f"got {sample_time!r}")
    return value

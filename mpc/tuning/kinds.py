"""The controllers the autotuner handles: build one from a kind string, gains from a vector.

:func:`make_controller` is the tuner's single "controller from a kind" helper (to be
swapped for the shared factory of :mod:`sma_casadi.controllers` when it lands).
"""

from __future__ import annotations

from sma_casadi.controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDController,
    PIDGains,
)
from sma_casadi.errors import InputError

__all__ = ["CONTROLLER_KINDS", "gains_from_vector", "make_controller"]

#: controllers :func:`mpc.tuning.tune_gains` tunes
CONTROLLER_KINDS = ("pid", "cascade")


def make_controller(kind: str, gains, limits: ControllerLimits):
    """A :class:`PIDController` or :class:`CascadePIDController`.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains
    limits : ControllerLimits

    Returns
    -------
    PIDController or CascadePIDController

    Raises
    ------
    InputError
        Unknown ``kind``.
    """
    if kind == "pid":
        return PIDController(gains, limits)
    if kind == "cascade":
        return CascadePIDController(gains, limits)
    raise InputError(f"unknown controller {kind!r}: expected pid or cascade")


def gains_from_vector(kind: str, vector):
    """Gains of a flat vector: ``[kp, ki, kd]``, or the cascade's outer then inner loop.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    vector : array_like
        3 (pid) or 6 (cascade) gains.

    Returns
    -------
    PIDGains or CascadeGains
    """
    v = [float(x) for x in vector]
    if kind == "pid":
        return PIDGains(*v)
    return CascadeGains(PIDGains(*v[:3]), PIDGains(*v[3:]))

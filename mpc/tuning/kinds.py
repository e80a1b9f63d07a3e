"""The controllers the autotuner handles: gains from a vector; ``make_controller`` is the
shared factory :func:`sma_casadi.controllers.make_pid_controller` under the tuner's old name.
"""

from __future__ import annotations

from sma_casadi.controllers import CascadeGains, PIDGains
from sma_casadi.controllers import make_pid_controller as make_controller

__all__ = ["CONTROLLER_KINDS", "gains_from_vector", "make_controller"]

#: controllers :func:`mpc.tuning.tune_gains` tunes
CONTROLLER_KINDS = ("pid", "cascade")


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

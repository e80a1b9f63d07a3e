"""Decision variables q ↔ gains (log-scaled kp, ki; linear kd) and their bounds."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["GainScaling"]


@dataclass(frozen=True)
class GainScaling:
    """Decision variables q ↔ gains: kp = s·e^q, ki = s·e^q (log-gains), kd = s·q.

    The log-gains make the problem about equally sensitive to relative changes
    of small and large gains; kd is linear because it may be zero (SIMC gives PI).

    Attributes
    ----------
    scale : ndarray
        Reference gains s (SIMC), kd's scale is kp·Td with Td = ``derivative_time``.
    gain_range : float
        Bounds: kp, ki in [s/R, s·R], kd in [0, s·R].
    """

    scale: np.ndarray
    gain_range: float

    @classmethod
    def around(cls, reference_gains, gain_range: float, derivative_time: float = 0.05):
        """Scaling around the reference gains (the SIMC rule's).

        Parameters
        ----------
        reference_gains : PIDGains or CascadeGains
            Need kp > 0 and ki > 0 in each loop.
        gain_range : float
            R of the bounds.
        derivative_time : float
            Td of kd's scale kp·Td [s].

        Returns
        -------
        GainScaling
            Scales the reference gains, kd's scale ``kp · derivative_time``.

        Raises
        ------
        ValueError
            If a loop of ``reference_gains`` has kp ≤ 0 or ki ≤ 0.
        """
        scale = np.asarray(reference_gains.to_vector(), dtype=float).copy()
        for loop in range(len(scale) // 3):
            kp, ki = scale[3 * loop], scale[3 * loop + 1]
            if not (kp > 0 and ki > 0):
                raise ValueError("reference gains must have kp > 0 and ki > 0")
            scale[3 * loop + 2] = kp * derivative_time
        return cls(scale=scale, gain_range=float(gain_range))

    @property
    def is_log(self) -> np.ndarray:
        """True for the log-scaled entries (kp, ki)."""
        return np.array([i % 3 != 2 for i in range(self.scale.size)])

    def gains(self, q):
        """Gain vector of decision variables.

        Parameters
        ----------
        q : array_like or casadi.MX or casadi.SX

        Returns
        -------
        ndarray or casadi.MX or casadi.SX
            ``scale · exp(q)`` for the log-scaled variables, ``scale · q`` for the others;
            symbolic when ``q`` is.
        """
        parts = [self.scale[i] * (ca.exp(q[i]) if self.is_log[i] else q[i])
                 for i in range(self.scale.size)]
        return ca.vertcat(*parts) if isinstance(q, ca.MX | ca.SX) else np.array(
            [float(p) for p in parts])

    def variables(self, gain_vector) -> np.ndarray:
        """Decision variables of a gain vector (clipped into the bounds).

        Parameters
        ----------
        gain_vector : array_like
            ``[kp, ki, kd]`` or the cascade's six gains.

        Returns
        -------
        ndarray
            ``q`` with :meth:`gains` ``(q)`` = ``gain_vector`` where that is within the
            bounds.
        """
        g = np.asarray(gain_vector, dtype=float)
        lower, upper = self.bounds()
        q = np.where(self.is_log, np.log(np.maximum(g, 1e-300) / self.scale), g / self.scale)
        return np.clip(q, lower, upper)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the decision variables.

        Returns
        -------
        lower, upper : ndarray
            ``∓ log(gain_range)`` for the log-scaled variables; ``0`` and ``gain_range``
            for the others.
        """
        r = math.log(self.gain_range)
        lower = np.where(self.is_log, -r, 0.0)
        upper = np.where(self.is_log, r, self.gain_range)
        return lower, upper



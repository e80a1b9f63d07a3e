"""Wire geometry and electrical resistance: the one home of l_M, the current length and R.

Pure functions of floats or CasADi expressions alike, used by
:class:`~sma_casadi.parameters.Parameters` (numbers), the symbolic
:class:`~sma_casadi.model.SMAModel` and the step-size rules of
:mod:`sma_casadi.stepsize`.
"""

from __future__ import annotations

import math

__all__ = ["martensite_length", "current_length", "resistance", "resistance_range"]


def martensite_length(surface_area, volume):
    """Martensite wire length l_M = A_s² / (4 π V) [m] (a cylinder of that area and volume).

    Parameters
    ----------
    surface_area : float or casadi.SX
        A_s [m²].
    volume : float or casadi.SX
        V [m³].

    Returns
    -------
    float or casadi.SX

    Examples
    --------
    >>> round(martensite_length(3.26e-5, 3.1e-10), 4)
    0.2728
    """
    return surface_area**2 / (4.0 * math.pi * volume)


def current_length(xi, length_martensite, stroke):
    """Wire length at martensite fraction ξ, l = l_M − stroke·(1 − ξ) [m].

    Parameters
    ----------
    xi : float or casadi.SX
        Martensite fraction.
    length_martensite : float or casadi.SX
        l_M [m].
    stroke : float or casadi.SX
        [m]

    Returns
    -------
    float or casadi.SX
    """
    return length_martensite - stroke * (1 - xi)


def resistance(xi, rho_martensite, rho_austenite, length_martensite, stroke, volume):
    """Resistance R = ρ_e l² / V with ρ_e = ξ ρ_M + (1 − ξ) ρ_A (seed Eq. 6–8) [Ω].

    Parameters
    ----------
    xi : float or casadi.SX
        Martensite fraction.
    rho_martensite, rho_austenite : float or casadi.SX
        Resistivities [Ω m].
    length_martensite : float or casadi.SX
        l_M [m].
    stroke : float or casadi.SX
        [m]
    volume : float or casadi.SX
        [m³]

    Returns
    -------
    float or casadi.SX
    """
    resistivity = xi * rho_martensite + (1 - xi) * rho_austenite
    return resistivity * current_length(xi, length_martensite, stroke)**2 / volume


def resistance_range(params) -> tuple[float, float]:
    """Smallest and largest resistance of the model's wire over ξ ∈ [0, 1] [Ω].

    R is quadratic in ξ: the ends suffice unless its vertex lies inside, so it is
    evaluated on a grid of 101 fractions.

    Parameters
    ----------
    params : Parameters
        ``rho_martensite``, ``rho_austenite``, ``wire_length``, ``stroke``, ``volume``.

    Returns
    -------
    (float, float)
        ``(R_min, R_max)`` [Ω].
    """
    values = [resistance(k / 100, params.rho_martensite, params.rho_austenite,
                         params.wire_length, params.stroke, params.volume) for k in range(101)]
    return min(values), max(values)

"""The thermal balance's terms (seed Eq. 1–2): convection and the heat it carries away.

Small pure functions, each formula's one home: the model's right-hand side, the
parameter object's helpers, the SIMC operating point and the NMPC's feedforward
all call these. Every function works on CasADi symbols and on plain floats.
"""

from __future__ import annotations

__all__ = ["convection", "heat_loss"]


def convection(temperature, h0, h1, h2):
    """Convection coefficient h(T) = h0 + h1 T + h2 T² [W/(m²·°C)].

    Parameters
    ----------
    temperature : float or casadi.SX
        T [°C].
    h0, h1, h2 : float or casadi.SX
        Coefficients [W/(m²·°C)], [W/(m²·°C²)], [W/(m²·°C³)].

    Returns
    -------
    float or casadi.SX
        h(T).

    Examples
    --------
    >>> convection(100.0, 40.0, 0.0, 0.003)
    70.0
    """
    return h0 + h1 * temperature + h2 * temperature**2


def heat_loss(temperature, h0, h1, h2, surface_area, ambient_temperature):
    """Heat carried away by convection, h(T) A_s (T − T_e) [W].

    Parameters
    ----------
    temperature : float or casadi.SX
        T [°C].
    h0, h1, h2 : float or casadi.SX
        Convection coefficients (see :func:`convection`).
    surface_area : float or casadi.SX
        A_s [m²].
    ambient_temperature : float or casadi.SX
        T_e [°C].

    Returns
    -------
    float or casadi.SX
        The loss; the electrical power that holds the wire at ``temperature``.

    Examples
    --------
    >>> round(heat_loss(76.0, 42.53, 0.0, 0.0029, 3.26e-5, 26.0), 6)
    0.097614
    """
    return convection(temperature, h0, h1, h2) * surface_area * (temperature - ambient_temperature)

"""Duhem hysteresis of the martensite fraction (Dutta & Ghorbel 2005).

ξ is the martensite fraction. The major heating curve is ξ_H = 1 − h+(T) and the
major cooling curve ξ_C = 1 − h−(T), with h± Gaussian cumulative distributions.
Every function here works on CasADi symbols and on plain floats.

Under a stress σ both curves shift by the Clausius–Clapeyron slope,
μ±(σ) = μ± + (dT/dσ)·σ (:func:`stress_shift`). With a bias spring the stress,
hence the shift s, depends on the state itself; the curves then have the
state-dependent means μ± + s(ξ, T), and :func:`martensite_rate` takes the
shift's partial derivatives so that the quasi-static solution is the implicit
major curve ξ = 1 − h(T − s(ξ, T)).
"""

from __future__ import annotations

import math

import casadi as ca

__all__ = ["austenite_curve", "curve_temperature", "curve_slope", "major_curves",
           "martensite_rate_per_kelvin", "switch_weight", "martensite_rate", "stress_shift"]

#: Floor on the band width D = ξ_H − ξ_C: in float64 the erf form gives D = 0
#: exactly in both tails, and the literal formula would return 0/0.
BAND_FLOOR = 1e-12


def austenite_curve(temperature, mu, sigma):
    """Austenite fraction on a major curve, h(T) = ½[1 + erf((T − μ)/(σ√2))].

    Parameters
    ----------
    temperature : float or casadi.SX
        T [°C].
    mu, sigma : float or casadi.SX
        Mean and spread of the curve [°C].

    Returns
    -------
    float or casadi.SX
        h(T) in [0, 1].
    """
    return 0.5 * (1.0 + ca.erf((temperature - mu) / (sigma * math.sqrt(2.0))))


def curve_temperature(xi, mu, sigma):
    """The temperature at which a major curve ξ = 1 − h(T) passes through ξ.

    T = μ + σ √2 erfinv(1 − 2ξ), the inverse of ``1 - austenite_curve``: with
    (μ+, σ+) the heating curve ξ_H, with (μ−, σ−) the cooling curve ξ_C.

    Parameters
    ----------
    xi : float or casadi.SX
        Martensite fraction, strictly inside (0, 1) (±inf at the ends).
    mu, sigma : float or casadi.SX
        Mean and spread of the curve [°C].

    Returns
    -------
    float or casadi.SX
        T [°C].

    Examples
    --------
    >>> float(curve_temperature(0.5, 73.0, 3.0))
    73.0
    """
    return mu + sigma * math.sqrt(2.0) * ca.erfinv(1 - 2 * xi)


def curve_slope(temperature, mu, sigma):
    """Slope g(T) = dh/dT of a major curve (a Gaussian density) [1/°C].

    Parameters
    ----------
    temperature : float or casadi.SX
        T [°C].
    mu, sigma : float or casadi.SX
        Mean and spread of the curve [°C].

    Returns
    -------
    float or casadi.SX
        g(T) [1/°C].
    """
    return ca.exp(-0.5 * ((temperature - mu) / sigma) ** 2) / (sigma * math.sqrt(2.0 * math.pi))


def major_curves(temperature, mu_plus, sigma_plus, mu_minus, sigma_minus):
    """Martensite fraction on the major heating and cooling curves.

    Parameters
    ----------
    temperature : float or casadi.SX
        T [°C].
    mu_plus, sigma_plus : float or casadi.SX
        Mean and spread of the heating curve [°C].
    mu_minus, sigma_minus : float or casadi.SX
        Mean and spread of the cooling curve [°C].

    Returns
    -------
    (xi_heating, xi_cooling)
        ξ_H = 1 − h+(T) and ξ_C = 1 − h−(T); ξ_H ≥ ξ_C when μ+ > μ− and σ+ = σ−
        (on heating, the wire stays martensitic up to higher temperatures).
    """
    return (1.0 - austenite_curve(temperature, mu_plus, sigma_plus),
            1.0 - austenite_curve(temperature, mu_minus, sigma_minus))


def _clamp01(x):
    return ca.fmin(ca.fmax(x, 0.0), 1.0)


def martensite_rate_per_kelvin(temperature, xi, mu_plus, sigma_plus, mu_minus, sigma_minus):
    """dξ/dT on the heating and on the cooling branch (seed Eq. 3, corrected).

    heating: dξ/dT = −g+(T)·(ξ − ξ_C)/D,  cooling: dξ/dT = −g−(T)·(ξ_H − ξ)/D, D = ξ_H − ξ_C.
    The ratios to the band width are clamped to [0, 1], which keeps the band
    ξ_C ≤ ξ ≤ ξ_H forward-invariant and the rate NaN-free where D underflows to 0.

    Parameters
    ----------
    temperature, xi : float or casadi.SX
        T [°C] and martensite fraction ξ.
    mu_plus, sigma_plus, mu_minus, sigma_minus : float or casadi.SX
        Major curve parameters [°C].

    Returns
    -------
    (slope_heating, slope_cooling)
    """
    xi_heat, xi_cool = major_curves(temperature, mu_plus, sigma_plus, mu_minus, sigma_minus)
    # D from the difference of erf's, not of 1 − h's, to avoid one needless cancellation.
    band = ca.fmax(austenite_curve(temperature, mu_minus, sigma_minus)
                   - austenite_curve(temperature, mu_plus, sigma_plus), BAND_FLOOR)
    # Heating follows ξ_H when on it and leaves ξ_C flat; cooling the converse.
    heating = -curve_slope(temperature, mu_plus, sigma_plus) * _clamp01((xi - xi_cool) / band)
    cooling = -curve_slope(temperature, mu_minus, sigma_minus) * _clamp01((xi_heat - xi) / band)
    return heating, cooling


def stress_shift(stress, clausius_clapeyron):
    """Shift of the transformation temperatures under stress, s = (dT/dσ)·σ [K].

    The one home of the Clausius–Clapeyron shift: the dynamic model
    (:meth:`sma_casadi.model.SMAModel.rate`) and the quasi-static loop fit
    (:mod:`identification.loops`) both use it.

    Parameters
    ----------
    stress : float or casadi.SX
        σ [Pa].
    clausius_clapeyron : float or casadi.SX
        dT/dσ [K/Pa].

    Returns
    -------
    float or casadi.SX
        s [K]: μ±(σ) = μ± + s.
    """
    return clausius_clapeyron * stress


def switch_weight(temperature_rate, smoothing):
    """Weight of the heating branch, w = ½(1 + tanh(Ṫ/ε)).

    Parameters
    ----------
    temperature_rate : float or casadi.SX
        Ṫ [°C/s].
    smoothing : float
        Switch width ε [°C/s].

    Returns
    -------
    float or casadi.SX
        w in [0, 1]: 1 when heating, 0 when cooling.
    """
    return 0.5 * (1.0 + ca.tanh(temperature_rate / smoothing))


def martensite_rate(temperature, temperature_rate, xi, mu_plus, sigma_plus, mu_minus,
                    sigma_minus, smoothing, weight=None, shift_slope=None):
    """dξ/dt = Ṫ · [w S+ + (1 − w) S−], the smoothed Duhem switch.

    With a state-dependent stress shift s(ξ, T) (a bias spring), pass the shifted
    means μ± + s and ``shift_slope = (∂s/∂ξ, ∂s/∂T)``: then each branch's slope S
    becomes S·(1 − ∂s/∂T)/(1 + S·∂s/∂ξ), which follows the implicit major curves
    ξ = 1 − h(T − μ − s(ξ, T)) exactly (their total derivative). Both partials are
    ≤ 0 for a spring (it pulls harder as the wire shortens), so the divisor is ≥ 1.

    Parameters
    ----------
    temperature, temperature_rate, xi
        T [°C], Ṫ [°C/s] from the thermal balance, martensite fraction ξ.
    mu_plus, sigma_plus, mu_minus, sigma_minus
        Major curve parameters [°C].
    smoothing : float
        Switch width ε [°C/s]. Ṫ multiplies the whole bracket, so an isothermal
        hold (Ṫ = 0) leaves ξ exactly unchanged whatever ε.
    weight : float, optional
        Fix the heating weight w instead (1: the heating branch, 0: the cooling
        branch). At a hold the smoothed switch averages the two branches, and its
        derivative is neither one-sided derivative; an optimiser linearising there
        asks for the branch it intends to move along.
    shift_slope : (float or casadi.SX, float or casadi.SX), optional
        (∂s/∂ξ [K], ∂s/∂T [K/K]) of the stress shift (None: no state-dependent shift).

    Returns
    -------
    float or casadi.SX
        dξ/dt [1/s].
    """
    heating, cooling = martensite_rate_per_kelvin(temperature, xi, mu_plus, sigma_plus,
                                                  mu_minus, sigma_minus)
    if shift_slope is not None:
        along, across = shift_slope
        heating = heating * (1.0 - across) / (1.0 + heating * along)
        cooling = cooling * (1.0 - across) / (1.0 + cooling * along)
    if weight is None:
        weight = switch_weight(temperature_rate, smoothing)
    return temperature_rate * (weight * heating + (1.0 - weight) * cooling)

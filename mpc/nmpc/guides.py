"""Formulation helpers: power ↔ voltage, the curve-temperature guides and the feedforward.

The NMPC's input is the normalised power u = (v / vmax)²; the guides pull the
predicted temperature towards the major curve of the reference's direction where
the hysteresis is flat (docs/nmpc.md, "Dead zones of the hysteresis").
"""

from __future__ import annotations

import casadi as ca

from sma_casadi.parameters import Parameters

from .errors import NMPCError

__all__ = ["POWER_FLOOR", "voltage_of_power", "curve_temperatures", "guide_switches",
           "cooling_time_constant", "feedforward_function"]

#: v = vmax √(u + floor): d(v²)/du ≠ 0 at u = 0, never NaN.
POWER_FLOOR = 1e-6


def voltage_of_power(power_fraction, vmax: float, floor: float):
    """v = vmax √(u + floor) for the normalised power u ≥ 0 (and vmax √floor below 0).

    ``if_else``, not ``fmax(u, 0)``: CasADi differentiates ``fmax`` at the tie u = 0
    as ½, and the plan sits at u = 0 wherever it coasts. With half the slope there,
    every Gauss–Newton step that restarts the heating after a coast doubles the power
    it asks for, raises the cost, and the line search keeps the start.

    Parameters
    ----------
    power_fraction : casadi.SX or casadi.MX
        u = (v / vmax)².
    vmax : float
        [V].
    floor : float
        Keeps d(v²)/du finite and the square root real at u = 0.

    Returns
    -------
    casadi.SX or casadi.MX
        [V].
    """
    return vmax * ca.sqrt(ca.if_else(power_fraction >= 0, power_fraction, 0) + floor)


def curve_temperatures(position_mm, params: Parameters, tlimit: float):
    """Temperatures at which the major heating and cooling curves give a position.

    The inverse of the erf curves with the logistic approximation
    Φ(z) ≈ 1/(1 + e^{−1.702 z}) of the Gaussian cdf; the guides and the feedforward
    start need no precision (|ΔΦ| < 0.01). Not (yet) the exact inverse
    :func:`sma_casadi.hysteresis.curve_temperature`: the JIT now links an ``erfinv``
    (:mod:`sma_casadi.compile`'s libm prelude), but switching moves every NMPC figure
    slightly (measured in docs/nmpc.md, "Exact curve inverse") and waits for a re-run
    of the full benchmark.

    Parameters
    ----------
    position_mm : casadi.SX or casadi.MX
        Position [mm] (clipped to 2–98 % of the stroke).
    params : Parameters
        The prediction model (stroke and the major curves' μ, σ).
    tlimit : float
        Cap on the heating-curve temperature [°C].

    Returns
    -------
    (heating, cooling)
        [°C], same shape as ``position_mm``.
    """
    fraction = ca.fmin(ca.fmax(position_mm / (1e3 * params.stroke), 0.02), 0.98)
    logit = ca.log(fraction / (1 - fraction)) / 1.702
    return (ca.fmin(params.mu_plus + params.sigma_plus * logit, tlimit),
            params.mu_minus + params.sigma_minus * logit)


def guide_switches(reference, position_now, deadband: float, rule: str = "direction"):
    """Which temperature guide is on at each node: (heat, cool), 1 or 0 per node.

    ``direction``: node 1 compares its reference with the measured position (beyond
    ``deadband``, the noise of the sensor); every later node with the reference at
    the node before it, and keeps the previous node's switches where the two are
    equal (a held reference after a step keeps the step's guide). The wire follows
    the reference along the branch of the reference's own direction, so after a
    reversal within the horizon the guide changes side with it. ``measured`` (the
    first version, kept for comparison): every node compares with the measured
    position, which across a reversal pulls the wrong way (docs/nmpc.md).

    Parameters
    ----------
    reference : casadi.SX or casadi.DM
        Node references, a column of N + 1 ≥ 2 [mm]; node 0 is now (its switches
        are those of node 1).
    position_now : casadi.SX or float
        Measured position [mm].
    deadband : float
        [mm]: ``direction`` at node 1, ``measured`` at every node.
    rule : {"direction", "measured"}
        The rule (see above).

    Returns
    -------
    heat, cool : casadi.SX or casadi.DM
        Columns like ``reference``: 1 where the heating (cooling) guide is on.

    Raises
    ------
    NMPCError
        For a reference that is not a column of at least 2 nodes, or an unknown rule.
    """
    n = reference.numel() - 1
    if n < 1 or reference.size2() != 1:
        raise NMPCError("guide_switches: reference must be a column of at least 2 nodes")
    if rule not in ("direction", "measured"):
        raise NMPCError(f"guide_rule must be 'direction' or 'measured', not {rule!r}")
    measured = (ca.if_else(reference > position_now + deadband, 1.0, 0.0),
                ca.if_else(reference < position_now - deadband, 1.0, 0.0))
    if rule == "measured":
        return measured
    heat, cool = [measured[0][1]], [measured[1][1]]  # node 1 is measured either way
    for k in range(2, n + 1):
        rising, falling = reference[k] > reference[k - 1], reference[k] < reference[k - 1]
        heat.append(ca.if_else(rising, 1.0, ca.if_else(falling, 0.0, heat[-1])))
        cool.append(ca.if_else(falling, 1.0, ca.if_else(rising, 0.0, cool[-1])))
    return ca.vertcat(heat[0], *heat), ca.vertcat(cool[0], *cool)


def cooling_time_constant(params: Parameters) -> float:
    """Thermal time constant ρ c V / (h(T) A) of the wire [s], h at mid-transformation.

    Parameters
    ----------
    params : Parameters
        The wire.

    Returns
    -------
    float
        About 0.37 s for the ``paper`` wire, 3.8 s for ``flexinol_381um``.
    """
    return params.thermal_time_constant(0.5 * (params.mu_plus + params.mu_minus))


def feedforward_function(model, params: Parameters, vmax: float, tlimit: float,
                         horizon: int) -> ca.Function:
    """The quasi-static feedforward ``(r_now, r_next) -> u``, mapped over the horizon.

    Per interval, the power that holds the wire, in steady state, at the temperature
    where the major curve of the reference's direction (heating if it rises) gives
    ``r_next`` (:func:`curve_temperatures`): the real-time iteration's start that
    knows where the wire must be cooled or heated to.

    Parameters
    ----------
    model : sma_casadi.model.SMAModel
        Provides the resistance R(T, ξ).
    params : Parameters
        The prediction model.
    vmax : float
        [V].
    tlimit : float
        Cap on the heating-curve temperature [°C].
    horizon : int
        N: the Function is mapped over N intervals (rows 1 × N in, 1 × N out).

    Returns
    -------
    casadi.Function
        ``feedforward(r_now, r_next) -> u`` in [0, 1].
    """
    stroke_mm = 1e3 * params.stroke
    r_now, r_next = ca.SX.sym("r_now"), ca.SX.sym("r_next")
    heating, cooling = curve_temperatures(r_next, params, tlimit)
    target = ca.if_else(r_next >= r_now, heating, cooling)
    xi = 1 - r_next / stroke_mm
    resistance = model.resistance(ca.vertcat(target, xi), ca.DM(params.to_vector()))
    loss = params.heat_loss(target)
    u = ca.fmin(ca.fmax(loss * resistance / vmax ** 2, 0), 1)
    return ca.Function("feedforward", [r_now, r_next], [u]).map(horizon)

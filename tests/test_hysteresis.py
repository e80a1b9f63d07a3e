"""Properties of the Duhem hysteresis (DESIGN.md, "The model"): invariant major curves,
forward-invariant band, flat reversals, no drift at Ṫ = 0, convergence of the smoothed switch.

The major curves are recomputed here with ``math.erf`` so the checks do not
rely on the functions under test.
"""

import math

import numpy as np
import pytest

from sma_casadi.hysteresis import martensite_rate, martensite_rate_per_kelvin, switch_weight
from sma_casadi.model import ModelSettings, SMAModel
from sma_casadi.parameters import preset
from sma_casadi.simulator import simulate

PRESETS = ["paper", "flexinol_381um"]
_erf = np.vectorize(math.erf)


def major_curves(p, temperature):
    """ξ_H = 1 − h+(T), ξ_C = 1 − h−(T), independently of the package."""
    t = np.asarray(temperature, dtype=float)
    h_plus = 0.5 * (1 + _erf((t - p.mu_plus) / (p.sigma_plus * math.sqrt(2))))
    h_minus = 0.5 * (1 + _erf((t - p.mu_minus) / (p.sigma_minus * math.sqrt(2))))
    return 1 - h_plus, 1 - h_minus


def gaussian(t, mu, sigma):
    return np.exp(-0.5 * ((t - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))


@pytest.fixture(scope="module")
def model():
    return SMAModel()


@pytest.fixture(scope="module")
def sharp_model():
    return SMAModel(ModelSettings(switch_smoothing=1e-6))


# Deviation from a major curve after one heating or cooling sweep is RK4 error
# (plus, at the default ε, a smoothing bias where Ṫ → 0 near steady state).
# test_curve_deviation_is_integration_error shows it shrinks with the step;
# at max_step = 1 ms it was measured at ≈ 5e-6.
CURVE_TOLERANCE = 2e-5


@pytest.mark.parametrize("name", PRESETS)
def test_major_heating_curve_is_invariant(model, name):
    p = preset(name)
    time = np.arange(0.0, 3.0, 0.01)
    start = [p.ambient_temperature, float(major_curves(p, p.ambient_temperature)[0])]
    run = simulate(p, time, np.full_like(time, 5.0), x0=start, model=model)
    assert np.all(np.diff(run.temperature) > 0), "the test needs monotonic heating"
    assert run.temperature[-1] > p.mu_plus + 2 * p.sigma_plus, "must cross the transformation"
    xi_heat, _ = major_curves(p, run.temperature)
    assert np.max(np.abs(run.martensite_fraction - xi_heat)) < CURVE_TOLERANCE


@pytest.mark.parametrize("name", PRESETS)
def test_major_cooling_curve_is_invariant(model, name):
    p = preset(name)
    hot = p.mu_minus + 6 * p.sigma_minus
    time = np.arange(0.0, 25.0, 0.01)
    start = [hot, float(major_curves(p, hot)[1])]
    run = simulate(p, time, np.zeros_like(time), x0=start, model=model)
    assert np.all(np.diff(run.temperature) <= 0), "the test needs monotonic cooling"
    assert run.temperature[-1] < p.mu_minus - 1 * p.sigma_minus
    _, xi_cool = major_curves(p, run.temperature)
    assert np.max(np.abs(run.martensite_fraction - xi_cool)) < CURVE_TOLERANCE


def test_curve_deviation_is_integration_error():
    """With a sharp switch, the deviation from ξ_H shrinks as the RK4 step shrinks."""
    p = preset("paper")
    time = np.arange(0.0, 1.5, 0.01)
    deviations = []
    for max_step in (1e-3, 2.5e-4):
        m = SMAModel(ModelSettings(switch_smoothing=1e-6, max_step=max_step))
        run = simulate(p, time, np.full_like(time, 5.0), model=m)
        deviations.append(np.max(np.abs(run.martensite_fraction
                                        - major_curves(p, run.temperature)[0])))
    assert deviations[0] < CURVE_TOLERANCE
    assert deviations[1] < deviations[0] / 4


def thermal_time_constant(p, temperature=60.0):
    convection = p.h0 + p.h1 * temperature + p.h2 * temperature**2
    return p.heat_capacity / (convection * p.surface_area)


def random_voltage(rng, tau, dt=0.01):
    """Piecewise-constant 0–24 V, half of the holds at 0 V, holds of 0.05 τ to 3 τ."""
    time = np.arange(0.0, 30 * tau, dt)
    voltage = np.empty_like(time)
    k = 0
    while k < len(time):
        hold = max(1, int(rng.uniform(0.05, 3.0) * tau / dt))
        voltage[k:k + hold] = rng.choice([0.0, rng.uniform(0.0, 24.0)])
        k += hold
    return time, voltage


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_inputs_keep_xi_in_band(model, name, seed):
    p = preset(name)
    rng = np.random.default_rng(seed)
    time, voltage = random_voltage(rng, thermal_time_constant(p))
    # Start anywhere inside the band, on either curve half of the time.
    t0 = rng.uniform(p.ambient_temperature, p.mu_plus + 2 * p.sigma_plus)
    xi_heat, xi_cool = major_curves(p, t0)
    xi0 = float(rng.choice([xi_heat, xi_cool, rng.uniform(xi_cool, xi_heat)]))
    run = simulate(p, time, voltage, x0=[t0, xi0], model=model)
    xi = run.martensite_fraction
    xi_heat, xi_cool = major_curves(p, run.temperature)
    assert np.all(np.isfinite(xi)) and np.all(np.isfinite(run.temperature))
    assert np.all(xi >= -1e-9) and np.all(xi <= 1 + 1e-9)
    assert np.all(xi <= xi_heat + CURVE_TOLERANCE)
    assert np.all(xi >= xi_cool - CURVE_TOLERANCE)
    # The run really explores the band (not stuck at one end).
    assert np.ptp(xi) > 0.5


def test_reversal_on_opposite_curve_begins_flat(model):
    """Cooling from ξ_H (and heating from ξ_C) leaves ξ unchanged at first."""
    p = preset("paper")
    theta = p.to_vector()
    for temperature in (70.0, 73.0, 76.0):
        xi_heat, xi_cool = (float(c) for c in major_curves(p, temperature))
        # v = 0: cooling at tens of °C/s, so the switch is fully on the cooling branch.
        cooling = np.asarray(model.dynamics([temperature, xi_heat], 0.0, theta)).ravel()
        assert cooling[0] < -10
        assert abs(cooling[1]) < 1e-12
        # A point on ξ_C heated hard: ξ does not move either.
        heating = np.asarray(model.dynamics([temperature, xi_cool], 10.0, theta)).ravel()
        assert heating[0] > 10
        assert abs(heating[1]) < 1e-12
    # In a simulation: heat along ξ_H to mid-stroke, then cool. The chord slope
    # Δξ/ΔT after the reversal tends to 0, unlike the major curve's slope.
    time = np.arange(0.0, 2.0, 0.001)
    heat_until = 0.38
    run = simulate(p, time, np.where(time < heat_until, 5.0, 0.0), model=model)
    k = int(round(heat_until / 0.001))
    t_rev, xi_rev = run.temperature[k], run.martensite_fraction[k]
    assert 0.2 < xi_rev < 0.8, "reversal must happen inside the transformation"
    major_slope = gaussian(t_rev, p.mu_plus, p.sigma_plus)
    chords = []
    for j in (k + 2, k + 10, k + 40):
        dt_rev = run.temperature[j] - t_rev
        assert dt_rev < 0
        chords.append(abs((run.martensite_fraction[j] - xi_rev) / dt_rev))
    assert chords[0] < 0.05 * major_slope
    assert chords[0] <= chords[1] <= chords[2]
    assert chords[2] > chords[0]


def test_isothermal_rate_is_zero():
    """dξ/dt at Ṫ = 0 is exactly zero, whatever ξ, T and ε."""
    p = preset("flexinol_381um")
    for temperature in np.linspace(-40.0, 400.0, 23):
        for xi in np.linspace(0.0, 1.0, 7):
            for eps in (1e-3, 1e-2, 1.0):
                rate = float(martensite_rate(temperature, 0.0, xi, p.mu_plus, p.sigma_plus,
                                             p.mu_minus, p.sigma_minus, eps))
                assert rate == 0.0


def test_rate_matches_design_equations():
    """Branch slopes against DESIGN.md: heating −g+(ξ−ξ_C)/D, cooling −g−(ξ_H−ξ)/D."""
    p = preset("flexinol_381um")
    rng = np.random.default_rng(7)
    for temperature in rng.uniform(30.0, 110.0, 40):
        xi_heat, xi_cool = (float(c) for c in major_curves(p, temperature))
        band = xi_heat - xi_cool
        if band < 1e-6:
            continue
        xi = rng.uniform(xi_cool, xi_heat)
        heating, cooling = (float(s) for s in martensite_rate_per_kelvin(
            temperature, xi, p.mu_plus, p.sigma_plus, p.mu_minus, p.sigma_minus))
        expected_heat = -gaussian(temperature, p.mu_plus, p.sigma_plus) * (xi - xi_cool) / band
        expected_cool = -gaussian(temperature, p.mu_minus, p.sigma_minus) * (xi_heat - xi) / band
        assert heating == pytest.approx(expected_heat, rel=1e-7, abs=1e-14)
        assert cooling == pytest.approx(expected_cool, rel=1e-7, abs=1e-14)
        # With |Ṫ| ≫ ε the smoothed switch picks exactly one branch.
        for rate in (50.0, -50.0):
            got = float(martensite_rate(temperature, rate, xi, p.mu_plus, p.sigma_plus,
                                        p.mu_minus, p.sigma_minus, 0.01))
            slope = expected_heat if rate > 0 else expected_cool
            assert got == pytest.approx(rate * slope, rel=1e-7, abs=1e-12)


def test_switch_weight():
    assert float(switch_weight(0.0, 0.01)) == 0.5
    assert float(switch_weight(1.0, 0.01)) == pytest.approx(1.0)
    assert float(switch_weight(-1.0, 0.01)) == pytest.approx(0.0)


def test_held_steady_state_does_not_drift(model):
    """A voltage that holds T constant inside the band leaves ξ where it is."""
    p = preset("paper")
    theta = p.to_vector()
    temperature, xi = 65.0, 0.4   # inside the band, away from both curves
    xi_heat, xi_cool = major_curves(p, temperature)
    assert xi_cool + 0.1 < xi < xi_heat - 0.1
    resistance = float(model.outputs([temperature, xi], 0.0, theta)[2])
    convection = p.h0 + p.h1 * temperature + p.h2 * temperature**2
    v_hold = math.sqrt(resistance * convection * p.surface_area
                       * (temperature - p.ambient_temperature))
    rate = np.asarray(model.dynamics([temperature, xi], v_hold, theta)).ravel()
    assert abs(rate[0]) < 1e-9 and abs(rate[1]) < 1e-9
    time = np.arange(0.0, 20.0, 0.01)
    run = simulate(p, time, np.full_like(time, v_hold), x0=[temperature, xi], model=model)
    assert np.max(np.abs(run.temperature - temperature)) < 1e-6
    assert np.max(np.abs(run.martensite_fraction - xi)) < 1e-9


def test_smoothing_converges_to_sharp_switch(sharp_model):
    """A heating–cooling cycle whose Ṫ crosses 0 slowly inside the transformation."""
    p = preset("paper")
    time = np.arange(0.0, 8.0, 0.01)
    voltage = 4.5 * np.sin(np.pi * time / 8.0) ** 2
    reference = simulate(p, time, voltage, model=sharp_model)
    peak = reference.temperature.max()
    assert p.mu_plus - p.sigma_plus < peak < p.mu_plus + p.sigma_plus
    errors = []
    for eps in (1.0, 0.1, 0.01, 0.001):
        run = simulate(p, time, voltage, model=SMAModel(ModelSettings(switch_smoothing=eps)))
        errors.append(np.max(np.abs(run.martensite_fraction - reference.martensite_fraction)))
    assert errors[0] > 1e-4, "the cycle must be sensitive to the smoothing"
    assert all(b <= a for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[1] < errors[0] / 10
    default_index = (1.0, 0.1, 0.01, 0.001).index(ModelSettings().switch_smoothing)
    # Far below position noise: 1e-5 of the stroke is 0.08 µm.
    assert errors[default_index] < 1e-5

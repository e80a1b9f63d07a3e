"""The symbolic model: finite everywhere (with Jacobians), steady state, preset headlines."""

import math

import casadi as ca
import numpy as np
import pytest

from sma_casadi.model import OUTPUT_NAMES, ModelSettings, SMAModel
from sma_casadi.parameters import Parameters, preset
from sma_casadi.simulator import simulate

PRESETS = ["paper", "flexinol_381um"]


@pytest.fixture(scope="module")
def model():
    return SMAModel()


@pytest.fixture(scope="module")
def coarse_model():
    """5 ms RK4 steps: enough for the seconds-slow thick wire, whose runs are long."""
    return SMAModel(ModelSettings(max_step=5e-3))


def grid():
    """T in [−40, 400] °C, ξ in [0, 1], v in [0, 24] V, as columns."""
    t, xi, v = np.meshgrid(np.linspace(-40.0, 400.0, 89), np.linspace(0.0, 1.0, 11),
                           np.linspace(0.0, 24.0, 9), indexing="ij")
    return np.vstack([t.ravel(), xi.ravel()]), v.ravel()[None, :]


def convection(p, temperature):
    return p.h0 + p.h1 * temperature + p.h2 * temperature**2


def resistance(p, xi):
    """R = ρ_e l² / V, l = l_M − stroke (1 − ξ), from the parameters alone."""
    length = p.surface_area**2 / (4 * math.pi * p.volume) - p.stroke * (1 - xi)
    return (xi * p.rho_martensite + (1 - xi) * p.rho_austenite) * length**2 / p.volume


@pytest.mark.parametrize("name", PRESETS)
def test_finite_dynamics_outputs_and_jacobians(model, name):
    states, voltages = grid()
    n = states.shape[1]
    x = ca.SX.sym("x", 2)
    v = ca.SX.sym("v")
    theta = ca.SX.sym("theta", model.n_parameters)
    everything = ca.vertcat(x, v, theta)
    xdot = model.dynamics(x, v, theta)
    y = model.outputs(x, v, theta)
    x_next = model.rk4(x, v, theta, 1e-3)
    check = ca.Function("check", [x, v, theta], [
        xdot, y, x_next, ca.jacobian(xdot, everything), ca.jacobian(y, everything),
        ca.jacobian(x_next, everything)])
    values = check.map(n)(states, voltages, preset(name).to_vector())
    labels = ["dynamics", "outputs", "rk4", "d dynamics", "d outputs", "d rk4"]
    for label, value in zip(labels, values, strict=True):
        value = np.asarray(value)
        bad = ~np.isfinite(value)
        assert not bad.any(), f"{label}: {bad.sum()} non-finite entries on the grid"


def test_outputs_rows(model):
    p = preset("paper")
    y = np.asarray(model.outputs([50.0, 0.25], 3.0, p.to_vector())).ravel()
    assert len(y) == len(OUTPUT_NAMES)
    named = dict(zip(OUTPUT_NAMES, y, strict=True))
    assert named["temperature_C"] == 50.0
    assert named["martensite_fraction"] == 0.25
    assert named["resistance_ohm"] == pytest.approx(resistance(p, 0.25), rel=1e-12)
    assert named["current_A"] == pytest.approx(3.0 / resistance(p, 0.25), rel=1e-12)
    assert named["position_mm"] == pytest.approx(1e3 * p.stroke * 0.75, rel=1e-12)


def test_thermal_balance_matches_equation(model):
    """Ṫ = (v²/R − h(T) A_s (T − T_e)) / (ρ c V) at arbitrary points."""
    p = preset("paper")
    rng = np.random.default_rng(3)
    for _ in range(20):
        temperature, xi, v = rng.uniform(0, 200), rng.uniform(0, 1), rng.uniform(0, 24)
        rate = float(model.dynamics([temperature, xi], v, p.to_vector())[0])
        expected = (v**2 / resistance(p, xi) - convection(p, temperature) * p.surface_area
                    * (temperature - p.ambient_temperature)) / p.heat_capacity
        assert rate == pytest.approx(expected, rel=1e-10, abs=1e-9)


@pytest.mark.parametrize(("name", "volts"), [("paper", 2.0), ("paper", 5.0), ("paper", 8.0),
                                             ("flexinol_381um", 1.0), ("flexinol_381um", 5.0)])
def test_steady_state_balances_heat(model, coarse_model, name, volts):
    """After a long constant voltage, v²/R = h(T) A_s (T − T_e)."""
    p = preset(name)
    model = coarse_model if name == "flexinol_381um" else model
    tau = p.heat_capacity / (convection(p, p.mu_plus) * p.surface_area)
    time = np.linspace(0.0, 40 * tau, 2001)
    run = simulate(p, time, np.full_like(time, volts), model=model)
    temperature, xi = run.temperature[-1], run.martensite_fraction[-1]
    heat_in = volts**2 / resistance(p, xi)
    heat_out = convection(p, temperature) * p.surface_area * (temperature - p.ambient_temperature)
    assert heat_in == pytest.approx(heat_out, rel=1e-6)
    assert run.resistance[-1] == pytest.approx(resistance(p, xi), rel=1e-10)
    assert abs(run.temperature[-1] - run.temperature[-100]) < 1e-6


def test_paper_preset_geometry():
    p = preset("paper")
    assert p.wire_length == pytest.approx(0.273, abs=0.001)
    assert p.wire_diameter == pytest.approx(0.038e-3, abs=0.001e-3)
    assert resistance(p, 1.0) == pytest.approx(192.0, abs=1.0)
    model = SMAModel()
    r_model = float(model.outputs(model.initial_state(p), 0.0, p.to_vector())[2])
    assert r_model == pytest.approx(192.0, abs=1.0)


def test_paper_preset_headline_at_5V(model):
    """Steady state ≈ 81 °C; the full 8 mm stroke (≥ 95 %) in about 1 s."""
    p = preset("paper")
    time = np.arange(0.0, 5.0, 0.001)
    run = simulate(p, time, np.full_like(time, 5.0), model=model)
    assert run.temperature[-1] == pytest.approx(81.0, abs=1.5)
    assert run.position[0] == 0.0
    assert run.position[-1] == pytest.approx(8.0, abs=0.1)
    reached = time[np.argmax(run.position >= 0.95 * 8.0)]
    assert run.position.max() >= 0.95 * 8.0
    assert 0.3 < reached < 1.2, f"95 % stroke after {reached:.3f} s"


def test_flexinol_preset_is_consistent_and_overheats_at_5V(coarse_model):
    p = preset("flexinol_381um")
    assert p.wire_diameter == pytest.approx(0.381e-3, rel=1e-9)
    assert p.wire_length == pytest.approx(0.273, rel=1e-9)
    assert p.volume == pytest.approx(math.pi / 4 * p.wire_diameter**2 * p.wire_length, rel=1e-12)
    tau = p.heat_capacity / (convection(p, 60.0) * p.surface_area)
    assert 1.0 < tau < 10.0, "a thick wire is seconds-slow"
    time = np.linspace(0.0, 30 * tau, 3001)
    run = simulate(p, time, np.full_like(time, 5.0), model=coarse_model)
    assert run.temperature[-1] > 90.0 + 50.0, "5 V must overheat the thick wire far above tmax"


def test_discrete_step_equals_repeated_rk4(model):
    p = preset("paper")
    theta = p.to_vector()
    step = model.discrete_step(0.01, substeps=4)
    x = [60.0, 0.7]
    expected = x
    for _ in range(4):
        expected = model.rk4(expected, 4.0, theta, 0.0025)
    assert np.allclose(np.asarray(step(x, 4.0, theta)), np.asarray(expected), rtol=0, atol=1e-14)
    default = model.discrete_step(0.01)   # ceil(0.01 / 1e-3) = 10 substeps
    ten = model.discrete_step(0.01, substeps=10)
    assert np.array_equal(np.asarray(default(x, 4.0, theta)), np.asarray(ten(x, 4.0, theta)))


def test_model_is_symbolic_in_parameters(model):
    """Jacobians with respect to θ exist and agree with finite differences."""
    p = preset("paper")
    theta = ca.SX.sym("theta", model.n_parameters)
    x_next = model.discrete_step(0.01)([72.0, 0.5], 6.0, theta)
    jac = ca.Function("j", [theta], [ca.jacobian(x_next, theta)])
    values = np.asarray(p.to_vector())
    analytic = np.asarray(jac(values))
    names = Parameters.names()
    for name in ("h0", "mu_plus", "volume"):
        i = names.index(name)
        delta = 1e-6 * abs(values[i])
        up, down = values.copy(), values.copy()
        up[i] += delta
        down[i] -= delta
        step = model.discrete_step(0.01)
        numeric = (np.asarray(step([72.0, 0.5], 6.0, up))
                   - np.asarray(step([72.0, 0.5], 6.0, down))).ravel() / (2 * delta)
        # Compared as changes caused by the perturbation, so that units do not matter.
        assert np.allclose(analytic[:, i] * delta, numeric * delta, rtol=1e-4, atol=1e-12), name
        assert np.abs(analytic[:, i] * delta).max() > 1e-9, name


def test_settings_are_frozen():
    with pytest.raises(AttributeError):
        ModelSettings().switch_smoothing = 1.0


@pytest.mark.parametrize("name", PRESETS)
def test_holding_voltage_balances_the_loss(model, name):
    """v² = loss·R holds the wire: Ṫ = 0 there; the same number from floats and SX."""
    p = preset(name)
    temperature, xi = p.mu_plus, 0.5
    v2 = float(model.holding_voltage_squared(temperature, xi, p))
    rate = model.dynamics([temperature, xi], math.sqrt(v2), p.to_vector())
    assert abs(float(rate[0])) < 1e-9
    t, x = ca.SX.sym("t"), ca.SX.sym("x")
    symbolic = ca.Function("v2", [t, x], [model.holding_voltage_squared(t, x, p)])
    assert float(symbolic(temperature, xi)) == pytest.approx(v2, rel=1e-14)

"""Real-wire model terms: thermal expansion, Clausius–Clapeyron shift, bias load and spring."""

import math

import numpy as np
import pytest

from sma_casadi.hysteresis import austenite_curve
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.simulator import simulate

MODEL = SMAModel()
CC = 1 / 6.5e6   # K/Pa


def _wire(**changes):
    return preset("flexinol_ht_500um").replace(**changes)


def test_position_includes_thermal_expansion():
    p = _wire(thermal_expansion=1.1e-5)
    x = [100.0, 0.3]
    position = float(MODEL.outputs(x, 0.0, p.to_vector())[4])
    expected = 1e3 * (p.stroke * (1 - 0.3) - 1.1e-5 * p.wire_length * (100.0 - 26.0))
    assert position == pytest.approx(expected, rel=1e-12)
    # the expansion lengthens the wire: the hot position is lower than without it
    assert position < float(MODEL.outputs(x, 0.0, _wire().to_vector())[4]) - 0.8


def test_terms_off_leave_outputs_and_rates_unchanged():
    p = preset("paper")
    for x, v in [([30.0, 1.0], 3.0), ([74.0, 0.4], 5.0), ([60.0, 0.2], 0.0)]:
        on = p.replace(thermal_expansion=0.0, clausius_clapeyron=0.0, bias_force=11.0)
        assert np.array_equal(np.asarray(MODEL.rate(x, v, p.to_vector())),
                              np.asarray(MODEL.rate(x, v, on.to_vector())))


def test_constant_load_shifts_both_curves_by_cc_sigma():
    force = 20.0
    loaded = _wire(clausius_clapeyron=CC, bias_force=force)
    shift = CC * force / loaded.wire_cross_section
    assert shift == pytest.approx(CC * loaded.wire_stress(), rel=1e-12)
    assert 10 < shift < 20
    free = _wire()
    for temperature, xi in [(90.0, 0.8), (95.0, 0.5), (70.0, 0.3)]:
        a = np.asarray(MODEL.rate([temperature + shift, xi], 0.2, loaded.to_vector())).ravel()
        b = np.asarray(MODEL.rate([temperature, xi], 0.2, free.to_vector())).ravel()
        # dξ/dT of the loaded wire at T + s is the free wire's at T (a constant load).
        assert a[1] / a[0] == pytest.approx(b[1] / b[0], rel=1e-9)
        band_loaded = np.asarray(MODEL.project_to_band([temperature + shift, 2.0],
                                                       loaded.to_vector())).ravel()
        band_free = np.asarray(MODEL.project_to_band([temperature, 2.0], free.to_vector()))
        assert band_loaded[1] == pytest.approx(float(band_free.ravel()[1]), rel=1e-12)


def test_spring_stress_rises_as_the_wire_contracts():
    p = _wire(clausius_clapeyron=CC, bias_force=20.0, bias_spring_rate=400.0)
    stresses = [p.wire_stress(1e-3 * float(MODEL.outputs([26.0, xi], 0.0, p.to_vector())[4]))
                for xi in (1.0, 0.7, 0.4, 0.0)]
    assert np.all(np.diff(stresses) > 0)
    assert stresses[-1] - stresses[0] == pytest.approx(400.0 * p.stroke / p.wire_cross_section)
    shifts = [float(MODEL.stress_shift([26.0, xi], p.to_dict())[0]) for xi in (1.0, 0.0)]
    assert shifts[1] - shifts[0] == pytest.approx(CC * 400.0 * p.stroke / p.wire_cross_section)


def test_slow_heating_follows_the_implicit_curve_under_a_spring():
    # Quasi-static heating: ξ must stay on ξ = 1 − h+(T − μ+ − s(ξ, T)), the spring
    # making the curve wider than the free wire's.
    p = _wire(clausius_clapeyron=CC, bias_force=20.0, bias_spring_rate=600.0,
              thermal_expansion=1e-5)
    time = np.arange(0, 400.0, 0.5)
    voltage = np.linspace(0.0, 9.0, len(time))
    sim = simulate(p, time, voltage)
    inside = (sim.martensite_fraction > 0.05) & (sim.martensite_fraction < 0.95)
    assert inside.sum() > 20
    shift = np.array([float(MODEL.stress_shift([t, xi], p.to_dict())[0])
                      for t, xi in zip(sim.temperature, sim.martensite_fraction, strict=True)])
    curve = 1 - np.asarray(austenite_curve(sim.temperature, p.mu_plus + shift,
                                           p.sigma_plus)).ravel()
    assert np.max(np.abs(curve - sim.martensite_fraction)[inside]) < 0.01
    width = np.ptp(sim.temperature[inside])
    free = simulate(_wire(), time, voltage)
    inside_free = (free.martensite_fraction > 0.05) & (free.martensite_fraction < 0.95)
    assert width > np.ptp(free.temperature[inside_free]) + 2.0


def test_heating_curve_state_solves_the_implicit_curve():
    p = _wire(clausius_clapeyron=CC, bias_force=20.0, bias_spring_rate=600.0)
    t, xi = MODEL.heating_curve_state(p, 110.0)
    shift = float(MODEL.stress_shift([t, xi], p.to_dict())[0])
    assert xi == pytest.approx(1 - float(austenite_curve(t, p.mu_plus + shift, p.sigma_plus)),
                               abs=1e-9)
    assert MODEL.heating_curve_state(preset("paper"), 26.0)[1] == pytest.approx(1.0)
    assert math.isclose(MODEL.heating_curve_state(preset("paper"), 73.0)[1], 0.5, abs_tol=1e-9)


def test_fit_recovers_thermal_expansion_and_clausius_clapeyron(tmp_path):
    from identification import fit
    from identification.synthetic import write_synthetic_logs

    truth = preset("paper").replace(mu_plus=58.0, mu_minus=33.0, thermal_expansion=1.2e-5,
                                    clausius_clapeyron=CC, bias_force=0.12, bias_spring_rate=5.0)
    paths = write_synthetic_logs(truth, tmp_path, kinds=("steps", "prbs"), duration=8, seed=3)
    base = truth.replace(thermal_expansion=0.0, clausius_clapeyron=0.0)
    result = fit(paths, ["thermal_expansion", "clausius_clapeyron"], base=base)
    assert result.ok
    for name in ("thermal_expansion", "clausius_clapeyron"):
        error = abs(result.values[name] - getattr(truth, name))
        assert error < 4 * result.std[name]
        assert error < 0.03 * getattr(truth, name)
    fixed = result.to_json()["fixed"]
    assert fixed["bias_force"] == 0.12 and fixed["bias_spring_rate"] == 5.0
    assert result.parameters.thermal_expansion == result.values["thermal_expansion"]


def test_base_model_is_built_without_the_terms_only_when_they_are_all_off():
    from sma_casadi.model import ModelSettings

    settings = ModelSettings()
    assert settings.wire_terms
    assert not settings.for_parameters(preset("paper")).wire_terms
    assert settings.for_parameters(preset("paper"), ["thermal_expansion"]).wire_terms
    assert settings.for_parameters(preset("paper").replace(bias_force=0.1)).wire_terms
    base = SMAModel(settings.for_parameters(preset("paper")))
    theta = preset("paper").to_vector()
    for x, v in [([30.0, 1.0], 3.0), ([74.0, 0.4], 5.0), ([60.0, 0.2], 0.0)]:
        assert np.array_equal(np.asarray(base.rk4(x, v, theta, 1e-3)),
                              np.asarray(MODEL.rk4(x, v, theta, 1e-3)))
        assert np.array_equal(np.asarray(base.outputs(x, v, theta)),
                              np.asarray(MODEL.outputs(x, v, theta)))


def _fit_initial_state(params, t0, est=("mu_plus",)):
    """The fit's initial state (T0, ξ0) and ∂ξ0/∂(μ+, T0) from its CasADi function."""
    from identification.integration import model_functions
    from sma_casadi.model import ModelSettings
    from sma_casadi.parameters import Parameters

    index = tuple(Parameters.names().index(name) for name in est)
    initial = model_functions(index, ModelSettings(), jit=False,
                              initial_direction=True)["initial"]
    theta = np.asarray(params.to_vector(), dtype=float)
    out = np.asarray(initial(theta[list(index)], np.ones(len(index)), theta, t0, 1.0)).ravel()
    return out[:2], out[2:].reshape(len(index) + 1, 2).T


def test_fit_starts_a_warm_log_on_the_loaded_heating_curve_as_simulate_does():
    p = _wire(clausius_clapeyron=CC, bias_force=20.0, bias_spring_rate=600.0)
    for t0 in (100.0, 110.0, 118.0):
        x0, sens = _fit_initial_state(p, t0)
        assert x0[1] == pytest.approx(MODEL.heating_curve_state(p, t0)[1], abs=1e-12)
        # the unloaded curve would start it elsewhere: the load matters here
        assert abs(x0[1] - (1 - float(austenite_curve(t0, p.mu_plus, p.sigma_plus)))) > 0.05
        # its derivatives are those of the implicit curve (central differences)
        step = 1e-5
        for column, change in ((0, {"mu_plus": p.mu_plus + step}), (1, None)):
            up = (MODEL.heating_curve_state(p.replace(**change), t0) if change
                  else MODEL.heating_curve_state(p, t0 + step))[1]
            down_change = {"mu_plus": p.mu_plus - step}
            down = (MODEL.heating_curve_state(p.replace(**down_change), t0) if change
                    else MODEL.heating_curve_state(p, t0 - step))[1]
            assert sens[1, column] == pytest.approx((up - down) / (2 * step), rel=1e-5, abs=1e-9)


def test_fit_initial_state_without_a_load_is_exactly_the_unloaded_curve():
    p = preset("paper")
    for t0 in (26.0, 60.0, 73.0, 80.0):
        x0, _ = _fit_initial_state(p, t0)
        assert x0[1] == 1.0 - float(austenite_curve(t0, p.mu_plus, p.sigma_plus))
        assert MODEL.heating_curve_state(p, t0)[1] == x0[1]

"""Self-sensing EKF: convergence, zero voltage, honest covariance, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import CascadeGains, ControllerLimits, PIDGains
from sma_casadi.errors import InputError
from sma_casadi.estimator import (
    EstimatorSettings,
    ExtendedKalmanFilter,
    SensingSettings,
    bench_factory,
    estimate_signals,
)
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine, Step
from sma_casadi.simulator import simulate

PARAMS = preset("paper")
DT = 0.01
# Fixed gains, close to the SIMC rule's, so the closed-loop tests skip its step tests.
GAINS = CascadeGains(outer=PIDGains(0.6, 42.0), inner=PIDGains(0.78, 9.7))


def _noisy_readings(resistance, voltage, std, seed):
    rng = np.random.default_rng(seed)
    return voltage / (resistance + std * rng.standard_normal(len(resistance)))


def _truth_with_process_noise(voltage, q_temperature, seed):
    """Plant run whose thermal balance has white noise of intensity q [°C/√s]."""
    rng = np.random.default_rng(seed)
    model = SMAModel()
    step = model.discrete_step(DT)
    theta = PARAMS.to_vector()
    x = np.array(model.initial_state(PARAMS))
    states = np.empty((2, len(voltage)))
    for k, v in enumerate(voltage):
        states[:, k] = x
        x = np.asarray(step(x, v, theta)).ravel()
        x[0] += q_temperature * np.sqrt(DT) * rng.standard_normal()
    resistance = np.asarray(model.outputs.map(len(voltage))(states, 0, theta))[2]
    return states, resistance


@pytest.mark.parametrize("x0", [(65.0, 0.5), (80.0, 0.05)])
def test_converges_from_wrong_initial_estimate(x0):
    time = np.arange(0.0, 4.0, DT)
    voltage = 3.2 + 1.5 * np.sin(2 * np.pi * 0.3 * time)
    sim = simulate(PARAMS, time, voltage, x0=list(x0))
    current = _noisy_readings(sim.resistance, voltage, 0.15, seed=1)
    est = estimate_signals(PARAMS, time, voltage, current)  # prior: ambient, martensite
    t_err = np.abs(est.temperature - sim.temperature)
    x_err = np.abs(est.position - sim.position)
    assert t_err[0] > 10  # one reading fixes ξ, not T: the prior really is wrong
    late = time >= 2.0
    assert t_err[late].max() < 1.5
    assert x_err[late].max() < 0.15
    # the reported uncertainty shrank from the prior's and covers the error
    assert est.temperature_std[late].max() < 0.2 * est.temperature_std[0]
    assert np.mean(t_err[late] <= 2 * est.temperature_std[late]) > 0.9


def test_band_projection_speeds_up_convergence():
    time = np.arange(0.0, 1.0, DT)
    voltage = np.full_like(time, 3.0)
    sim = simulate(PARAMS, time, voltage, x0=[65.0, 0.5])
    current = _noisy_readings(sim.resistance, voltage, 0.15, seed=2)
    errors = {}
    for projection in (True, False):
        est = estimate_signals(PARAMS, time, voltage, current,
                               EstimatorSettings(band_projection=projection))
        errors[projection] = np.abs(est.temperature - sim.temperature)[time >= 0.3].mean()
    assert errors[True] < 0.5 * errors[False]


def test_zero_voltage_rows_are_prediction_only():
    time = np.arange(0.0, 8.0, DT)
    voltage = np.where((time >= 0.5) & (time < 3.0), 5.0, 0.0)
    sim = simulate(PARAMS, time, voltage)
    current = _noisy_readings(sim.resistance, voltage, 0.15, seed=3)
    current[voltage == 0] = 0.0  # no voltage, no current
    est = estimate_signals(PARAMS, time, voltage, current)
    off = voltage == 0
    assert np.all(np.isnan(est.resistance[off])) and np.all(np.isfinite(est.resistance[~off]))
    # without readings ξ's uncertainty grows, but the thermal model with the known
    # (zero) power still carries T and ξ through the cooling
    cooling = time >= 3.0
    assert est.martensite_fraction_std[cooling][-1] > 3 * est.martensite_fraction_std[
        (time > 2.0) & (time < 3.0)].max()
    assert np.abs(est.temperature - sim.temperature)[cooling].max() < 2.0
    assert np.abs(est.position - sim.position)[cooling].max() < 0.3


def test_filter_ignores_missing_or_zero_readings():
    ekf = ExtendedKalmanFilter(PARAMS)
    before = ekf.covariance.copy()
    assert not ekf.update(0.0, 0.0)
    assert not ekf.update(1.0, float("nan"))
    assert not ekf.update(0.01, 1e-4)  # below min_reading_voltage
    np.testing.assert_array_equal(ekf.covariance, before)
    assert ekf.update(1.0, 1.0 / 190.0) and ekf.readings_used == 1


def test_uncertainty_is_consistent_with_error():
    """Truth with the filter's own process noise: normalised errors are ~ N(0, 1)."""
    settings = EstimatorSettings()
    time = np.arange(0.0, 12.0, DT)
    voltage = np.clip(3.2 + 2.0 * np.sin(2 * np.pi * 0.2 * time), 0, None)
    states, resistance = _truth_with_process_noise(voltage, settings.temperature_process_noise,
                                                   seed=4)
    current = _noisy_readings(resistance, voltage, settings.resistance_noise, seed=5)
    est = estimate_signals(PARAMS, time, voltage, current, settings)
    keep = time > 2.0
    for mean, std, truth in ((est.temperature, est.temperature_std, states[0]),
                             (est.martensite_fraction, est.martensite_fraction_std, states[1])):
        z = (mean - truth)[keep] / std[keep]
        assert 0.5 < np.mean(z**2) < 2.5
        assert 0.88 < np.mean(np.abs(z) <= 2) <= 1.0
    # honest about observability: T is least certain where ξ is saturated (R blind to T)
    dead = keep & (states[1] > 0.995)
    transforming = keep & (states[1] > 0.1) & (states[1] < 0.9)
    assert dead.sum() > 100 and transforming.sum() > 100
    assert est.temperature_std[dead].mean() > 1.5 * est.temperature_std[transforming].mean()


def test_settings_are_validated():
    with pytest.raises(InputError):
        EstimatorSettings(resistance_noise=-1.0)
    with pytest.raises(InputError):
        EstimatorSettings(resistance_noise=0.0, current_noise=0.0)
    with pytest.raises(InputError):
        SensingSettings(minimum_voltage=-0.1)


def test_selfsensing_controller_reads_only_voltage_and_current():
    limits = ControllerLimits()
    rng = np.random.default_rng(0)
    samples = [{"voltage_V": 0.0, "current_A": 0.0}]
    samples += [{"voltage_V": v, "current_A": v / 200.0} for v in rng.uniform(0.5, 5, 30)]
    outputs = []
    for garbage in (0.0, 1e3):
        controller = bench_factory("cascade_selfsensing", PARAMS, limits, GAINS)
        seen = [{**s, "position_mm": garbage, "temperature_C": -garbage} for s in samples]
        controller.reset(seen[0], 0.0)
        outputs.append([controller.step(k * DT, s, [4.0]) for k, s in enumerate(seen)])
    assert outputs[0] == outputs[1]
    assert min(outputs[0]) >= SensingSettings().minimum_voltage


def test_closed_loop_zero_voltage_case_keeps_sensing():
    """Reference drops to 0 mm: the sensor cascade would apply 0 V; self-sensing keeps v_sense."""
    sensing = SensingSettings(minimum_voltage=0.5)
    controller = bench_factory("cascade_selfsensing", PARAMS, ControllerLimits(), GAINS,
                               sensing=sensing)
    run = run_closed_loop(controller, PARAMS, Step(final=0.0, at=3.0, initial=5.0, duration=8.0),
                          ClosedLoopSettings())
    est = controller.estimates()
    assert run.voltage.min() >= sensing.minimum_voltage - 1e-12
    assert np.isfinite(est.resistance[1:]).all()  # a reading at every step after the first
    cooled = run.time > 6.0
    assert run.position[cooled].max() < 0.2
    assert run.temperature[cooled].max() < 50.0
    assert np.abs(est.temperature - run.temperature)[run.time > 1.0].max() < 2.0
    assert np.abs(est.position - run.position)[run.time > 1.0].max() < 0.15


def test_selfsensing_cascade_tracks_close_to_sensor_cascade():
    from sma_casadi.controllers import CascadePIDController

    reference = Sine(0.1)
    loop = ClosedLoopSettings(duration=12.0)
    sensors = run_closed_loop(CascadePIDController(GAINS, ControllerLimits()), PARAMS,
                              reference, loop)
    controller = bench_factory("cascade_selfsensing", PARAMS, ControllerLimits(), GAINS)
    selfsensing = run_closed_loop(controller, PARAMS, reference, loop)
    assert selfsensing.controller == "cascade_selfsensing"
    assert selfsensing.metrics.rmse_mm < 1.5 * sensors.metrics.rmse_mm
    assert selfsensing.metrics.max_temperature_C < ControllerLimits().tmax + 2.0
    assert np.isfinite(selfsensing.inner_reference).all()  # the cascade's T references
    # the result reports the true plant, not the estimate
    est = controller.estimates()
    assert not np.allclose(est.position, selfsensing.position)


def test_estimated_position_includes_thermal_expansion():
    wire = PARAMS.replace(thermal_expansion=1e-5)
    voltage = np.r_[np.zeros(10), np.full(190, 6.0)]
    truth = simulate(wire, np.arange(200) * DT, voltage)
    ekf = ExtendedKalmanFilter(wire)
    ekf.reset()
    for k in range(len(voltage)):
        ekf.predict(voltage[k], DT)
        ekf.update(voltage[k], voltage[k] / truth.resistance[k])
    p = SMAModel.unpack(wire.to_vector())
    expected = float(SMAModel.position_mm([ekf.temperature, ekf.martensite_fraction], p))
    assert ekf.position_mm == pytest.approx(expected, abs=1e-12)
    without = 1e3 * wire.stroke * (1 - ekf.martensite_fraction)
    assert abs(ekf.position_mm - without) > 0.05          # the expansion is in it (hot wire)
    # the std propagates the covariance through the position's gradient in (T, ξ)
    h = 1e-6
    grad = [(SMAModel.position_mm(np.add([ekf.temperature, ekf.martensite_fraction], d), p)
             - SMAModel.position_mm(np.subtract([ekf.temperature, ekf.martensite_fraction], d),
                                    p)) / (2 * h) for d in ([h, 0.0], [0.0, h])]
    grad = np.asarray(grad, dtype=float)
    expected_std = float(np.sqrt(grad @ ekf.covariance @ grad))
    assert ekf.std["position_mm"] == pytest.approx(expected_std, rel=1e-6)

"""Offset-free NMPC: detectability, no steady offset under a constant mismatch, a delayed plant."""

import dataclasses
import math

import numpy as np
import pytest

from mpc.codegen import CodegenError, nmpc_spec
from mpc.nmpc import NMPC, NMPCController, NMPCError, NMPCSettings
from mpc.nmpc.disturbance import DisturbanceEstimator, detectability
from mpc.nmpc.settings import DisturbanceSettings
from sma_casadi.controllers import ControllerLimits
from sma_casadi.hysteresis import major_curves
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.plants import Delayed, model_plant, run_with_plant

PARAMS = preset("paper")
LIMITS = ControllerLimits()
OFFSET_FREE = NMPCSettings(offset_free=True)


class Ramp:
    """2 mm + 0.75 mm/s for 4 s: a slow reference the wire follows on its heating curve."""

    period = 4.0

    def default_duration(self):
        return 4.0

    def __call__(self, t):
        return 2.0 + 0.75 * np.asarray(t, dtype=float)


@pytest.fixture(scope="module")
def formulation():
    return NMPC(PARAMS, LIMITS, OFFSET_FREE).formulation


def _curves(temperature):
    p = PARAMS
    heat, cool = major_curves(temperature, p.mu_plus, p.sigma_plus, p.mu_minus, p.sigma_minus)
    return float(heat), float(cool)


def _holding_voltage(temperature, xi):
    return math.sqrt(float(SMAModel().holding_voltage_squared(temperature, xi, PARAMS)))


@pytest.mark.parametrize("temperature", [60.0, 68.0, 75.0])
def test_filter_system_detectable_on_both_branches(formulation, temperature):
    heat, cool = _curves(temperature)
    hold = _holding_voltage(temperature, heat)
    points = {"heating": ((temperature, heat), hold + 1.0),
              "cooling": ((temperature, cool), 0.0),
              "hold": ((temperature, heat), hold)}
    for name, (state, voltage) in points.items():
        check = detectability(formulation, state, voltage)
        # The filter's (T, d_a, d_y) with the outputs (T, position): PBH rank 3 at λ = 1.
        assert check["filter_rank"] == check["filter_size"] == 3, (name, check)
        # output_disturbance=False: (T, ξ, d_a) with ξ read from the position.
        assert check["heat_only_rank"] == check["heat_only_size"] == 3, (name, check)
        if name == "heating":
            assert check["temperature_rate"] > 0 and check["martensite_rate"] < 0
        if name == "cooling":
            assert check["temperature_rate"] < 0
    # At a hold ξ and d_y both have eigenvalue 1 and reach the outputs through one
    # combination: the full augmented system (T, ξ, d_a, d_y) is not detectable.
    held = detectability(formulation, (temperature, heat), hold)
    assert held["full_rank"] == 3 < held["full_size"]


def _final_error(controller, plant_params, seconds=1.0):
    run = run_with_plant(controller, model_plant(plant_params), Ramp(), LIMITS.sample_time)
    last = run.time >= run.time[-1] - seconds
    return float(np.mean(run.position[last] - run.reference[last])), run


LEAKY = dataclasses.replace(PARAMS, h0=0.85 * PARAMS.h0)


@pytest.fixture(scope="module")
def plain_error():
    return _final_error(NMPCController(PARAMS, LIMITS), LEAKY)[0]


@pytest.mark.parametrize("output_disturbance", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_constant_heat_leak_tracked_without_offset(plain_error, output_disturbance):
    # h0 −15 %: the plant loses less heat than the model at every temperature.
    plain = plain_error
    settings = NMPCSettings(offset_free=True, disturbance=DisturbanceSettings(
        output_disturbance=output_disturbance))
    controller = NMPCController(PARAMS, LIMITS, settings)
    offset_free, run = _final_error(controller, LEAKY)
    # Measured: 0.0001 mm against 0.1–0.3 mm without the disturbance model. The bound
    # is ten position-sensor noise levels of the estimator (0.01 mm), far below the
    # plain NMPC's offset and a hundred times below the ramp's 7.5 mm per 10 s.
    assert abs(offset_free) < 0.01
    assert abs(plain) > 10 * abs(offset_free) and abs(plain) > 0.05
    assert controller.failures == 0
    assert run.temperature.max() <= LIMITS.tmax
    # The heat-balance disturbance it found has the sign of the leak: extra heat in.
    assert controller.estimator.heat_disturbance > 0


def _delayed_run(settings):
    controller = NMPCController(PARAMS, LIMITS, settings)

    def factory(sample_time):
        return Delayed(model_plant(PARAMS)(sample_time), 1)

    run = run_with_plant(controller, factory, Ramp(), LIMITS.sample_time)
    last = run.time >= 3.0  # the cold start reaches the ramp after ~2.5 s
    error = run.position[last] - run.reference[last]
    assert np.all(np.isfinite(run.voltage))
    assert run.temperature.max() <= LIMITS.tmax
    assert controller.failures <= 0.01 * run.time.size
    return float(np.sqrt(np.mean(error**2))), float(np.max(np.abs(error)))


def test_delayed_plant_stays_stable():
    # Told the one-sample delay: measured 0.007 mm (a one-sample lag of the ramp is
    # 0.0075 mm); an unstable loop would diverge or oscillate by millimetres.
    told = NMPCSettings(offset_free=True, disturbance=DisturbanceSettings(measurement_delay=1))
    rmse, _ = _delayed_run(told)
    assert rmse < 0.05


@pytest.mark.slow
def test_delay_not_told_stays_bounded():
    # Not told, the loop settles into a bounded oscillation (measured: RMSE 0.48 mm,
    # peaks 0.9 mm; the plain NMPC's, without a filter: peaks 2.7 mm), within tmax.
    rmse, peak = _delayed_run(OFFSET_FREE)
    assert rmse < 1.0 and peak < 2.0


def test_without_temperature_reading_the_filter_predicts_temperature():
    formulation = NMPC(PARAMS, LIMITS, OFFSET_FREE).formulation
    estimator = DisturbanceEstimator(formulation)
    estimator.reset(float("nan"), 0.0)
    assert estimator.state[0] == PARAMS.ambient_temperature
    for _ in range(50):
        estimator.update(3.0, float("nan"), 0.0)
    # Heated open-loop by 3 V for 0.5 s, the heat disturbance untouched (nothing sees it).
    assert estimator.state[0] > PARAMS.ambient_temperature + 5
    assert estimator.state[2] == 0.0
    assert np.all(np.isfinite(estimator.covariance))


def test_position_reading_required():
    controller = NMPCController(PARAMS, LIMITS, OFFSET_FREE)
    with pytest.raises(NMPCError, match="position"):
        controller.reset({"temperature_C": 26.0, "position_mm": float("nan"), "voltage_V": 0.0})


@pytest.mark.parametrize("bad", [{"position_noise": 0.0}, {"ambient_process_noise": -1.0},
                                 {"measurement_delay": -1}, {"temperature_noise": math.inf}])
def test_bad_disturbance_settings(bad):
    with pytest.raises(NMPCError):
        DisturbanceSettings(**bad)


def test_codegen_refuses_offset_free():
    nmpc = NMPC(PARAMS, LIMITS, NMPCSettings(offset_free=True, compile_stages=False))
    with pytest.raises(CodegenError, match="offset-free"):
        nmpc_spec(nmpc)
    with pytest.raises(NMPCError, match="offset_free"):
        nmpc.codegen_function()


def test_default_is_the_plain_nmpc():
    assert NMPCSettings().offset_free is False
    assert NMPCController(PARAMS, LIMITS).estimator is None


def test_self_sensing_nmpc_runs_offset_free():
    from mpc.selfsensing import bench_factory
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
    from sma_casadi.reference import Sine

    controller = bench_factory("nmpc_selfsensing", PARAMS, LIMITS, nmpc_settings=OFFSET_FREE)
    run = run_closed_loop(controller, PARAMS, Sine(0.5), ClosedLoopSettings(duration=1.0))
    assert np.all(np.isfinite(run.voltage))
    assert run.voltage.min() >= controller.sensing.minimum_voltage - 1e-12
    assert run.position.max() > 1.0  # it heats from the cold start on the estimates
    assert controller.inner.estimator is not None

"""NMPC: leaves v = 0 from the cold start, tracks, keeps its limits, falls back, bench contract."""

import json

import numpy as np
import pytest

from mpc.nmpc import NMPC, NMPCController, NMPCError, NMPCSettings
from mpc.transcription import DirectCollocation, MultipleShooting
from sma_casadi.bench import BenchSettings, run_benchmark
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

PARAMS = preset("paper")
LIMITS = ControllerLimits()
FAST = NMPCSettings()


@pytest.fixture(scope="module")
def slow_sine_run():
    controller = NMPCController(PARAMS, LIMITS, FAST, keep_plans=True)
    run = run_closed_loop(controller, PARAMS, Sine(0.1), ClosedLoopSettings(duration=4.0))
    return controller, run


def test_leaves_zero_from_cold_start(slow_sine_run):
    _, run = slow_sine_run
    # Cold and fully martensitic: the hysteresis is flat there, yet the NMPC heats at once.
    assert run.martensite_fraction[0] == 1.0
    assert run.voltage[0] > 1.0
    assert run.position[50] > 1.0


def test_tracks_slow_sine(slow_sine_run):
    from sma_casadi.tuning_rules import default_controller

    _, run = slow_sine_run
    cascade = run_closed_loop(default_controller("cascade", PARAMS, LIMITS), PARAMS, Sine(0.1),
                              ClosedLoopSettings(duration=4.0))
    settled = run.time >= 1.0

    def rmse(result):
        return np.sqrt(np.mean((result.position[settled] - result.reference[settled])**2))

    assert rmse(run) < 0.5 and rmse(run) < rmse(cascade)


def test_constraints_hold(slow_sine_run):
    controller, run = slow_sine_run
    assert np.all(run.voltage >= 0.0) and np.all(run.voltage <= LIMITS.vmax + 1e-9)
    assert run.temperature.max() <= LIMITS.tmax + 0.5
    assert controller.failures <= 0.01 * run.time.size  # fallbacks are rare


def test_gradient_dead_zone_is_real():
    """Without the formulation's fixes a cold start is a stationary point: ∂position/∂v = 0."""
    import casadi as ca

    from sma_casadi.model import SMAModel

    model = SMAModel()
    v = ca.SX.sym("v")
    x1 = model.discrete_step(0.01)([PARAMS.ambient_temperature, 1.0], v, PARAMS.to_vector())
    slope = ca.Function("s", [v], [ca.jacobian(model.outputs(x1, v, PARAMS.to_vector())[4], v)])
    assert abs(float(slope(0.0))) < 1e-12


def test_failed_solve_falls_back_to_shifted_plan(monkeypatch):
    controller = NMPCController(PARAMS, LIMITS, FAST)
    sample = {"position_mm": 0.0, "temperature_C": 26.0, "current_A": 0.0, "voltage_V": 0.0}
    preview = np.full(controller.preview_length, 4.0)
    controller.reset(sample)
    first = controller.step(0.0, sample, preview)
    expected_warm = controller.warm.copy()
    problem = controller.problem
    expected = LIMITS.vmax * np.sqrt(np.clip(expected_warm[problem.layout.power[0]], 0, 1))

    def broken(state, reference, warm):  # a QP that returned garbage
        nan = np.full(problem.n_warm, np.nan)
        return np.nan, nan, nan, np.nan, np.nan

    monkeypatch.setattr(problem, "solver", broken)
    voltage = controller.step(0.01, sample, preview)
    assert controller.failures == 1
    assert voltage == pytest.approx(expected)
    assert first > 0 and np.isfinite(voltage)
    np.testing.assert_allclose(controller.warm[:problem.n_w],
                               problem.shift(expected_warm)[:problem.n_w])


def _merit_and_defects(problem):
    import casadi as ca

    symbols = problem.symbols
    merit = ca.Function("merit", [symbols.w, symbols.p],
                        [ca.sumsqr(symbols.residuals) + symbols.linear_cost])
    defects = ca.Function("g", [symbols.w, symbols.p], [symbols.g])
    return merit, defects


def test_rti_linearises_at_a_simulation_and_never_raises_the_cost():
    """The linearisation point satisfies the dynamics exactly; the accepted plan is
    never worse (nonlinear cost) than that point, whatever the warm start."""
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=8))
    merit, defects = _merit_and_defects(problem)
    direction = problem.rti.direction
    equality = problem.layout.lbg == problem.layout.ubg
    rng = np.random.default_rng(3)
    for state in ([26.0, 1.0], [60.0, 0.7], [75.8, 0.14], [44.0, 0.86]):
        reference = np.linspace(1.0, 7.0, 9)[::rng.choice([-1, 1])]
        warm = problem.initial_warm_start(state)
        warm[problem.layout.power] = rng.uniform(0, 1, problem.settings.horizon)
        parameters = problem.parameters(state, reference, warm[-1])
        w_bar, _ = direction(state, reference, warm)
        g = np.asarray(defects(w_bar, parameters)).ravel()
        np.testing.assert_allclose(g[equality], 0.0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(w_bar).ravel()[:2], state)
        plan, solution = problem.solve(state, reference, warm)
        assert plan.success
        w_new = solution[:problem.n_w]
        assert float(merit(w_new, parameters)) <= float(merit(w_bar, parameters)) + 1e-9
        np.testing.assert_allclose(np.asarray(defects(w_new, parameters)).ravel()[equality],
                                   0.0, atol=1e-9)


def test_plan_holding_at_the_top_of_a_reversal_cools():
    """At the top, with the reference turning down, the wire moves only after ~26 °C of
    cooling. The smoothed switch's Jacobian at a hold promised motion at once, and the
    plan kept the power on; with one-sided Jacobians and a coasting start it cools."""
    problem = NMPC(PARAMS, LIMITS)
    state = [75.8, 0.137]  # on the heating curve, 6.9 mm
    hold = 0.21  # the power that holds 75.8 °C
    reference = 4 + 3 * np.cos(2 * np.pi * 0.2 * (1.0 + problem.node_times))
    warm = problem.initial_warm_start(state)
    warm[problem.layout.power] = hold
    warm[-1] = hold
    plan, _ = problem.solve(state, reference, warm)
    assert plan.success and plan.power_fraction[0] < 0.5 * hold
    smoothed = NMPC(PARAMS, LIMITS, NMPCSettings(branch_jacobians=False, coast_fractions=(),
                                                 feedforward_start=False))
    plan, _ = smoothed.solve(state, reference, warm)
    assert plan.power_fraction[0] == pytest.approx(hold, abs=0.02)  # the trap is real


def test_guides_follow_the_direction_of_the_reference_across_a_reversal():
    """Descending towards the bottom of a sine: after the bottom the wire must be heated.
    The first rule (side of the measured position) kept the cooling guide on there."""
    import casadi as ca

    from mpc.nmpc import guide_switches

    reference = ca.DM([4.5, 4.4, 3.0, 1.5, 1.0, 1.5, 3.0])  # node 0 = now
    heat, cool = (np.asarray(ca.DM(v)).ravel() for v in guide_switches(reference, 4.5, 0.05))
    np.testing.assert_array_equal(cool[1:], [1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(heat[1:], [0, 0, 0, 0, 1, 1])
    heat, cool = (np.asarray(ca.DM(v)).ravel() for v in guide_switches(reference, 4.5, 0.05,
                                                              "measured"))
    np.testing.assert_array_equal(cool[1:], [1, 1, 1, 1, 1, 1])  # the wrong way
    assert not heat.any()
    # Node 1 compares with the measurement, beyond the deadband: far below the
    # reference (the cold start) it heats even where the reference falls.
    heat, _ = (np.asarray(ca.DM(v)).ravel() for v in guide_switches(reference, 0.0, 0.05))
    assert heat[1] == 1
    heat, cool = (np.asarray(ca.DM(v)).ravel() for v in guide_switches(reference, 4.42, 0.05))
    assert heat[1] == cool[1] == 0
    with pytest.raises(NMPCError, match="guide_rule"):
        guide_switches(reference, 4.5, 0.05, "nearest")
    # A held reference after a step keeps the step's guide at every node.
    heat, cool = (np.asarray(ca.DM(v)).ravel()
                  for v in guide_switches(ca.DM([6.0, 2, 2, 2]), 6.0, 0.05))
    np.testing.assert_array_equal(cool, [1, 1, 1, 1])
    assert not heat.any()


def test_power_has_its_full_slope_at_zero():
    """v² = vmax² (u + floor) has slope vmax² at u = 0, where every coasting plan sits
    (``fmax(u, 0)`` gave ½ there, and each step restarting the heating overshot)."""
    import casadi as ca

    from mpc.nmpc import voltage_of_power

    u = ca.SX.sym("u")
    slope = ca.Function("slope", [u], [ca.jacobian(voltage_of_power(u, 10.0, 1e-6) ** 2, u)])
    assert float(slope(0.0)) == pytest.approx(100.0)
    assert float(slope(0.3)) == pytest.approx(100.0)
    assert float(voltage_of_power(ca.DM(-0.5), 10.0, 1e-6)) == pytest.approx(10.0 * 1e-3)


def test_node_reference_averages_over_the_interval():
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=4, interval=0.05))
    preview = np.arange(problem.preview_length, dtype=float)
    nodes = problem.node_reference(preview)
    # Nodes 0 and 1 are one sample apart: exact; later ones: a centred mean (= the
    # sample itself for a ramp, except at the clipped end of the preview).
    np.testing.assert_allclose(nodes[:4], problem.node_samples[:4])
    fast = np.where(np.arange(problem.preview_length) % 2 == 0, 1.0, -1.0)
    assert abs(problem.node_reference(fast)[2]) < 0.25  # an alternating input averages out


def test_graded_grid_grows_and_keeps_the_horizon():
    from mpc.nmpc import graded_multiples

    multiples = graded_multiples(20, 96)
    assert multiples[0] == 1 and bool(np.all(np.diff(multiples) >= 0))
    assert abs(sum(multiples) - 96) <= 3
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(grid="graded", compile_stages=False))
    assert problem.intervals[0] == LIMITS.sample_time
    assert problem.node_times[-1] == pytest.approx(NMPC(PARAMS, LIMITS).node_times[-1], abs=0.03)


def test_shift_moves_uniform_blocks():
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=5, interval=0.01))
    warm = np.arange(problem.n_warm, dtype=float)
    shifted = problem.shift(warm)
    stage = problem.layout.stage_w
    np.testing.assert_allclose(shifted[:stage], warm[stage:2 * stage])
    assert problem.preview_length == 6


def test_rti_refuses_collocation_with_a_clear_error():
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=4, interval=0.05,
                                                transcription=DirectCollocation(2)))
    with pytest.raises(NMPCError, match="shooting"):
        problem.rti  # noqa: B018


def test_collocation_is_pluggable():
    settings = NMPCSettings(horizon=6, interval=0.05, transcription=DirectCollocation(3),
                            solver="ipopt", max_iter=200)
    problem = NMPC(PARAMS, LIMITS, settings)
    state = [60.0, 1.0]
    plan, _ = problem.solve(state, np.full(7, 4.0), problem.initial_warm_start(state))
    assert plan.success and plan.voltage > 0
    # The collocation polynomial agrees with a fine RK4 simulation of the planned inputs.
    from sma_casadi.model import SMAModel

    model = SMAModel(settings.model)
    x = np.array(state)
    for k, length in enumerate(problem.intervals):
        voltage = LIMITS.vmax * np.sqrt(plan.power_fraction[k])
        for _ in range(20):
            x = np.asarray(model.rk4(x, voltage, PARAMS.to_vector(), length / 20)).ravel()
        assert x[0] == pytest.approx(plan.temperature[k + 1], abs=2.0)
    assert MultipleShooting().max_step == 0.005


def test_codegen_function_signature():
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=5))
    step = problem.codegen_function()
    assert step.name() == "nmpc_step"
    assert step.size1_in(1) == 6 and step.size1_in(2) == problem.n_warm
    warm = problem.initial_warm_start([26.0, 1.0])
    voltage, warm_next = step([26.0, 1.0], np.full(6, 4.0), warm)
    assert 0 < float(voltage) <= LIMITS.vmax
    assert warm_next.shape == (problem.n_warm, 1)


def test_bench_rows_and_trajectories(tmp_path):
    settings = BenchSettings(controllers=("nmpc",), freqs=(1.0,), duration=1.0)
    result = run_benchmark(settings, PARAMS, progress=None)
    result.write(tmp_path / "BENCH.json")
    result.write_trajectories(tmp_path)
    row = json.loads((tmp_path / "BENCH.json").read_text())["rows"][0]
    assert row["controller"] == "nmpc" and row["freq_hz"] == 1.0
    assert set(row["solve_time_ms"]) == {"median", "p99", "max"}
    assert row["solve_time_ms"]["max"] >= row["solve_time_ms"]["median"] > 0
    assert row["build_time_s"] > 0 and row["failures"] <= 5
    header = (tmp_path / "nmpc_1.0.csv").read_text().splitlines()
    assert header[0].split(",") == ["time_s", "reference_mm", "position_mm", "temperature_C",
                                    "voltage_V"]
    assert len(header) == 101


def test_feedforward_start_holds_the_wire_at_the_reference():
    """The feedforward start is the steady-state power at the heating-curve temperature
    of the reference: applied to a wire on that curve it keeps it there."""
    from mpc.nmpc import feedforward_function
    from sma_casadi.hysteresis import major_curves
    from sma_casadi.model import SMAModel

    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=4, interval=0.05))
    reference = np.full(4, 4.0)
    feedforward = feedforward_function(problem.model, PARAMS, LIMITS.vmax,
                                       problem.formulation.temperature_limit, 4)
    u = float(np.asarray(feedforward(reference, reference)).ravel()[0])
    assert 0 < u < 1
    logit = np.log(0.5 / 0.5)  # 4 mm is half the stroke: T = μ+
    temperature = PARAMS.mu_plus + PARAMS.sigma_plus * logit
    xi = float(major_curves(temperature, PARAMS.mu_plus, PARAMS.sigma_plus, PARAMS.mu_minus,
                            PARAMS.sigma_minus)[0])
    step = SMAModel().discrete_step(0.01)
    x = np.array([temperature, xi])
    for _ in range(200):
        x = np.asarray(step(x, LIMITS.vmax * np.sqrt(u), PARAMS.to_vector())).ravel()
    assert abs(x[0] - temperature) < 1.0
    assert abs(8.0 * (1 - x[1]) - 4.0) < 0.3


def test_empty_step_lengths_are_refused():
    with pytest.raises(NMPCError, match="step_lengths"):
        NMPC(PARAMS, LIMITS, NMPCSettings(step_lengths=()))
    with pytest.raises(NMPCError, match="step_lengths"):
        NMPC(PARAMS, LIMITS, NMPCSettings(step_lengths=(1.0, 1.5)))


def test_layout_and_symbols_are_frozen_and_consistent():
    """The formulation's contract: frozen objects, read-only arrays, sizes that add up."""
    import dataclasses

    from sma_casadi.errors import InputError

    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=5, compile_stages=False))
    layout, symbols = problem.layout, problem.symbols
    with pytest.raises(dataclasses.FrozenInstanceError):
        layout.n_w = 0
    with pytest.raises(ValueError, match="read-only"):
        layout.lbx[0] = 0.0
    assert symbols.w.numel() == layout.n_w and symbols.g.numel() == layout.n_g
    assert layout.n_warm == problem.n_warm == 2 * layout.n_w + layout.n_g + 1
    assert layout.power.size == 5 and layout.slack.size == layout.temperature.size == 6
    np.testing.assert_array_equal(layout.ubx[layout.power], 1.0)
    assert problem.settings.model.switch_smoothing == 0.2
    assert issubclass(NMPCError, InputError)


def test_fallback_step_is_the_shifted_plan():
    """The one fallback Function: first input of the previous plan, the plan shifted."""
    problem = NMPC(PARAMS, LIMITS, NMPCSettings(horizon=5, compile_stages=False))
    rng = np.random.default_rng(1)
    warm = rng.uniform(-0.5, 1.5, problem.n_warm)
    voltage, warm_next = problem.fallback_step(warm)
    u0 = np.clip(warm[problem.layout.power[0]], 0, 1)
    assert float(voltage) == pytest.approx(LIMITS.vmax * np.sqrt(u0), rel=1e-15)
    expected = problem.shift(warm)
    expected[-1] = u0
    np.testing.assert_allclose(np.asarray(warm_next).ravel(), expected, rtol=1e-14, atol=1e-15)

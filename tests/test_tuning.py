"""Autotuning by trajectory optimisation (mpc.tuning): short scenarios to stay fast."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from mpc.tuning import (
    GainScaling,
    TuningFailed,
    TuningProblem,
    TuningSettings,
    block_maximum,
    error_residual,
    evaluate_gains,
    robust_variants,
    tune_gains,
    tuning_scenarios,
)
from mpc.tuning.lm import LevenbergMarquardt, bounded_gauss_newton_step
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import CascadeGains, PIDController, PIDGains
from sma_casadi.errors import InputError
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine, Step
from sma_casadi.tuning_rules import default_gains

PAPER = preset("paper")
#: 4 s at 0.5 Hz: 400 samples, enough for the loop to show its character
QUICK = TuningSettings(references=(Sine(0.5),), duration=4.0, substeps=1, max_iter=25,
                       verbose=False)


def _exact_ise(kind_controller, gains, settings, params=PAPER):
    """Independent recomputation of the exact objective through run_closed_loop."""
    run = run_closed_loop(kind_controller(gains, settings.limits(params)), params,
                          settings.references[0],
                          ClosedLoopSettings(duration=settings.duration))
    return (np.mean(run.error**2) + settings.effort_weight * np.mean((run.voltage / 10) ** 2),
            run.metrics.max_temperature_C)


@pytest.mark.parametrize("optimiser", [
    {"solver": "levenberg-marquardt"},
    {"solver": "ipopt", "hessian": "gauss-newton"}], ids=["lm", "ipopt-gauss-newton"])
def test_tuning_improves_a_poor_start_on_the_exact_simulation(optimiser):
    from dataclasses import replace

    simc = default_gains("pid", PAPER)
    poor = PIDGains(kp=simc.kp / 8, ki=simc.ki / 8)
    settings = replace(QUICK, **optimiser)
    result = tune_gains("pid", PAPER, settings, initial_gains=poor, start="poor", progress=None)
    before, _ = _exact_ise(PIDController, poor, QUICK)
    after, hottest = _exact_ise(PIDController, result.gains, QUICK)
    assert result.start == "poor"
    assert result.initial_objective == pytest.approx(before, rel=1e-9)
    assert result.objective == pytest.approx(after, rel=1e-9)
    assert after < 0.7 * before  # a real improvement, not noise
    assert hottest <= QUICK.tmax
    assert result.gains != poor


def test_temperature_constraint_holds_when_the_start_violates_it():
    # on the thick wire the SIMC PID overshoots 90 °C at start-up (2× overdrive)
    thick = preset("flexinol_381um")
    settings = TuningSettings(references=(Sine(0.5),), duration=4.0, substeps=1, max_iter=30,
                              verbose=False)
    result = tune_gains("pid", thick, settings, progress=None)
    assert result.initial_max_temperature_C > settings.tmax
    _, hottest = _exact_ise(PIDController, result.gains, settings, thick)
    assert hottest <= settings.tmax
    assert result.max_temperature_C == pytest.approx(hottest)


def test_cascade_tuning_on_two_references_sums_them():
    settings = TuningSettings(references=(Sine(0.5), Step(5.0, at=0.5, duration=3.0)),
                              duration=3.0, substeps=1, max_iter=15, verbose=False)
    result = tune_gains("cascade", PAPER, settings, progress=None)
    assert isinstance(result.gains, CascadeGains)
    assert result.scenarios == ["sine:0.5", "step:5.0@0.5"]
    total, _, runs = evaluate_gains("cascade", result.gains, PAPER, settings)
    assert len(runs) == 2 and total == pytest.approx(result.objective)
    assert result.objective < result.initial_objective


def test_infeasible_temperature_limit_fails_cleanly():
    # above ambient, but any heating breaks it: no feasible gains in the bounds
    settings = TuningSettings(references=(Sine(0.5),), duration=2.0, substeps=1, max_iter=10,
                              tmax=PAPER.ambient_temperature + 0.5, verbose=False)
    with pytest.raises(TuningFailed, match="from start .simc."):
        tune_gains("pid", PAPER, settings, progress=None)


@pytest.mark.parametrize("changes, message", [
    ({"tmax": 20.0}, "infeasible"), ({"objective": "max"}, "objective"),
    ({"references": ()}, "reference"), ({"robust": 1.5}, "robust")])
def test_bad_settings_are_input_errors(changes, message):
    from dataclasses import replace

    with pytest.raises(InputError, match=message):
        tune_gains("pid", PAPER, replace(QUICK, **changes), progress=None)


def test_aliased_or_out_of_stroke_references_are_refused_like_bench():
    from sma_casadi.reference import check_reference, nyquist_frequency

    assert nyquist_frequency(0.01) == pytest.approx(50.0)
    check_reference(Sine(49.9), 0.01, 8.0)                  # below Nyquist, 1..7 mm
    check_reference(Step(8.0), 0.01, 8.0)                   # the whole stroke is allowed
    with pytest.raises(InputError, match="Nyquist"):
        check_reference(Sine(50.0), 0.01, 8.0)
    for reference in (Step(8.5), Step(-0.1), Step(3.0, initial=-1.0), Sine(0.2, 4.0, 4.5)):
        with pytest.raises(InputError, match="stroke"):
            check_reference(reference, 0.01, 8.0)
    with pytest.raises(InputError, match="Nyquist"):
        TuningSettings(references=(Sine(80.0),)).validate(PAPER)
    with pytest.raises(InputError, match="stroke"):
        TuningSettings(references=(Step(20.0),)).validate(PAPER)


def test_unknown_controller_is_an_input_error():
    with pytest.raises(InputError, match="unknown controller"):
        tune_gains("lqr", PAPER, QUICK, progress=None)


def test_robust_scenarios_perturb_h0_and_mu():
    variants = robust_variants(PAPER, 0.1)
    assert [label for label, _ in variants][0] == "nominal" and len(variants) == 5
    h0 = sorted({round(p.h0 / PAPER.h0, 6) for _, p in variants})
    mu = sorted({round(p.mu_plus / PAPER.mu_plus, 6) for _, p in variants})
    assert h0 == [0.9, 1.0, 1.1] and mu == [0.9, 1.0, 1.1]
    assert all(p.mu_minus / PAPER.mu_minus == pytest.approx(p.mu_plus / PAPER.mu_plus)
               for _, p in variants)
    settings = TuningSettings(references=(Sine(0.2), Sine(1.0)), robust=0.1)
    assert len(tuning_scenarios(PAPER, settings)) == 10


def test_gain_scaling_round_trip_and_bounds():
    scaling = GainScaling.around(CascadeGains(PIDGains(0.5, 40.0), PIDGains(0.8, 10.0)), 20.0)
    gains = np.array([1.0, 100.0, 0.01, 0.4, 5.0, 0.002])
    np.testing.assert_allclose(scaling.gains(scaling.variables(gains)), gains, rtol=1e-12)
    lower, upper = scaling.bounds()
    clipped = scaling.gains(scaling.variables([1e6, 1e-9, 1e3, 0.8, 10.0, 0.0]))
    assert clipped[0] == pytest.approx(0.5 * 20) and clipped[1] == pytest.approx(40.0 / 20)
    assert clipped[2] == pytest.approx(20 * 0.5 * 0.05) and clipped[5] == 0.0
    assert np.all(lower < upper)


def test_block_maximum_is_a_tight_upper_bound():
    values = np.random.default_rng(1).normal(60.0, 10.0, 103)
    x = ca.MX.sym("x", 1, values.size)
    fn = ca.Function("m", [x], [block_maximum(x, 10, 20.0)])
    bounds = np.asarray(fn(values[None, :])).ravel()
    padded = np.concatenate([values, np.full(7, values[-1])]).reshape(-1, 10)
    true_max = padded.max(axis=1)
    assert bounds.size == 11
    assert np.all(bounds >= true_max - 1e-12)
    assert np.all(bounds <= true_max + np.log(10) / 20.0 + 1e-12)


def test_result_json_has_the_design_keys(tmp_path):
    result = tune_gains("pid", PAPER, QUICK, progress=None)
    path = result.save(tmp_path / "gains.json")
    data = json.loads(path.read_text())
    for key in ("controller", "gains", "objective", "initial_objective", "max_temperature_C",
                "wall_time_s"):
        assert key in data
    assert data["start"] == "simc" and data["references"] == ["sine:0.5"]
    assert set(data["gains"]) == {"kp", "ki", "kd"}
    fig = result.plot(tmp_path / "tune.png")
    assert (tmp_path / "tune.png").stat().st_size > 0 and len(fig.axes) == 2


@pytest.mark.parametrize("module", ["mpc.tuning", "mpc.tuning.settings", "mpc.tuning.kinds",
                                    "mpc.tuning.scenarios", "mpc.tuning.scaling",
                                    "mpc.tuning.problem", "mpc.tuning.lm", "mpc.tuning.ipopt",
                                    "mpc.tuning.evaluate", "mpc.tuning.solve",
                                    "mpc.tuning.result", "mpc.tuning.plots", "mpc.tuning_lm",
                                    "mpc.tune_cli", "sma_casadi.optim"])
def test_every_public_argument_is_documented(module):
    from test_docs import gaps

    assert gaps(module) == []


def _problem(kind="pid", window=0.5, duration=2.0):
    from dataclasses import replace

    settings = replace(QUICK, duration=duration, sensitivity_window=window)
    simc = default_gains(kind, PAPER, settings.limits(PAPER))
    return TuningProblem(kind, PAPER, settings, GainScaling.around(simc, settings.gain_range))


def test_windowed_run_has_the_true_residuals_and_truncated_sensitivities():
    problem, exact = _problem(window=0.5), _problem(window=None)
    q = np.array([0.3, -0.2, 0.4])
    ends = ca.Function("ends", [problem.q], [problem.segment_ends_expr])(q)
    assert ends.shape == (problem.window_starts.size1(), 3)  # 4 windows of 0.5 s
    window = ca.Function("w", [problem.q, problem.window_starts],
                         [problem.window_residual_expr,
                          ca.jacobian(problem.window_residual_expr, problem.q)])
    true = ca.Function("t", [exact.q], [exact.residual_expr,
                                        ca.jacobian(exact.residual_expr, exact.q)])
    residual_w, jacobian_w = (np.asarray(a) for a in window(q, ends))
    residual, jacobian = (np.asarray(a) for a in true(q))
    np.testing.assert_allclose(residual_w, residual, rtol=1e-10, atol=1e-13)
    assert float(ca.Function("f", [problem.q], [problem.objective_expr])(q)) == pytest.approx(
        float(np.sum(residual**2)), rel=1e-10)
    # error rows of the first window: identical sensitivities; later ones are truncated
    first = slice(0, 50)
    np.testing.assert_allclose(jacobian_w[first], jacobian[first], rtol=1e-8, atol=1e-12)
    later = slice(150, 200)
    assert not np.allclose(jacobian_w[later], jacobian[later], rtol=1e-3)


def test_gauss_newton_hessian_is_scaled_upper_triangle_of_jtj():
    problem = _problem(window=None)
    q = np.array([0.1, 0.2, 0.5])
    hess = problem.gauss_newton_hessian(normaliser=0.5)
    assert hess.name_in() == ["x", "p", "lam_f", "lam_g"] and hess.name_out() == [
        "hess_gamma_x_x"]
    h = np.asarray(ca.densify(hess(q, [], 3.0, [])))
    jacobian = np.asarray(ca.Function("j", [problem.q], [ca.jacobian(problem.residual_expr,
                                                                     problem.q)])(q))
    expected = 3.0 * np.triu(jacobian.T @ jacobian) * 2.0 / 0.5
    np.testing.assert_allclose(h, expected, rtol=1e-9)
    assert np.all(np.tril(h, -1) == 0)


def test_iae_residual_squares_to_the_smoothed_absolute_value():
    e = ca.DM([-1.0, -0.02, 0.0, 1e-4, 0.5])
    delta = 0.01
    r = np.asarray(ca.evalf(error_residual(e, "iae", delta))).ravel()
    np.testing.assert_allclose(r**2, np.sqrt(np.asarray(e).ravel()**2 + delta**2) - delta,
                               rtol=1e-12, atol=1e-15)
    assert np.all(np.sign(r) == np.sign(np.asarray(e).ravel()))


def test_bounded_gauss_newton_step():
    rng = np.random.default_rng(3)
    jacobian, residual = rng.normal(size=(40, 3)), rng.normal(size=40)
    q, lower, upper = np.zeros(3), -np.full(3, 10.0), np.full(3, 10.0)
    step, predicted = bounded_gauss_newton_step(jacobian, residual, q, lower, upper, 0.0)
    np.testing.assert_allclose(step, np.linalg.lstsq(jacobian, -residual, rcond=None)[0],
                               rtol=1e-9)
    assert predicted == pytest.approx(residual @ residual - np.sum((jacobian @ step
                                                                    + residual) ** 2))
    # a tight box: the step stays inside and still lowers the linear model
    tight = np.full(3, 0.01)
    step, predicted = bounded_gauss_newton_step(jacobian, residual, q, -tight, tight, 1e-3)
    assert np.all(np.abs(step) <= 0.01 + 1e-15) and predicted > 0
    assert np.sum((jacobian @ step + residual) ** 2) < residual @ residual


def test_levenberg_marquardt_stays_feasible_once_feasible():
    problem = _problem(window=0.5)
    solver = LevenbergMarquardt(problem)
    lower, _ = problem.scaling.bounds()
    iterates, status, iterations = solver.solve(np.zeros(3), max_iter=12)
    assert 1 <= iterations <= 12 and status in ("Converged", "Stalled",
                                               "Maximum_Iterations_Exceeded")
    objectives = [f for _, f, _ in iterates]
    assert objectives[-1] < objectives[0]
    assert all(hot <= problem.temperature_bound for _, _, hot in iterates)
    assert all(np.all(q >= lower) for q, _, _ in iterates)


def test_iae_objective_is_tuned_by_gauss_newton_on_square_root_residuals():
    from dataclasses import replace

    settings = replace(QUICK, objective="iae")
    result = tune_gains("pid", PAPER, settings, progress=None)
    run = run_closed_loop(PIDController(result.gains, settings.limits(PAPER)), PAPER,
                          settings.references[0], ClosedLoopSettings(duration=settings.duration))
    iae = np.mean(np.abs(run.error)) + settings.effort_weight * np.mean((run.voltage / 10) ** 2)
    assert result.objective == pytest.approx(iae, rel=1e-9)
    assert result.objective < 0.9 * result.initial_objective


def test_levenberg_marquardt_never_repeats_a_restart_from_the_same_gains(monkeypatch):
    # LM is deterministic: a restart from the gains a fruitless round started from would
    # redo that round exactly (the user saw the same 10 iterations printed twice)
    import mpc.tuning.solve as solve

    starts = []
    real = solve.solve_problem

    def recording(problem, q0, *args, **kwargs):
        starts.append((problem.temperature_bound, np.asarray(q0, float).tobytes()))
        return real(problem, q0, *args, **kwargs)

    monkeypatch.setattr(solve, "solve_problem", recording)
    tune_gains("cascade", PAPER, QUICK, progress=None)
    assert len(starts) == len(set(starts)) and len(starts) >= 2

"""Autotuning by trajectory optimisation (mpc.tuning): short scenarios to stay fast."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from mpc.tuning import (
    GainScaling,
    TuningFailed,
    TuningSettings,
    _block_maximum,
    evaluate_gains,
    robust_variants,
    tune_gains,
    tuning_scenarios,
)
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


def test_tuning_improves_a_poor_start_on_the_exact_simulation():
    simc = default_gains("pid", PAPER)
    poor = PIDGains(kp=simc.kp / 8, ki=simc.ki / 8)
    result = tune_gains("pid", PAPER, QUICK, initial_gains=poor, start="poor", progress=None)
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
    fn = ca.Function("m", [x], [_block_maximum(x, 10, 20.0)])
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


@pytest.mark.parametrize("module", ["mpc.tuning", "mpc.tune_cli"])
def test_every_public_argument_is_documented(module):
    from test_docs import gaps

    assert gaps(module) == []

"""Identification: recovery, uncertainty calibration, warnings, exact Jacobian, options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from identification import FitSettings, fit
from identification.multistart import start_points
from identification.problem import FitInputError, FitProblem
from identification.synthetic import steps_profile, synthetic_log, write_synthetic_logs
from sma_casadi.data import ExperimentLog, read_log, write_csv
from sma_casadi.parameters import Parameters

TRUTH = Parameters().replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
HYSTERESIS = ["h0", "mu_plus", "sigma_plus", "mu_minus", "sigma_minus"]
#: the truth with h0 and mu_plus moved: the start of fits that estimate a subset
START = TRUTH.replace(h0=42.0, mu_plus=72.0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two short noisy logs (steps, staircase with minor loops), temperature and position."""
    out = tmp_path_factory.mktemp("logs")
    return write_synthetic_logs(TRUTH, out, kinds=("steps", "staircase"), seed=11,
                                duration=6.0, dt=0.02)


def _z(result, truth=TRUTH):
    return {n: (result.values[n] - getattr(truth, n)) / result.std[n] for n in result.estimate}


def test_noise_free_recovery_is_exact(tmp_path):
    paths = write_synthetic_logs(TRUTH, tmp_path, kinds=("steps",), duration=5.0, dt=0.02,
                                 noise={"temperature_C": 0.0, "position_mm": 0.0})
    result = fit(paths, HYSTERESIS, settings=FitSettings(sigma={"temperature_C": 0.1,
                                                                "position_mm": 0.01}))
    assert result.status == "converged"
    for name in HYSTERESIS:
        assert result.values[name] == pytest.approx(getattr(TRUTH, name), rel=1e-6)


def test_recovers_parameters_within_uncertainty(logs):
    result = fit(logs, HYSTERESIS, settings=FitSettings(initial_temperature="estimate"))
    assert result.status == "converged"
    z = _z(result)
    assert all(abs(v) < 4.0 for v in z.values()), z
    # noise is estimated per channel from the residuals
    assert result.sigma["temperature_C"] == pytest.approx(0.3, rel=0.15)
    assert result.sigma["position_mm"] == pytest.approx(0.02, rel=0.15)
    assert not result.warnings
    for name, (lo, hi) in result.ci95().items():
        assert lo < result.values[name] < hi


def test_reported_std_matches_spread_over_noise_seeds():
    time, voltage = steps_profile(duration=5.0, dt=0.02)
    estimates, stds = [], []
    for seed in range(8):
        cols, _ = synthetic_log(TRUTH, time, voltage, seed=100 + seed)
        log = _log_from_columns(cols, f"seed{seed}")
        result = fit([log], ["h0", "mu_plus"], base=START,
                     settings=FitSettings(initial_temperature="estimate"))
        estimates.append([result.values["h0"], result.values["mu_plus"]])
        stds.append([result.std["h0"], result.std["mu_plus"]])
    spread = np.std(estimates, axis=0, ddof=1)
    reported = np.mean(stds, axis=0)
    ratio = spread / reported
    # 8 seeds: the sample std is within ×[0.45, 1.55] of the true one with 95 % probability
    assert np.all(ratio > 0.4) and np.all(ratio < 2.0), ratio
    z = (np.asarray(estimates) - [TRUTH.h0, TRUTH.mu_plus]) / np.asarray(stds)
    assert np.mean(z**2) < 4.0


def _log_from_columns(cols, name):
    channels = {k: np.asarray(v) for k, v in cols.items() if k not in ("time_s", "voltage_V")}
    return ExperimentLog(path=Path(f"{name}.csv"), time=np.asarray(cols["time_s"]),
                         voltage=np.asarray(cols["voltage_V"]), channels=channels)


def test_jacobian_is_exact(logs):
    """The sensitivities equal central differences of the residuals (checked only here)."""
    log = read_log(logs[1])
    problem = FitProblem([log], ["h0", "mu_plus", "sigma_minus"], TRUTH,
                         FitSettings(offsets=["position_mm"], initial_temperature="estimate"))
    u = problem.start_vector() * 1.0
    u[:3] *= [1.05, 0.99, 1.1]
    _, jac = problem.raw_residuals(u, jacobian=True)
    for j in range(problem.n_unknowns):
        h = 1e-6 * max(1.0, abs(u[j]))
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        fd = (problem.raw_residuals(up) - problem.raw_residuals(um)) / (2 * h)
        assert np.max(np.abs(fd - jac[:, j])) <= 1e-4 * max(1.0, np.max(np.abs(jac[:, j])))


def test_position_only_warns_about_temperature_scale(logs):
    result = fit(logs, ["specific_heat", "h0", "mu_plus", "sigma_plus"], base=START,
                 settings=FitSettings(channels=["position_mm"]))
    text = "\n".join(result.warnings)
    assert "no temperature channel" in text
    assert "fix" in text and "h0" in text and "mu_plus" in text
    assert "trade off" in text or "near-singular" in text
    # with the temperature channel the same parameters are fine
    ok = fit(logs, ["specific_heat", "h0", "mu_plus", "sigma_plus"], base=START)
    assert not any("trade off" in w or "near-singular" in w for w in ok.warnings)


def test_exact_degeneracy_is_named_and_not_given_a_std(logs):
    """Only the product ρ·c enters the model: the pair is named and gets no std."""
    result = fit(logs, ["density", "specific_heat", "h0"], base=START)
    assert not result.uncertainty.identifiable
    text = "\n".join(result.warnings)
    assert "near-singular" in text or "trade off" in text
    assert "density" in text and "specific_heat" in text
    assert not np.isfinite(result.std["density"]) and not np.isfinite(result.std["specific_heat"])
    doc = result.to_json()
    assert doc["identifiability"]["identifiable"] is False
    assert doc["parameters"]["density"]["std"] is None


def test_stroke_without_position_warns(logs):
    result = fit(logs, ["h0", "stroke"], base=START,
                 settings=FitSettings(channels=["temperature_C"]))
    assert any("stroke" in w and "position_mm" in w for w in result.warnings)


def test_at_bound_flag_and_warning(logs):
    result = fit(logs, ["h0", "mu_plus"], base=TRUTH.replace(h0=42.0),
                 settings=FitSettings(bounds={"h0": (40.0, 45.0)}))
    assert result.at_bound["h0"] and not result.at_bound["mu_plus"]
    assert result.values["h0"] == pytest.approx(45.0)
    assert any("h0" in w and "bound" in w for w in result.warnings)


def test_position_offsets_per_experiment(tmp_path):
    paths = write_synthetic_logs(TRUTH, tmp_path, kinds=("steps", "prbs"), duration=5.0, dt=0.02,
                                 offsets={"position_mm": 0.3}, seed=4)
    result = fit(paths, ["h0", "mu_plus"], base=START,
                 settings=FitSettings(offsets=["position_mm"]))
    assert set(result.offsets) == {"steps", "prbs"}
    for name, truth in (("steps", 0.3), ("prbs", 0.6)):
        off = result.offsets[name]["position_mm"]
        assert abs(off["value"] - truth) < 4 * off["std"] + 1e-3
    assert abs(result.values["mu_plus"] - TRUTH.mu_plus) < 4 * result.std["mu_plus"] + 0.05
    doc = result.to_json()
    assert doc["offsets"]["prbs"]["position_mm"]["std"] > 0
    # without the offsets the fit is visibly worse
    plain = fit(paths, ["h0", "mu_plus"], base=START)
    assert plain.rmse["position_mm"] > 3 * result.rmse["position_mm"]


def test_duty_logs_fit_like_voltage_logs(tmp_path):
    time, voltage = steps_profile(duration=4.0, dt=0.02)
    cols, comments = synthetic_log(TRUTH, time, voltage, seed=5)
    write_csv(tmp_path / "v.csv", cols, comments)
    cols_d, comments_d = synthetic_log(TRUTH, time, voltage, seed=5, supply=10.0)
    write_csv(tmp_path / "d.csv", cols_d, comments_d)
    a = fit([tmp_path / "v.csv"], ["h0", "mu_plus"], base=START)
    b = fit([tmp_path / "d.csv"], ["h0", "mu_plus"], base=START)
    assert b.values["h0"] == pytest.approx(a.values["h0"], rel=1e-6)
    # the supply can also come from the caller instead of the comment line
    cols_d.pop("voltage_V", None)
    write_csv(tmp_path / "d2.csv", cols_d)
    c = fit([tmp_path / "d2.csv"], ["h0", "mu_plus"], base=START, supply=10.0)
    assert c.values["mu_plus"] == pytest.approx(a.values["mu_plus"], rel=1e-6)


def test_multistart_is_deterministic_and_inside_bounds(logs):
    settings = FitSettings(starts=4, seed=3)
    problem = FitProblem([read_log(p) for p in logs], HYSTERESIS, TRUTH.replace(mu_plus=70.0),
                         settings)
    a = start_points(problem, 4, seed=3)
    b = start_points(problem, 4, seed=3)
    assert len(a) == 4 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    for u in a:
        assert np.all(u >= problem.lower) and np.all(u <= problem.upper)
        assert problem.is_valid(u)
    assert not np.array_equal(a[1], start_points(problem, 4, seed=4)[1])
    result = fit(logs, ["mu_plus", "mu_minus"], base=TRUTH.replace(mu_plus=70.0, mu_minus=50.0),
                 settings=FitSettings(starts=3, seed=1))
    assert result.starts["n"] == 3 and 1 <= result.starts["reached_best"] <= 3
    assert abs(result.values["mu_plus"] - 75.0) < 0.1


def test_validation_and_profile(logs, tmp_path):
    result = fit(logs[:1], ["h0", "mu_plus"], base=START)
    held_out = write_synthetic_logs(TRUTH, tmp_path, kinds=("prbs",), duration=5.0, dt=0.02,
                                    seed=21)
    val = result.validate(held_out)
    assert val.rmse["prbs"]["temperature_C"] == pytest.approx(0.3, rel=0.3)
    assert val.rmse["prbs"]["position_mm"] == pytest.approx(0.02, rel=0.4)
    prof = result.profile("mu_plus", points=7)
    lo, hi = prof.ci95
    wald = result.ci95()["mu_plus"]
    assert lo is not None and hi is not None
    assert lo < result.values["mu_plus"] < hi
    assert (hi - lo) == pytest.approx(wald[1] - wald[0], rel=0.35)
    doc = result.to_json()
    assert "prbs" in doc["validation"] and "mu_plus" in doc["profiles"]
    fig = val.plot(tmp_path / "val.png")
    assert (tmp_path / "val.png").stat().st_size > 1000
    del fig


def test_multiple_shooting_matches_single_shooting(tmp_path):
    paths = write_synthetic_logs(TRUTH, tmp_path, kinds=("steps",), duration=3.0, dt=0.02,
                                 seed=8)
    sigma = {"temperature_C": 0.3, "position_mm": 0.02}
    single = fit(paths, ["h0", "mu_plus"], base=START, settings=FitSettings(sigma=sigma))
    multi = fit(paths, ["h0", "mu_plus"], base=START,
                settings=FitSettings(sigma=sigma, multiple_shooting=1.0))
    assert multi.status == "converged", multi.message
    for n in ("h0", "mu_plus"):
        assert multi.values[n] == pytest.approx(single.values[n], abs=0.05 * single.std[n])


def test_solver_failure_is_reported(tmp_path):
    time = np.arange(6) * 5.0
    cols = {"time_s": time, "voltage_V": np.full(6, 5.0), "temperature_C": np.full(6, 80.0)}
    write_csv(tmp_path / "coarse.csv", cols)
    result = fit([tmp_path / "coarse.csv"], ["h0"], settings=FitSettings(max_step=10.0))
    assert result.status == "failed"
    assert "not finite" in result.message
    assert result.to_json()["status"] == "failed"


def test_input_errors(logs):
    with pytest.raises(FitInputError, match="unknown parameter"):
        fit(logs, ["h0", "bogus"])
    with pytest.raises(FitInputError, match="excludes the start"):
        fit(logs, ["h0"], settings=FitSettings(bounds={"h0": (60.0, 70.0)}))
    with pytest.raises(FitInputError, match="not measured"):
        fit(logs, ["h0"], settings=FitSettings(channels=["current_A"]))
    with pytest.raises(FitInputError, match="--sigma"):
        fit(logs, ["h0"], settings=FitSettings(channels=["temperature_C"],
                                               sigma={"position_mm": 0.1}))


def test_model_settings_or_overrides_give_the_same_fit(logs):
    """FitSettings holds a ModelSettings; max_step/switch_smoothing override its fields."""
    from sma_casadi.model import ModelSettings

    model = ModelSettings(switch_smoothing=0.02, max_step=2e-3)
    held = FitSettings(model=model, sigma={"temperature_C": 0.3, "position_mm": 0.02})
    overrides = FitSettings(switch_smoothing=0.02, max_step=2e-3,
                            sigma={"temperature_C": 0.3, "position_mm": 0.02})
    assert held.model_settings() == overrides.model_settings() == model
    assert FitSettings().model_settings() == ModelSettings()
    a = fit(logs[:1], ["h0"], base=START, settings=held)
    b = fit(logs[:1], ["h0"], base=START, settings=overrides)
    assert a.values == b.values and a.cost == b.cost


def test_failed_solution_gives_a_failed_result(logs):
    """A solver's failed FitSolution becomes a failed FitResult (values at their start)."""
    from identification import FitResult
    from identification.solution import FitSolution

    problem = FitProblem([read_log(p) for p in logs], ["h0"], START, FitSettings())
    solution = FitSolution("failed", "boom", None, float("nan"), 0, {}, None, starts=2,
                           start_costs=[None, None])
    result = FitResult.from_solution(problem, solution, wall_time=0.0)
    assert not result.ok and result.message == "boom"
    assert result.values == {"h0": START.h0}
    starts = result.to_json()["starts"]
    assert {k: starts[k] for k in ("n", "reached_best", "costs")} == {
        "n": 2, "reached_best": 0, "costs": [None, None]}


def test_load_logs_lives_next_to_the_csv_reader(logs):
    import identification
    from sma_casadi.data import load_logs

    assert identification.load_logs is load_logs
    read = load_logs(logs)
    assert [lg.name for lg in read] == [Path(p).stem for p in logs]
    assert load_logs(read[0]) == [read[0]]
    with pytest.raises(FitInputError, match="starts"):
        start_points(FitProblem(read, ["h0"], START, FitSettings()), 0)

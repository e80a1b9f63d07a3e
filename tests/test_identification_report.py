"""Fit report: residual whiteness, robust std, RMSE per log, AIC/BIC, starts, T0, step, batch."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from identification import FitSettings, fit
from identification.batch import group_logs
from identification.problem import FitInputError, starts_at_rest
from identification.stepchoice import auto_max_step, thermal_time_constant
from identification.synthetic import steps_profile, synthetic_log, write_synthetic_logs
from identification.uncertainty import fisher_uncertainty
from sma_casadi.cli import main
from sma_casadi.data import read_log, write_csv
from sma_casadi.parameters import Parameters
from sma_casadi.stepsize import step_bound

TRUTH = Parameters().replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
START = TRUTH.replace(h0=44.0, mu_plus=72.0)
ESTIMATE = ["h0", "mu_plus"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("report_logs")
    return [str(p) for p in write_synthetic_logs(TRUTH, out, kinds=("steps", "prbs"), seed=3,
                                                 duration=5.0, dt=0.02)]


@pytest.fixture(scope="module")
def white(logs):
    return fit(logs, ESTIMATE, base=START, settings=FitSettings(starts=2))


def _lobed_log(path, amplitude=0.3, seed=1):
    """A position-only log with slow ±amplitude lobes the model cannot produce."""
    time, voltage = steps_profile(duration=8.0, dt=0.02)
    cols, comments = synthetic_log(TRUTH, time, voltage, seed=seed, channels=("position_mm",))
    cols["position_mm"] = cols["position_mm"] + amplitude * np.sin(2 * np.pi * time / 2.5)
    write_csv(path, cols, comments)
    return str(path)


def test_white_residuals_are_not_flagged_and_robust_std_matches_fisher(white):
    doc = white.to_json()
    assert len(doc["residuals"]) == 4          # 2 logs × 2 channels
    for d in doc["residuals"]:
        assert d["integrated_time"] < 4 and not d["structured"]
        assert 0.2 * d["samples"] < d["effective_samples"] <= d["samples"]
    assert not any("structured" in w for w in white.warnings)
    for n in ESTIMATE:
        entry = doc["parameters"][n]
        assert 0.6 < entry["std_robust"] / entry["std"] < 1.6
        lo, hi = entry["ci95_robust"]
        assert lo < entry["value"] < hi


def test_structured_residuals_warn_and_widen_the_robust_std(tmp_path):
    path = _lobed_log(tmp_path / "lobes.csv")
    result = fit([path], ["h0", "mu_plus"], base=START)
    diag = result.to_json()["residuals"][0]
    assert diag["structured"] and diag["integrated_time"] > 10 and diag["lag1"] > 0.8
    text = "\n".join(result.warnings)
    assert "structured" in text and "over-confident" in text and "std_robust" in text
    for n in ("h0", "mu_plus"):
        assert result.std_robust[n] > 2 * result.std[n]
    assert "structured" in result.summary()


def test_rmse_per_log_and_information_criteria(white):
    doc = white.to_json()
    per_log = {e["name"]: e["rmse"] for e in doc["experiments"]}
    assert set(per_log) == {"steps", "prbs"}
    for c, rmse in white.rmse.items():
        # the channel RMSE is the pooled per-log RMSE (equal sample counts)
        pooled = math.sqrt(np.mean([per_log[n][c] ** 2 for n in per_log]))
        assert abs(pooled - rmse) < 1e-9 * max(1.0, rmse)
    ic = doc["information_criteria"]
    n_unknowns = len(ESTIMATE)
    assert ic["k"] == n_unknowns + 2 and ic["n"] == sum(e["samples"] for e in doc["experiments"]
                                                        ) * 2
    assert abs((ic["bic"] - ic["aic"]) - ic["k"] * (math.log(ic["n"]) - 2)) < 1e-6
    assert "information criteria" in white.summary() and "train steps" in white.summary()


def test_information_criteria_prefer_the_right_model(tmp_path, logs):
    right = fit(logs, ESTIMATE, base=START)
    wrong = fit(logs, ["h0"], base=START)          # mu_plus held 3 °C off
    assert right.to_json()["information_criteria"]["bic"] < \
        wrong.to_json()["information_criteria"]["bic"]


def test_every_start_reports_cost_iterations_status_and_reason(white):
    starts = white.to_json()["starts"]
    assert starts["n"] == 2 and len(starts["runs"]) == 2 and len(starts["costs"]) == 2
    for k, run in enumerate(starts["runs"]):
        assert run["start"] == k + 1
        assert run["cost"] == starts["costs"][k]
        assert run["iterations"] >= 0 and run["status"] in ("converged", "max_iterations",
                                                              "failed")
        assert run["message"]
    assert "start 2: cost" in white.summary()


def test_correlation_warning_explains_the_std():
    rng = np.random.default_rng(0)
    a = rng.standard_normal(500)
    jac = np.c_[a, a + 0.01 * rng.standard_normal(500)]      # two nearly collinear columns
    unc = fisher_uncertainty(jac, ["h0", "mu_minus"], np.ones(2), np.ones(2), [False, False],
                             ["position_mm", "temperature_C"])
    text = "\n".join(unc.warnings)
    assert "h0 and mu_minus trade off" in text
    assert "white residuals" in text and "std_robust" in text and "profile" in text


# -- validation offsets -------------------------------------------------------------------
def test_validation_offset_from_the_baseline_by_default(tmp_path, logs):
    held = write_synthetic_logs(TRUTH, tmp_path, kinds=("steps",), seed=8, duration=5.0,
                                dt=0.02, offsets={"position_mm": 0.4})
    trained = write_synthetic_logs(TRUTH, tmp_path / "t", kinds=("prbs", "staircase"), seed=5,
                                   duration=5.0, dt=0.02, offsets={"position_mm": 0.2})
    result = fit(trained, ESTIMATE, base=START, settings=FitSettings(offsets=["position_mm"]))
    base = result.validate(held).to_dict()["steps"]["position_mm"]
    assert base["offset_source"] == "baseline"
    assert abs(base["offset"] - 0.4) < 0.02        # 10 baseline samples, noise 0.02 mm
    fitted = result.validate(held, offsets="fit").to_dict()["steps"]["position_mm"]
    assert fitted["offset_source"] == "fit"
    assert fitted["rmse"] <= base["rmse"] + 1e-12   # least squares is the optimistic one
    assert "baseline" in result.validation.summary() or "least-squares" in \
        result.validation.summary()
    with pytest.raises(FitInputError):
        result.validate(held, offsets="mean")


# -- initial temperature --------------------------------------------------------------------
def test_initial_temperature_given_by_comment_or_setting(tmp_path):
    time, voltage = steps_profile(duration=5.0, dt=0.02)
    cols, comments = synthetic_log(TRUTH, time, voltage, seed=2, channels=("position_mm",))
    write_csv(tmp_path / "a.csv", cols, dict(comments, initial_temperature_C=24.0))
    log = read_log(tmp_path / "a.csv")
    result = fit([log], ["h0"], base=START, settings=FitSettings(initial_temperature="estimate"))
    entry = result.to_json()["experiments"][0]
    assert entry["T0_source"] == "comment" and entry["T0_C"] == 24.0
    assert result.initial_temperatures == {}       # a given T0 is not estimated
    result = fit([log], ["h0"], base=START,
                 settings=FitSettings(initial_temperatures={"a": 26.0}))
    assert result.to_json()["experiments"][0]["T0_C"] == 26.0
    with pytest.raises(FitInputError):
        fit([log], ["h0"], base=START, settings=FitSettings(initial_temperatures={"b": 26.0}))


def test_estimated_initial_temperature_bounded_shared_and_warned(logs):
    amb = START.ambient_temperature
    per_log = fit(logs, ESTIMATE, base=START,
                  settings=FitSettings(initial_temperature="estimate"))
    assert set(per_log.initial_temperatures) == {"steps", "prbs"}
    for d in per_log.initial_temperatures.values():
        assert amb - 5 <= d["value"] <= amb + 60 and d["std"] > 0 and "std_robust" in d
    shared = fit(logs, ESTIMATE, base=START, settings=FitSettings(initial_temperature="shared"))
    values = {d["value"] for d in shared.initial_temperatures.values()}
    assert len(values) == 1 and shared.problem.n_initial == 1
    # a wire at rest forced to start hot: the warning names the log
    hot = fit(logs, ESTIMATE, base=START,
              settings=FitSettings(initial_temperature="estimate",
                                   initial_temperature_bounds=(amb + 20, amb + 60)))
    assert all(d["value"] >= amb + 20 - 1e-9 for d in hot.initial_temperatures.values())
    assert sum("starts at rest" in w for w in hot.warnings) == 2
    assert not any("starts at rest" in w for w in per_log.warnings)


def test_starts_at_rest(logs):
    assert starts_at_rest(read_log(logs[0]))


# -- integration step -----------------------------------------------------------------------
def test_automatic_step_and_its_accuracy_check(logs):
    auto = fit(logs, ESTIMATE, base=START)
    log = read_log(logs[0])
    expected = min(0.02, thermal_time_constant(START) / 20,
                   step_bound(START, max(float(np.max(read_log(p).voltage)) for p in logs)))
    assert auto.problem.max_step == pytest.approx(expected)
    assert auto.to_json()["max_step_s"] == pytest.approx(expected)
    assert auto_max_step(START, [log.time], [log.voltage]) <= 0.02
    half = fit(logs, ESTIMATE, base=START, settings=FitSettings(max_step=expected / 2))
    for n in ESTIMATE:
        assert abs(auto.values[n] - half.values[n]) < 0.1 * auto.std[n]


# -- batch ----------------------------------------------------------------------------------
def test_parallel_starts_give_the_serial_result(logs):
    settings = FitSettings(starts=3, max_iterations=15)
    serial = fit(logs, ESTIMATE, base=START, settings=settings)
    pooled = fit(logs, ESTIMATE, base=START, settings=replace(settings, jobs=2))
    assert pooled.starts["costs"] == serial.starts["costs"]
    assert pooled.starts["runs"] == serial.starts["runs"]
    assert pooled.values == serial.values and pooled.std == serial.std


def test_threaded_logs_give_the_serial_numbers(tmp_path):
    paths = write_synthetic_logs(TRUTH, tmp_path, kinds=("steps", "prbs", "staircase"), seed=4,
                                 duration=3.0, dt=0.02)
    one = fit(paths, ESTIMATE, base=START, settings=FitSettings(threads=1))
    three = fit(paths, ESTIMATE, base=START, settings=FitSettings(threads=3))
    assert one.values == three.values and one.std == three.std and one.cost == three.cost
    r1, j1 = one.problem.raw_residuals(one.u, jacobian=True)
    r3, j3 = three.problem.raw_residuals(one.u, jacobian=True)
    assert np.array_equal(r1, r3) and np.array_equal(j1, j3)


def test_group_logs(logs):
    assert group_logs(logs) == {"steps": [logs[0]], "prbs": [logs[1]]}
    assert group_logs(logs, ["st*", "pr*"]) == {"st*": [logs[0]], "pr*": [logs[1]]}
    with pytest.raises(FitInputError):
        group_logs(logs, ["st*"])
    with pytest.raises(FitInputError):
        group_logs(logs, ["st*", "pr*", "zz*"])


def test_cli_each_writes_one_table(logs, tmp_path, capsys):
    out = tmp_path / "wires.json"
    code = main(["fit", *logs, "--each", "--estimate", "h0", "--jobs", "1", "--out", str(out),
                 "--quiet"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert [f["group"] for f in doc["fits"]] == ["steps", "prbs"]
    assert all(f["parameters"]["h0"]["std"] > 0 for f in doc["fits"])
    csv = (tmp_path / "wires.csv").read_text().splitlines()
    assert csv[0].startswith("group,logs,status,cost,h0,h0_std,h0_std_robust")
    assert len(csv) == 3


@pytest.mark.parametrize("extra", [["--each", "--jobs", "0"], ["--group", "x*"], ["--jobs", "0"],
                                   ["--initial-temperature", "nolog=20"],
                                   ["--initial-temperature-bounds", "50:20"],
                                   ["--validate-offsets", "mean"],
                                   ["--fit-initial-temperature", "--shared-initial-temperature"],
                                   ["--each", "--group", "zz*"]])
def test_cli_bad_new_options_exit_2_nothing_written(logs, tmp_path, capsys, extra):
    out = tmp_path / "FIT.json"
    with pytest.raises(SystemExit) as err:
        code = main(["fit", *logs, "--estimate", "h0", "--out", str(out), "--quiet", *extra])
        raise SystemExit(code)
    assert err.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error" in lines[0], lines
    assert not out.exists() and not (tmp_path / "FIT.csv").exists()


def test_cli_validate_offsets_and_initial_temperature(logs, tmp_path, capsys):
    out = tmp_path / "FIT.json"
    held = write_synthetic_logs(TRUTH, tmp_path / "v", kinds=("staircase",), seed=6,
                                duration=4.0, dt=0.02, channels=("position_mm",),
                                offsets={"position_mm": 0.3})
    assert main(["fit", *logs, "--estimate", "h0", "--offsets", "position_mm",
                 "--validate", str(held[0]), "--validate-offsets", "fit",
                 "--initial-temperature", "staircase=25", "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["validation"]["staircase"]["position_mm"]["offset_source"] == "fit"
    assert "least-squares" in capsys.readouterr().out


def test_a_start_that_never_moved_says_so():
    # the user saw "converged (step below tolerance)" for a start stuck at a cost 1e4×
    # the best: a stop without any accepted step names it
    from identification.lm import levenberg_marquardt

    def flat(u, jacobian):   # constant residual: no step can lower the cost
        r = np.array([5.0, 5.0])
        return (r, np.zeros((2, 1))) if jacobian else r

    stuck = levenberg_marquardt(flat, [0.0], [-10.0], [10.0])
    assert stuck.status == "converged" and "at the start (no step accepted)" in stuck.message

    def bowl(u, jacobian):
        r = np.array([u[0] - 3.0])
        return (r, np.ones((1, 1))) if jacobian else r

    moved = levenberg_marquardt(bowl, [0.0], [-10.0], [10.0])
    assert abs(moved.u[0] - 3.0) < 1e-6 and "at the start" not in moved.message


def test_the_summary_marks_starts_that_ended_far_above_the_best(tmp_path):
    logs = [read_log(p) for p in write_synthetic_logs(TRUTH, tmp_path, kinds=("steps",),
                                                      duration=6.0, seed=3)]
    result = fit(logs, ESTIMATE, base=START, settings=FitSettings(starts=2))
    result.starts["runs"][1]["cost"] = 50.0 * result.starts["runs"][0]["cost"]
    lines = [line for line in result.summary().splitlines() if line.startswith("  start")]
    assert "× the best" not in lines[0] and "50× the best" in lines[1]

"""Where gains come from (the SIMC rule, a GAINS.json) and the one check before a run."""

from __future__ import annotations

import json
import math

import pytest

from mpc.tuning import TuningResult
from sma_casadi.cli import main
from sma_casadi.controllers import CascadeGains, ControllerLimits, PIDGains, check_gains
from sma_casadi.errors import InputError
from sma_casadi.hysteresis import curve_temperature, major_curves
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.tuning_rules import default_gains, operating_point

#: The new-user trial's wire: the HT wire's μ± unloaded, shifted ≈ 24 K by 28 N + spring.
STRESSED = {"clausius_clapeyron": 1.5384615e-7, "bias_force": 28.0, "bias_spring_rate": 400.0,
            "mu_plus": 71.06, "mu_minus": 45.06}
STRESSED_ARGS = ["--preset", "flexinol_ht_500um",
                 *[a for name, value in STRESSED.items() for a in ("--set", f"{name}={value}")]]


def _stressed():
    return preset("flexinol_ht_500um").replace(**STRESSED)


def test_heating_curve_temperature_inverts_heating_curve_state():
    model, params = SMAModel(), _stressed()
    for xi in (0.2, 0.5, 0.8):
        temperature = model.heating_curve_temperature(params, xi)
        unloaded = float(curve_temperature(xi, params.mu_plus, params.sigma_plus))
        assert temperature > unloaded + 20.0   # the bias load's shift
        # erf∘erfinv round-trips to ~1e-9
        assert model.heating_curve_state(params, temperature)[1] == pytest.approx(xi, abs=1e-7)


def test_heating_curve_temperature_without_a_load_is_the_unloaded_curve():
    for name in ("paper", "flexinol_381um"):
        params = preset(name)
        assert SMAModel().heating_curve_temperature(params, 0.5) == params.mu_plus


def test_simc_operating_point_is_mid_stroke_on_the_shifted_heating_curve():
    model, params = SMAModel(), _stressed()
    (temperature, xi), voltage = operating_point(params, model)
    shift = float(model.stress_shift([temperature, 0.5], params.to_dict())[0])
    assert temperature == pytest.approx(params.mu_plus + shift, abs=1e-9)
    assert xi == pytest.approx(0.5, abs=1e-12)
    heating = float(major_curves(temperature, params.mu_plus + shift, params.sigma_plus,
                                 params.mu_minus + shift, params.sigma_minus)[0])
    assert heating == pytest.approx(0.5, abs=1e-12) and voltage > 0


@pytest.mark.parametrize("kind", ["pid", "cascade"])
def test_simc_gains_are_positive_on_a_stress_shifted_wire(kind):
    gains = default_gains(kind, _stressed())
    assert all(value > 0 for value in gains.to_vector()[::3]), gains          # kp
    assert all(value > 0 for value in gains.to_vector()[1::3]), gains         # ki


def test_default_cascade_heats_and_tracks_the_stress_shifted_wire(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "--controllers", "cascade", "--freqs", "0.05", "--duration", "20",
                 *STRESSED_ARGS, "--quiet", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    # measured 2.71 mm (tmax 90 °C caps the contraction; 4.5 mm and 0 J before the fix)
    assert row["energy_J"] > 10.0 and row["rmse_mm"] < 3.5


@pytest.mark.parametrize("gains, message", [
    (PIDGains(-1.0, 1.0), "kp = -1"),
    (PIDGains(0.0, 1.0), "kp = 0, must be finite and > 0"),
    (PIDGains(1.0, -3.0), "ki = -3, must be finite and ≥ 0"),
    (PIDGains(1.0, 1.0, -0.1), "kd = -0.1"),
    (PIDGains(math.nan, 1.0), "kp = nan"),
    (CascadeGains(PIDGains(1.0, math.inf), PIDGains(1.0, 1.0)), "outer.ki = inf"),
    (CascadeGains(PIDGains(1.0, 1.0), PIDGains(-2.0, 1.0)), "inner.kp = -2"),
])
def test_gains_that_are_not_positive_are_refused_naming_their_source(gains, message):
    with pytest.raises(InputError, match="^somewhere: ") as err:
        check_gains(gains, "somewhere")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_positive_gains_and_zero_ki_or_kd_pass_unchanged():
    gains = CascadeGains(PIDGains(1.0, 2.0), PIDGains(3.0, 0.0, 0.0))
    assert check_gains(gains, "x") is gains


def test_simc_rule_that_gives_negative_gains_is_an_input_error_naming_tmax():
    # tmax 60 °C is below the paper wire's mid-stroke 73 °C: the outer step test cools it
    params = preset("paper")
    with pytest.raises(InputError, match=r"^the SIMC rule \(cascade\) for these parameters: "
                                         r"outer\.kp = -.*above tmax 60"):
        default_gains("cascade", params, ControllerLimits.for_parameters(params, tmax=60.0))


def _negative_file(tmp_path):
    path = tmp_path / "negative.json"
    path.write_text(json.dumps({"controller": "cascade", "gains": {
        "outer": {"kp": -6.5, "ki": -72.8}, "inner": {"kp": 1.0, "ki": 10.0}}}))
    return path


COMMANDS = {
    "tune": (["tune", "--controller", "cascade", "--duration", "3", "--quiet"], "--start",
             "--out", "g.json"),
    "bench": (["bench", "--controllers", "cascade", "--freqs", "0.5", "--duration", "3",
               "--quiet"], "--gains", "--out", "b.json"),
    "codegen": (["codegen", "--controller", "cascade"], "--gains", "--out", "c"),
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("source", ["file", "simc"])
def test_non_positive_gains_stop_the_command_in_one_line_writing_nothing(
        tmp_path, capsys, command, source):
    argv, file_option, out_option, out_name = COMMANDS[command]
    if source == "file":
        negative = _negative_file(tmp_path)
        argv = [*argv, file_option, str(negative)]
        expected = f"error: {negative}: gains.outer.kp = -6.5, must be finite and > 0"
    else:
        argv = [*argv, "--tmax", "60"]
        expected = "error: the SIMC rule (cascade) for these parameters: outer.kp = -"
    out = tmp_path / "outputs" / out_name
    out.parent.mkdir()
    assert main([*argv, out_option, str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(expected) and err.count("\n") == 1, err
    assert list(out.parent.iterdir()) == []


def _result(objective, initial_objective, initial_hottest):
    gains = PIDGains(1.0, 1.0)
    return TuningResult(controller="pid", gains=gains, initial_gains=gains, start="simc",
                        objective=objective, initial_objective=initial_objective,
                        smoothed_objective=objective, max_temperature_C=88.25,
                        initial_max_temperature_C=initial_hottest, status="Converged",
                        iterations=8, wall_time_s=1.0, tmax=90.0)


def test_tuning_summary_says_higher_when_the_objective_rose():
    text = _result(16.962, 5.4053, 90.01).summary()
    assert "(213.8 % higher)" in text and "% lower" not in text


def test_tuning_summary_says_why_a_higher_objective_was_kept_from_a_start_above_tmax():
    text = _result(16.962, 5.4053, 90.01).summary()
    assert ("the start breaks the temperature bound (90.01 > tmax 90 °C): the feasible "
            "result is kept although its objective is higher") in text


def test_tuning_summary_of_an_improvement_is_unchanged():
    text = _result(2.0, 4.0, 95.0).summary()
    assert "(50.0 % lower)" in text and "breaks the temperature bound" not in text

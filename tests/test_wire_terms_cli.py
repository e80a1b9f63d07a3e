"""CLI of the real-wire features: quasi-static loops in ``fit``, ``simulate --compare``,
initial temperatures, the supply precedence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sma_casadi.cli import main
from sma_casadi.hysteresis import major_curves
from sma_casadi.parameters import load_parameters

CURVES = dict(mu_plus=78.9, sigma_plus=11.2, mu_minus=34.0, sigma_minus=5.8)
CC = 1 / 6.5e6


def write_loop(path, stress_mpa, seed=0):
    """A position loop at one stress, heated 0 → 200 °C and cooled back."""
    rng = np.random.default_rng(seed)
    up = np.linspace(0, 200, 100)
    temperature = np.concatenate([up, up[::-1][1:]])
    heating = np.arange(len(temperature)) < len(up)
    shift = CC * stress_mpa * 1e6
    xi_h, xi_c = major_curves(temperature, CURVES["mu_plus"] + shift, CURVES["sigma_plus"],
                              CURVES["mu_minus"] + shift, CURVES["sigma_minus"])
    xi = np.where(heating, np.asarray(xi_h, float).ravel(), np.asarray(xi_c, float).ravel())
    position = 30.0 * (1 - xi) + 0.2 + 0.01 * rng.standard_normal(len(xi))
    lines = ["temperature_C,position_mm,stress_MPa"]
    lines += [f"{t:.4f},{p:.6f},{stress_mpa:g}" for t, p in zip(temperature, position,
                                                               strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_fit_quasi_static_loops_writes_fit_json_parameters_and_plot(tmp_path, capsys):
    files = [write_loop(tmp_path / f"loop_{s}.csv", s, seed=s) for s in (50, 150, 250)]
    out, toml, png = tmp_path / "loops.json", tmp_path / "curves.toml", tmp_path / "loops.png"
    code, stdout, err = run(capsys, "fit", *files, "--preset", "flexinol_381um", "--estimate",
                            "mu_plus,sigma_plus,mu_minus,sigma_minus,clausius_clapeyron",
                            "--out", out, "--params-out", toml, "--plot", png)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["kind"] == "quasi_static_loops" and doc["status"] == "converged"
    cc = doc["parameters"]["clausius_clapeyron"]
    assert abs(cc["value"] - CC) < 0.02 * CC
    params = load_parameters(toml)
    assert params.clausius_clapeyron == pytest.approx(cc["value"], rel=1e-12)
    assert params.mu_plus == pytest.approx(CURVES["mu_plus"], rel=0.01)
    assert png.stat().st_size > 1000
    assert "clausius_clapeyron" in stdout and "wrote" in stdout


def test_fit_refuses_loops_mixed_with_time_logs(tmp_path, capsys):
    loop = write_loop(tmp_path / "loop.csv", 100)
    log = tmp_path / "log.csv"
    log.write_text("time_s,voltage_V,position_mm\n0,0,0\n0.01,1,0.1\n")
    out = tmp_path / "fit.json"
    code, _, err = run(capsys, "fit", loop, str(log), "--estimate", "mu_plus", "--out", out)
    assert code == 2 and err.count("\n") == 1 and "separately" in err
    assert not out.exists()


@pytest.mark.parametrize("option", [["--validate", "x.csv"], ["--offsets", "position_mm"],
                                    ["--starts", "3"], ["--fit-initial-temperature"]])
def test_fit_loops_refuses_options_of_time_logs(tmp_path, capsys, option):
    loop = write_loop(tmp_path / "loop.csv", 100)
    out = tmp_path / "fit.json"
    code, _, err = run(capsys, "fit", loop, "--estimate", "mu_plus", "--out", out, *option)
    assert code == 2 and err.count("\n") == 1 and "quasi-static loop" in err
    assert not out.exists()


def test_fit_loops_bad_name_is_one_line(tmp_path, capsys):
    loop = write_loop(tmp_path / "loop.csv", 100)
    out = tmp_path / "fit.json"
    code, _, err = run(capsys, "fit", loop, "--estimate", "h0", "--out", out)
    assert code == 2 and err.count("\n") == 1 and "quasi-static" in err
    assert not out.exists()


def _replay_log(tmp_path, comment="", offset=0.0):
    from identification.synthetic import steps_profile, synthetic_log
    from sma_casadi.data import write_csv
    from sma_casadi.parameters import preset

    time, voltage = steps_profile(duration=4.0)
    columns, comments = synthetic_log(preset("paper"), time, voltage, seed=1,
                                      offsets={"position_mm": offset})
    path = write_csv(tmp_path / "log.csv", columns, comments)
    if comment:
        path.write_text(comment + "\n" + path.read_text())
    return str(path)


def test_simulate_compare_prints_rmse_and_writes_json_and_figure(tmp_path, capsys):
    log = _replay_log(tmp_path, offset=0.5)
    cmp, png = tmp_path / "cmp.json", tmp_path / "cmp.png"
    code, out, err = run(capsys, "simulate", "--input", log, "--compare", "--out-compare", cmp,
                         "--plot", png, "--out", tmp_path / "sim.csv")
    assert code == 0, err
    doc = json.loads(cmp.read_text())["channels"]
    # the same wire: the residual is the noise (0.3 °C) and the 0.5 mm sensor offset
    assert 0.25 < doc["temperature_C"]["rmse"] < 0.4
    assert doc["position_mm"]["bias"] == pytest.approx(0.5, abs=0.01)
    assert "compare: temperature_C rmse" in out and "position_mm rmse" in out
    assert png.stat().st_size > 1000
    code, out, err = run(capsys, "simulate", "--input", log, "--compare", "--baseline-offset",
                         "--out-compare", cmp, "--out", tmp_path / "sim.csv")
    assert code == 0, err
    position = json.loads(cmp.read_text())["channels"]["position_mm"]
    assert position["offset"] == pytest.approx(0.5, abs=0.02)
    assert position["rmse"] < 0.03 and "baseline offset +0.49" in out


def test_simulate_compare_needs_input_and_out_compare_needs_compare(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", "--steps", "0:0,1:5", "--duration", "2", "--compare",
                       "--out", tmp_path / "s.csv")
    assert code == 2 and "--compare needs --input" in err and err.count("\n") == 1
    code, _, err = run(capsys, "simulate", "--input", _replay_log(tmp_path), "--out-compare",
                       tmp_path / "c.json", "--out", tmp_path / "s.csv")
    assert code == 2 and "--out-compare needs --compare" in err
    assert not (tmp_path / "s.csv").exists()


def test_simulate_starts_at_the_logs_initial_temperature_or_the_option(tmp_path, capsys):
    log = _replay_log(tmp_path, comment="# initial_temperature_C: 45.5")
    sim = tmp_path / "sim.csv"
    code, out, _ = run(capsys, "simulate", "--input", log, "--out", sim)
    assert code == 0 and "initial temperature 45.5 °C" in out
    first = sim.read_text().splitlines()[1].split(",")
    header = sim.read_text().splitlines()[0].split(",")
    assert float(first[header.index("temperature_C")]) == 45.5
    code, out, _ = run(capsys, "simulate", "--input", log, "--initial-temperature", "60",
                       "--out", sim)
    assert code == 0 and "from --initial-temperature" in out
    code, _, err = run(capsys, "simulate", "--input", log, "--initial-temperature", "nan",
                       "--out", sim)
    assert code == 2 and err.count("\n") == 1


def test_initial_temperature_comment_is_read_and_checked(tmp_path):
    from sma_casadi.data import DataError, read_log

    log = read_log(_replay_log(tmp_path, comment="# initial_temperature_C: 31.5"))
    assert log.initial_temperature == 31.5
    assert read_log(_replay_log(tmp_path)).initial_temperature is None
    with pytest.raises(DataError, match="initial_temperature_C comment 'warm'"):
        read_log(_replay_log(tmp_path, comment="# initial_temperature_C: warm"))


def test_voltage_and_duty_both_present_precedence_and_supply_error(tmp_path, capsys):
    from sma_casadi.data import DataError, read_log

    path = tmp_path / "both.csv"
    path.write_text("time_s,voltage_V,duty,position_mm\n0,0,0,0\n0.01,3,0.25,0.1\n")
    log = read_log(path)
    assert list(log.voltage) == [0.0, 3.0] and "duty" in log.ignored_columns
    with pytest.raises(DataError, match="both voltage_V and duty"):
        read_log(path, supply=24.0)
    code, _, err = run(capsys, "simulate", "--input", path, "--supply", "24",
                       "--out", tmp_path / "s.csv")
    assert code == 2 and err.count("\n") == 1 and "column duty" in err
    code, _, err = run(capsys, "simulate", "--input", path, "--out", tmp_path / "s.csv")
    assert code == 0 and "ignored column(s) duty" in err


def test_set_real_wire_terms_on_the_command_line(tmp_path, capsys):
    sim = tmp_path / "sim.csv"
    code, out, err = run(capsys, "simulate", "--steps", "0:0,0.5:5", "--duration", "2",
                         "--set", "thermal_expansion=2e-5", "--out", sim)
    assert code == 0, err
    hot = [float(r.split(",")[5]) for r in sim.read_text().splitlines()[1:]]
    assert max(hot) < 8.0 - 0.2   # 2e-5 × 0.273 m × 55 K ≈ 0.3 mm less than the stroke
    code, _, err = run(capsys, "simulate", "--steps", "0:0", "--duration", "1",
                       "--set", "bias_spring_rate=-5", "--out", tmp_path / "bad.csv")
    assert code == 2 and err.count("\n") == 1 and "bias_spring_rate must be ≥ 0" in err
    assert not (tmp_path / "bad.csv").exists()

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

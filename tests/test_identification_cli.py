"""``sma-casadi fit``: outputs, FIT.json contract, parameter file round trip, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.synthetic import write_synthetic_logs
from sma_casadi.cli import main
from sma_casadi.data import write_csv
from sma_casadi.parameters import Parameters, load_parameters

TRUTH = Parameters().replace(h0=50.0, mu_plus=75.0)
DESIGN_KEYS = {"status", "cost", "iterations", "wall_time_s", "parameters", "fixed",
               "correlation", "channels"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_logs")
    return [str(p) for p in write_synthetic_logs(TRUTH, out, kinds=("steps", "prbs"), seed=2,
                                                 duration=4.0, dt=0.02)]


def test_fit_writes_fit_json_plot_and_params(logs, tmp_path, capsys):
    out = tmp_path / "FIT.json"
    held_out = write_synthetic_logs(TRUTH, tmp_path / "val", kinds=("staircase",), seed=9,
                                    duration=4.0, dt=0.02)
    rc = main(["fit", logs[0], logs[1], "--estimate", "h0,mu_plus", "--out", str(out),
               "--plot", str(tmp_path / "FIT.png"), "--params-out", str(tmp_path / "p.toml"),
               "--validate", str(held_out[0]), "--profile", "mu_plus", "--starts", "2",
               "--sigma", "temperature_C=0.3"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(out.read_text())
    assert DESIGN_KEYS <= set(doc)
    assert doc["status"] == "converged"
    assert set(doc["parameters"]) == {"h0", "mu_plus"}
    for entry in doc["parameters"].values():
        assert set(entry) == {"value", "std", "ci95", "at_bound", "std_robust", "ci95_robust",
                              "std_discrepancy", "ci95_discrepancy", "std_discrepancy_gls"}
        assert entry["ci95"][0] < entry["value"] < entry["ci95"][1]
    assert set(doc["fixed"]) == set(Parameters.names()) - {"h0", "mu_plus"}
    assert doc["correlation"]["names"] == ["h0", "mu_plus"]
    assert np.allclose(np.diag(doc["correlation"]["matrix"]), 1.0)
    assert doc["channels"]["temperature_C"]["sigma"] == 0.3
    assert doc["channels"]["position_mm"]["rmse"] > 0
    assert abs(doc["parameters"]["h0"]["value"] - 50.0) < 4 * doc["parameters"]["h0"]["std"]
    assert "staircase" in doc["validation"] and "mu_plus" in doc["profiles"]
    assert doc["starts"]["n"] == 2
    for name in ("FIT.png", "FIT_validation.png", "FIT_profile_mu_plus.png"):
        assert (tmp_path / name).stat().st_size > 1000
    # the summary table and progress
    assert "h0" in captured.out and "±" in captured.out
    assert "iteration" in captured.err
    # the parameter file and FIT.json both work as --params
    p_toml = load_parameters(tmp_path / "p.toml")
    p_json = load_parameters(out)
    assert p_toml.h0 == pytest.approx(doc["parameters"]["h0"]["value"])
    assert p_json.mu_plus == pytest.approx(p_toml.mu_plus)
    rc = main(["simulate", "--steps", "0:0,0.5:5", "--duration", "1", "--params",
               str(tmp_path / "p.toml"), "--out", str(tmp_path / "sim.csv")])
    assert rc == 0


def test_quiet_prints_no_progress(logs, tmp_path, capsys):
    rc = main(["fit", logs[0], "--estimate", "h0", "--out", str(tmp_path / "f.json"),
               "--quiet"])
    assert rc == 0
    assert capsys.readouterr().err == ""


def _bad(argv, capsys, tmp_path, *needles):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not (tmp_path / "FIT.json").exists()
    return lines[0]


def test_bad_input_exit_2_one_line_no_output(logs, tmp_path, capsys):
    out = str(tmp_path / "FIT.json")
    _bad(["fit", logs[0], "--estimate", "h0,bogus", "--out", out], capsys, tmp_path, "bogus")
    _bad(["fit", logs[0], "--estimate", "h0", "--bounds", "h0=60:70", "--out", out], capsys,
         tmp_path, "h0", "excludes the start")
    _bad(["fit", logs[0], "--estimate", "h0", "--channels", "current_A", "--out", out], capsys,
         tmp_path, "current_A")
    _bad(["fit", logs[0], "--estimate", "h0", "--sigma", "temperature_C=abc", "--out", out],
         capsys, tmp_path, "--sigma")
    _bad(["fit", logs[0], "--estimate", "h0", "--profile", "mu_plus", "--out", out], capsys,
         tmp_path, "mu_plus")
    _bad(["fit", str(tmp_path / "missing.csv"), "--estimate", "h0", "--out", out], capsys,
         tmp_path, "missing.csv")
    # no measured channel
    write_csv(tmp_path / "nochan.csv", {"time_s": np.arange(5) * 0.1, "voltage_V": np.ones(5)})
    _bad(["fit", str(tmp_path / "nochan.csv"), "--estimate", "h0", "--out", out], capsys,
         tmp_path, "nochan.csv", "no measured channel")
    # a bad cell: file, row and column named
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,voltage_V,temperature_C\n0,0,26\n0.1,0,x\n")
    _bad(["fit", str(bad), "--estimate", "h0", "--out", out], capsys, tmp_path, "bad.csv",
         "row 3", "temperature_C")


def test_solver_failure_exit_1_with_status_failed(tmp_path, capsys):
    time = np.arange(6) * 5.0
    write_csv(tmp_path / "coarse.csv", {"time_s": time, "voltage_V": np.full(6, 5.0),
                                        "temperature_C": np.full(6, 80.0)})
    out = tmp_path / "FIT.json"
    rc = main(["fit", str(tmp_path / "coarse.csv"), "--estimate", "h0", "--max-step", "10",
               "--out", str(out), "--params-out", str(tmp_path / "p.toml")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "fit failed" in err and "Traceback" not in err
    doc = json.loads(out.read_text())
    assert doc["status"] == "failed" and doc["message"]
    assert not (tmp_path / "p.toml").exists()

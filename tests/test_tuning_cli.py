"""``sma-casadi tune`` and ``sma-casadi bench --gains`` with tuned gains."""

from __future__ import annotations

import json

import pytest

from sma_casadi.cli import main

QUICK = ["--duration", "3", "--substeps", "1", "--max-iter", "15", "--quiet"]


def test_tune_writes_gains_and_bench_uses_them(tmp_path, capsys):
    gains = tmp_path / "gains.json"
    figure = tmp_path / "tune.png"
    status = main(["tune", "--controller", "cascade", "--reference", "sine:0.5", *QUICK,
                   "--out", str(gains), "--plot", str(figure)])
    assert status == 0
    data = json.loads(gains.read_text())
    assert data["controller"] == "cascade" and set(data["gains"]) == {"outer", "inner"}
    assert data["objective"] < data["initial_objective"]
    assert data["max_temperature_C"] <= 90.0
    assert figure.stat().st_size > 0
    assert "exact objective" in capsys.readouterr().out

    bench = tmp_path / "bench.json"
    assert main(["bench", "--controllers", "cascade", "--freqs", "0.5", "--duration", "3",
                 "--gains", str(gains), "--quiet", "--out", str(bench)]) == 0
    rows = json.loads(bench.read_text())["rows"]
    assert rows[0]["controller"] == "cascade"
    # bench with the tuned gains is not bench with the default rule
    default = tmp_path / "default.json"
    assert main(["bench", "--controllers", "cascade", "--freqs", "0.5", "--duration", "3",
                 "--quiet", "--out", str(default)]) == 0
    assert rows[0]["rmse_mm"] != json.loads(default.read_text())["rows"][0]["rmse_mm"]


@pytest.mark.parametrize("argv, message", [
    (["--controller", "lqr"], "invalid choice: 'lqr'"),
    (["--controller", "pid", "--reference", "sine:-1"], "--reference 'sine:-1'"),
    (["--controller", "pid", "--reference", "ramp:3"], "--reference 'ramp:3'"),
    (["--controller", "pid", "--tmax", "20"], "infeasible"),
    (["--controller", "pid", "--robust", "-5"], "--robust"),
    (["--controller", "pid", "--set", "nonsense=1"], "nonsense"),
    (["--controller", "pid", "--solver", "bfgs"], "--solver"),
    (["--controller", "pid", "--reference", "sine:80"], "Nyquist frequency 50 Hz"),
    (["--controller", "pid", "--reference", "step:20@1"], "stroke [0, 8] mm"),
    (["--controller", "pid", "--reference", "step:-2"], "stroke [0, 8] mm"),
    (["--controller", "pid", "--reference", "sine:0.2:4:5"], "stroke [0, 8] mm"),
])
def test_bad_inputs_exit_2_without_output(tmp_path, capsys, argv, message):
    out = tmp_path / "gains.json"
    assert main(["tune", *argv, "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err and "Traceback" not in err
    assert err.count("\n") == 1
    assert not out.exists()


def test_ipopt_gauss_newton_from_the_command_line(tmp_path):
    gains = tmp_path / "gains.json"
    assert main(["tune", "--controller", "pid", "--reference", "sine:0.5", *QUICK,
                 "--solver", "ipopt", "--hessian", "gauss-newton", "--out", str(gains)]) == 0
    data = json.loads(gains.read_text())
    assert data["objective"] < data["initial_objective"] and data["max_temperature_C"] <= 90


def test_failed_tuning_exits_1_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "gains.json"
    status = main(["tune", "--controller", "pid", "--reference", "sine:0.5", "--tmax", "26.5",
                   "--duration", "2", "--substeps", "1", "--max-iter", "10", "--quiet",
                   "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 1 and "error: tuning pid from start 'simc'" in err
    assert not out.exists()


def test_start_file_of_the_wrong_controller_is_rejected(tmp_path, capsys):
    start = tmp_path / "start.json"
    start.write_text(json.dumps({"controller": "pid", "gains": {"kp": 1.0, "ki": 5.0}}))
    assert main(["tune", "--controller", "cascade", "--start", str(start), "--quiet",
                 "--out", str(tmp_path / "g.json")]) == 2
    assert "not 'cascade'" in capsys.readouterr().err

"""``sma-casadi estimate``: output columns, error report, figure, bad input."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from sma_casadi.cli import main
from sma_casadi.data import write_csv
from sma_casadi.estimator import ESTIMATE_COLUMNS
from sma_casadi.parameters import preset
from sma_casadi.simulator import simulate


@pytest.fixture
def log(tmp_path):
    """A simulated log with noisy current, measured temperature and position."""
    time = np.arange(0.0, 6.0, 0.01)
    voltage = np.where(time < 0.5, 0.0, 3.0 + 1.5 * np.sin(2 * np.pi * 0.4 * time))
    sim = simulate(preset("paper"), time, voltage)
    rng = np.random.default_rng(0)
    current = voltage / (sim.resistance + 0.15 * rng.standard_normal(len(time)))
    path = tmp_path / "log.csv"
    write_csv(path, {"time_s": time, "voltage_V": voltage, "current_A": current,
                     "temperature_C": sim.temperature, "position_mm": sim.position})
    return path, sim


def _read(path):
    with open(path) as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array([[float(c) if c else np.nan for c in r] for r in rows[1:]])


def test_estimate_writes_estimates_and_reports_error(log, tmp_path, capsys):
    path, sim = log
    out = tmp_path / "est.csv"
    assert main(["estimate", str(path), "--out", str(out), "--plot"]) == 0
    printed = capsys.readouterr().out
    assert "temperature_C: RMSE" in printed and "position_mm: RMSE" in printed
    assert (tmp_path / "est.png").stat().st_size > 0
    header, data = _read(out)
    assert header == list(ESTIMATE_COLUMNS)
    assert len(data) == len(sim.time)
    columns = dict(zip(header, data.T, strict=True))
    late = columns["time_s"] > 2.0
    assert np.abs(columns["temperature_C"] - sim.temperature)[late].max() < 2.0
    assert np.abs(columns["position_mm"] - sim.position)[late].max() < 0.2
    assert (columns["temperature_std_C"] > 0).all() and (columns["position_std_mm"] > 0).all()
    # zero-voltage rows have no reading
    assert np.isnan(columns["resistance_ohm"][columns["voltage_V"] == 0]).all()


def test_estimate_without_truth_columns_prints_no_error(tmp_path, capsys):
    time = np.arange(0.0, 1.0, 0.01)
    voltage = np.full_like(time, 2.0)
    path = tmp_path / "vi.csv"
    write_csv(path, {"time_s": time, "voltage_V": voltage, "current_A": voltage / 192.0})
    assert main(["estimate", str(path), "--out", str(tmp_path / "e.csv")]) == 0
    assert "RMSE" not in capsys.readouterr().out


def test_log_without_current_is_rejected(tmp_path, capsys):
    path = tmp_path / "nocurrent.csv"
    write_csv(path, {"time_s": [0.0, 0.01, 0.02], "voltage_V": [1.0, 1.0, 1.0],
                     "temperature_C": [26.0, 26.1, 26.2]})
    out = tmp_path / "est.csv"
    assert main(["estimate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "current_A" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("argv", [["--resistance-noise", "-1"], ["--current-noise", "nan"]])
def test_bad_noise_settings_are_rejected(log, tmp_path, argv, capsys):
    path, _ = log
    out = tmp_path / "est.csv"
    assert main(["estimate", str(path), "--out", str(out), *argv]) == 2
    assert capsys.readouterr().err.startswith("error: ")
    assert not out.exists()


def test_log_with_only_zero_voltage_is_rejected(tmp_path, capsys):
    path = tmp_path / "off.csv"
    write_csv(path, {"time_s": [0.0, 0.01, 0.02], "voltage_V": [0.0, 0.0, 0.0],
                     "current_A": [0.0, 0.0, 0.0]})
    out = tmp_path / "est.csv"
    assert main(["estimate", str(path), "--out", str(out)]) == 2
    assert "no usable reading" in capsys.readouterr().err
    assert not out.exists()

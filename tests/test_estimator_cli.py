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


def _warm_log(tmp_path, name, comment: bool, temperature: bool):
    """A wire cooling from 60 °C at 3 V, logged with or without its start."""
    from sma_casadi.model import SMAModel

    params = preset("paper")
    time = np.arange(0.0, 2.0, 0.01)
    voltage = np.full_like(time, 3.0)
    sim = simulate(params, time, voltage, x0=SMAModel().heating_curve_state(params, 60.0))
    columns = {"time_s": time, "voltage_V": voltage, "current_A": voltage / sim.resistance}
    if temperature:
        columns["temperature_C"] = sim.temperature
    path = tmp_path / name
    write_csv(path, columns, {"initial_temperature_C": "60"} if comment else None)
    return path


@pytest.mark.parametrize("comment, temperature, source", [
    (True, True, "warm.csv initial_temperature_C"),
    (False, True, "warm.csv first temperature_C sample"),
    (True, False, "warm.csv initial_temperature_C")])
def test_estimate_starts_at_the_logs_initial_temperature_as_fit_does(
        tmp_path, capsys, comment, temperature, source):
    path = _warm_log(tmp_path, "warm.csv", comment, temperature)
    assert main(["estimate", str(path), "--out", str(tmp_path / "e.csv")]) == 0
    printed = capsys.readouterr().out
    assert f"initial temperature 60 °C (from {tmp_path / source})" in printed
    assert main(["estimate", str(path), "--initial-temperature", "60",
                 "--out", str(tmp_path / "given.csv")]) == 0
    assert "(from --initial-temperature)" in capsys.readouterr().out
    _, from_log = _read(tmp_path / "e.csv")
    _, given = _read(tmp_path / "given.csv")
    np.testing.assert_array_equal(from_log, given)


def test_estimate_option_overrides_the_log_and_no_start_means_ambient(tmp_path, capsys):
    path = _warm_log(tmp_path, "warm.csv", comment=True, temperature=True)
    assert main(["estimate", str(path), "--initial-temperature", "26",
                 "--out", str(tmp_path / "e.csv")]) == 0
    assert "initial temperature 26 °C (from --initial-temperature)" in capsys.readouterr().out
    cold = _warm_log(tmp_path, "cold.csv", comment=False, temperature=False)
    assert main(["estimate", str(cold), "--out", str(tmp_path / "c.csv")]) == 0
    assert "(from the model's ambient)" in capsys.readouterr().out


def test_estimate_warns_when_readings_are_far_outside_the_models_resistance(log, tmp_path,
                                                                           capsys):
    from sma_casadi.data import read_log

    path, _ = log
    assert main(["estimate", str(path), "--out", str(tmp_path / "a.csv")]) == 0
    assert "warning" not in capsys.readouterr().err
    milliamps = tmp_path / "mA.csv"
    logged = read_log(path)
    write_csv(milliamps, {"time_s": logged.time, "voltage_V": logged.voltage,
                          "current_A": 1e3 * logged.channels["current_A"]})
    assert main(["estimate", str(milliamps), "--out", str(tmp_path / "e.csv")]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {milliamps}: the readings v/i have median ")
    assert "below the model's" in err and "not mA" in err and err.count("\n") == 1


@pytest.mark.parametrize("sign_v, sign_i, what", [
    (1.0, -1.0, "current_A is negative at all 3 samples"),
    (-1.0, 1.0, "current_A has the opposite sign of voltage_V at all 3 samples")])
def test_estimate_names_a_reversed_current(tmp_path, capsys, sign_v, sign_i, what):
    path = tmp_path / "neg.csv"
    write_csv(path, {"time_s": [0.0, 0.01, 0.02], "voltage_V": [sign_v * 2.0] * 3,
                     "current_A": [sign_i * 0.01] * 3})
    out = tmp_path / "est.csv"
    assert main(["estimate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"no usable reading: {what} with |voltage| ≥ 0.05 V" in err and err.count("\n") == 1
    assert not out.exists()

"""Open-loop simulation: zero-order hold on uniform and non-uniform grids, step profiles."""

import numpy as np
import pytest

from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.simulator import (
    SimulationResult,
    parse_steps,
    refine_grid,
    simulate,
    step_profile,
)


@pytest.fixture(scope="module")
def model():
    return SMAModel()


def test_parse_steps():
    assert parse_steps("0:0, 1:5,6:0") == [(0.0, 0.0), (1.0, 5.0), (6.0, 0.0)]
    for bad in ("0:0,1", "a:1", "0:0,0:1", "1:0,0:1", "0:nan", "", "0:0,,1:1"):
        with pytest.raises(ValueError, match="--steps"):
            parse_steps(bad)


def test_step_profile_is_zero_order_hold():
    time, voltage = step_profile([(0.5, 5.0), (1.0, 2.0)], duration=1.5, dt=0.25)
    np.testing.assert_allclose(time, [0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5])
    np.testing.assert_array_equal(voltage, [0, 0, 5, 5, 2, 2, 2])
    with pytest.raises(ValueError, match="positive"):
        step_profile([(0, 1)], duration=0.0)
    with pytest.raises(ValueError, match="positive"):
        step_profile([(0, 1)], duration=1.0, dt=-0.1)


def test_refine_grid():
    interval, lengths, end = refine_grid(np.array([0.0, 0.001, 0.0035, 0.004]), 1e-3)
    np.testing.assert_array_equal(interval, [0, 1, 1, 1, 2])
    np.testing.assert_allclose(lengths, [1e-3, 2.5e-3 / 3, 2.5e-3 / 3, 2.5e-3 / 3, 5e-4])
    np.testing.assert_array_equal(end, [0, 3, 4])


def test_non_uniform_grid_matches_uniform(model):
    """A log's own grid gives the same states as a fine uniform grid at common times."""
    p = preset("paper")
    fine = np.round(np.arange(0.0, 3.0 + 1e-9, 0.001), 6)
    volts = np.where(fine < 1.0, 5.0, np.where(fine < 2.0, 0.0, 3.0))
    reference = simulate(p, fine, volts, model=model)
    rng = np.random.default_rng(5)
    pick = np.unique(np.concatenate([[0], rng.choice(len(fine), 60, replace=False),
                                     [1000, 2000, len(fine) - 1]]))
    # Keep the switching instants so that the held voltage is the same.
    coarse = simulate(p, fine[pick], volts[pick], model=model)
    for name in ("temperature", "martensite_fraction", "position", "current"):
        np.testing.assert_allclose(getattr(coarse, name), getattr(reference, name)[pick],
                                   rtol=1e-6, atol=1e-6, err_msg=name)


def test_voltage_is_held_after_each_sample(model):
    """Row k's voltage acts from time[k] to time[k+1]; the last one only sets the current."""
    p = preset("paper")
    time = np.array([0.0, 0.5, 1.0])
    run = simulate(p, time, [0.0, 5.0, 0.0], model=model)
    assert run.temperature[1] == p.ambient_temperature   # nothing applied before 0.5 s
    assert run.temperature[2] > p.ambient_temperature + 20
    assert run.current[1] == pytest.approx(5.0 / run.resistance[1])
    assert run.current[2] == 0.0
    last = simulate(p, time, [0.0, 5.0, 24.0], model=model)
    assert last.temperature[2] == run.temperature[2]


def test_initial_state_and_validation(model):
    p = preset("paper")
    run = simulate(p, [0.0], [3.0], x0=[60.0, 0.5], model=model)
    assert run.temperature[0] == 60.0 and run.martensite_fraction[0] == 0.5
    assert run.position[0] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="same length"):
        simulate(p, [0.0, 1.0], [1.0], model=model)
    with pytest.raises(ValueError, match="strictly increasing"):
        simulate(p, [0.0, 1.0, 1.0], [1.0, 1.0, 1.0], model=model)


def test_result_columns_csv_and_plot(model, tmp_path):
    from sma_casadi.data import read_log

    p = preset("paper")
    time, voltage = step_profile(parse_steps("0:0,0.2:5"), duration=1.0, dt=0.01)
    run = simulate(p, time, voltage, model=model)
    assert isinstance(run, SimulationResult)
    assert list(run.columns()) == ["time_s", "voltage_V", "current_A", "temperature_C",
                                   "resistance_ohm", "position_mm", "martensite_fraction"]
    log = read_log(run.to_csv(tmp_path / "sim.csv"))
    np.testing.assert_array_equal(log.time, run.time)
    np.testing.assert_array_equal(log.channels["position_mm"], run.position)
    assert log.ignored_columns == []
    fig = run.plot(tmp_path / "sim.png", title="step")
    assert (tmp_path / "sim.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(fig.axes) == 4


def test_blocks_do_not_change_the_result(model, monkeypatch):
    """Long runs are integrated in fixed-size blocks; the block size is invisible."""
    import sma_casadi.simulator as simulator

    p = preset("paper")
    time = np.sort(np.random.default_rng(2).uniform(0.0, 3.0, 200))
    volts = np.where(time < 1.0, 6.0, 0.0)
    whole = simulate(p, time, volts, model=model)
    monkeypatch.setattr(simulator, "BLOCK", 7)
    small = simulate(p, time, volts, model=model)
    np.testing.assert_allclose(small.temperature, whole.temperature, rtol=0, atol=1e-12)
    np.testing.assert_allclose(small.martensite_fraction, whole.martensite_fraction, rtol=0,
                               atol=1e-14)

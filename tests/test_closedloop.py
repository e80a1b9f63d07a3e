"""Closed-loop harness: both execution paths agree, row convention, metrics, noise, defaults."""

import numpy as np
import pytest

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDController,
    PIDGains,
    make_pid_controller,
)
from sma_casadi.data import read_log
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.protocols import ControllerBase, SteppedController, as_stepped_controller
from sma_casadi.reference import Sine, Step
from sma_casadi.tuning_rules import default_gains

PAPER = preset("paper")
LIMITS = ControllerLimits.for_parameters(PAPER)
NOISY = ClosedLoopSettings(duration=3.0, noise={"position_mm": 0.02, "temperature_C": 0.5},
                           seed=11)


class Stepped:
    """A symbolic controller hidden behind the Python-controller protocol."""

    name = "stepped"

    def __init__(self, controller):
        self.controller = controller
        self.samples = []

    def reset(self, sample, time):
        self.controller.reset(sample, time)

    def step(self, time, sample, reference_preview):
        self.samples.append(dict(sample))
        return self.controller.step(time, sample, reference_preview)


def controllers():
    return {"pid": PIDController(PIDGains(1.0, 8.0, 0.02), LIMITS),
            "cascade": CascadePIDController(CascadeGains(PIDGains(5.0, 30.0),
                                                         PIDGains(0.8, 10.0)), LIMITS)}


@pytest.mark.parametrize("kind", ["pid", "cascade"])
def test_mapaccum_path_equals_python_path(kind):
    controller = controllers()[kind]
    fast = run_closed_loop(controller, PAPER, Sine(0.2), NOISY)
    slow = run_closed_loop(Stepped(controller), PAPER, Sine(0.2), NOISY)
    assert fast.solve_times is None and slow.solve_times is not None
    assert len(fast.time) == len(slow.time) == 300
    for name in ("position", "temperature", "voltage", "martensite_fraction", "current"):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=0, atol=1e-9,
                                   err_msg=name)
    assert np.ptp(fast.voltage) > 1.0, "the loop must do something"


def test_row_convention():
    """Row k: plant state at time[k]; voltage[k] held from time[k] to time[k+1]."""
    controller = controllers()["cascade"]
    run = run_closed_loop(controller, PAPER, Sine(0.2), ClosedLoopSettings(duration=2.0))
    model = SMAModel()
    step = model.discrete_step(0.01)
    theta = PAPER.to_vector()
    assert run.temperature[0] == PAPER.ambient_temperature and run.position[0] == 0.0
    np.testing.assert_allclose(run.time, np.arange(200) * 0.01)
    for k in (0, 1, 57, 198):
        x_next = np.asarray(step([run.temperature[k], run.martensite_fraction[k]],
                                 run.voltage[k], theta)).ravel()
        assert x_next[0] == pytest.approx(run.temperature[k + 1], abs=1e-9)
        assert x_next[1] == pytest.approx(run.martensite_fraction[k + 1], abs=1e-12)
    # The current of row k flows under voltage[k].
    resistance = np.asarray(model.outputs.map(200)(
        np.vstack([run.temperature, run.martensite_fraction]), 0.0, theta))[2]
    np.testing.assert_allclose(run.current, run.voltage / resistance, rtol=1e-12)


def test_python_controller_sees_previous_voltage_and_its_current():
    stepped = Stepped(controllers()["pid"])
    run = run_closed_loop(stepped, PAPER, Sine(0.2), ClosedLoopSettings(duration=0.5))
    assert stepped.samples[0]["voltage_V"] == 0.0 and stepped.samples[0]["current_A"] == 0.0
    for k in (1, 10, 40):
        sample = stepped.samples[k]
        assert sample["voltage_V"] == run.voltage[k - 1]
        resistance = run.voltage[k - 1] / sample["current_A"]
        assert resistance == pytest.approx(PAPER.rho_martensite * PAPER.wire_length**2
                                           / PAPER.volume, rel=0.2)
        assert sample["position_mm"] == run.position[k]


def test_metrics_over_last_full_period():
    run = run_closed_loop(controllers()["pid"], PAPER, Sine(0.1),
                          ClosedLoopSettings(duration=25.0))
    window = run.time >= 25.0 - 10.0 - 1e-9
    assert window.sum() == 1000   # exactly one 10 s period of 10 ms samples
    error = run.position[window] - run.reference[window]
    m = run.metrics
    assert m.rmse_mm == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-12)
    assert m.max_abs_error_mm == pytest.approx(np.max(np.abs(error)), rel=1e-12)
    assert m.max_temperature_C == run.temperature.max()   # over the whole run
    # Σ v²/R Ts over the whole run, with i = v/R (test_row_convention).
    assert m.energy_J == pytest.approx(np.sum(run.voltage * run.current) * 0.01, rel=1e-12)
    assert m.energy_J > 0
    whole = np.sqrt(np.mean((run.position - run.reference) ** 2))
    assert whole > m.rmse_mm, "the start-up transient must be excluded"
    assert set(m.to_dict()) == {"rmse_mm", "max_abs_error_mm", "max_temperature_C", "energy_J"}


def test_noise_is_reproducible():
    controller = controllers()["pid"]
    a = run_closed_loop(controller, PAPER, Sine(0.2), NOISY)
    b = run_closed_loop(controller, PAPER, Sine(0.2), NOISY)
    other = ClosedLoopSettings(duration=3.0, noise=NOISY.noise, seed=12)
    c = run_closed_loop(controller, PAPER, Sine(0.2), other)
    quiet = run_closed_loop(controller, PAPER, Sine(0.2), ClosedLoopSettings(duration=3.0))
    np.testing.assert_array_equal(a.voltage, b.voltage)
    assert np.max(np.abs(a.voltage - c.voltage)) > 1e-3
    assert np.max(np.abs(a.voltage - quiet.voltage)) > 1e-3
    # Noise corrupts only what the controller measures: the true signals are recorded.
    np.testing.assert_allclose(a.position, 8 * (1 - a.martensite_fraction), atol=1e-12)


def test_trajectory_csv(tmp_path):
    run = run_closed_loop(controllers()["cascade"], PAPER, Sine(0.2),
                          ClosedLoopSettings(duration=1.0))
    path = run.to_csv(tmp_path / "cascade_0.2.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "time_s,reference_mm,position_mm,temperature_C,voltage_V"
    log = read_log(path)
    np.testing.assert_array_equal(log.voltage, run.voltage)
    np.testing.assert_array_equal(log.channels["position_mm"], run.position)
    assert np.all(np.isfinite(run.inner_reference))   # the cascade's temperature reference
    pid = run_closed_loop(controllers()["pid"], PAPER, Sine(0.2), ClosedLoopSettings(duration=1))
    assert np.all(np.isnan(pid.inner_reference))


@pytest.mark.parametrize("kind", ["pid", "cascade"])
def test_default_gains_track_slow_sine(kind):
    """SIMC default gains: stable, RMSE 0.14 (pid) / 0.16 (cascade) mm measured at 0.05 Hz."""
    gains = default_gains(kind, PAPER, LIMITS)
    run = run_closed_loop(make_pid_controller(kind, gains, LIMITS), PAPER, Sine(0.05))
    assert run.time[-1] == pytest.approx(40.0 - 0.01)   # two periods
    m = run.metrics
    assert m.rmse_mm < 0.5
    assert m.max_abs_error_mm < 1.5
    first = np.abs(run.error[(run.time > 5) & (run.time < 20)]).max()
    assert m.max_abs_error_mm <= first + 0.1, "error must not grow: a stable loop"
    if kind == "cascade":
        assert m.max_temperature_C <= LIMITS.tmax + 1.0


def test_step_reference_holds_setpoint():
    gains = default_gains("cascade", PAPER, LIMITS)
    run = run_closed_loop(CascadePIDController(gains, LIMITS), PAPER, Step(5.0, at=1.0,
                                                                          duration=10.0))
    assert abs(run.position[-1] - 5.0) < 0.05
    assert np.all(np.isfinite(run.voltage))


def test_controllers_are_stepped_controllers():
    """PID, cascade and the self-sensing wrapper conform to the protocol the loop drives."""
    from sma_casadi.estimation import SelfSensingController

    for controller in controllers().values():
        assert isinstance(controller, SteppedController)
        assert as_stepped_controller(controller) is controller
        assert (controller.preview_length, controller.failures) == (1, 0)
        assert controller.inner_references is None
    wrapped = SelfSensingController(controllers()["cascade"], PAPER, LIMITS)
    assert isinstance(wrapped, SteppedController) and wrapped.name == "cascade_selfsensing"


def test_reset_and_step_only_get_the_protocol_defaults():
    view = as_stepped_controller(Stepped(controllers()["pid"]))
    assert isinstance(view, SteppedController)
    assert (view.name, view.preview_length, view.failures, view.inner_references) == (
        "stepped", 1, 0, None)
    with pytest.raises(TypeError, match="not a controller"):
        as_stepped_controller(object())


def test_closed_loop_calls_prepare_and_reads_failures():
    class Counting(ControllerBase):
        name = "counting"
        preview_length = 3

        def prepare(self, time, reference):
            self.grid = (len(time), len(reference))

        def reset(self, measurement, time=0.0):
            self.failures = 0

        def step(self, time, measurement, reference_preview):
            assert len(reference_preview) == 3
            self.failures += 1
            return 1.0

    controller = Counting()
    run = run_closed_loop(controller, PAPER, Sine(0.2), ClosedLoopSettings(duration=0.5))
    assert controller.grid == (50, 50)
    assert run.failures == 50 and run.controller == "counting"


def test_plot_leaves_the_backend_and_keeps_one_colour_per_controller(tmp_path):
    """Saving draws off-screen (pyplot untouched); each controller one colour in every
    panel, the reference black dashed on top, tmax with a legend entry."""
    import matplotlib
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    plt.switch_backend("svg")
    try:
        runs = [run_closed_loop(c, PAPER, Sine(0.2), ClosedLoopSettings(duration=1.0))
                for c in controllers().values()]
        figures = plt.get_fignums()
        fig = runs[0].plot(tmp_path / "runs.png", others=runs[1:], tmax=LIMITS.tmax)
        assert (tmp_path / "runs.png").read_bytes()[:4] == b"\x89PNG"
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == figures
        colours = {}
        for ax in fig.axes:
            for line in ax.get_lines():
                colours.setdefault(line.get_label(), set()).add(line.get_color())
        assert colours["pid"] != colours["cascade"]
        assert all(len(c) == 1 for c in colours.values()), colours
        position = fig.axes[0]
        reference = next(x for x in position.get_lines() if x.get_label() == "reference")
        assert reference.get_color() == "k" and reference.get_linestyle() == "--"
        assert reference.get_zorder() > max(x.get_zorder() for x in position.get_lines()
                                            if x is not reference)
        labels = fig.axes[1].get_legend_handles_labels()[1]
        assert "tmax" in labels
        shown = runs[0].plot(others=runs[1:])
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() != figures
        plt.close(shown)
    finally:
        plt.switch_backend(before)


def test_noise_streams_and_draws_give_the_same_numbers_in_chunks():
    from sma_casadi.stepping import NOISE_CHANNELS, noise_draws, noise_streams

    sigma = {"position_mm": 0.01, "temperature_C": 0.3, "current_A": 0.002}
    whole = noise_draws(sigma, 7, 50)
    streams = noise_streams(sigma, 7, 50)
    for name in NOISE_CHANNELS:
        chunks = [streams[name].normal(0.0, sigma[name], k) for k in (20, 30)]
        np.testing.assert_array_equal(np.concatenate(chunks), whole[name])
    one = np.random.default_rng(7)        # the order: all position, then temperature, then current
    for name in NOISE_CHANNELS:
        np.testing.assert_array_equal(one.normal(0.0, sigma[name], 50), whole[name])

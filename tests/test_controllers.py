"""PID and cascade PID against a plain-Python reading of their documented equations."""

import json

import numpy as np
import pytest

from sma_casadi.controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDController,
    PIDGains,
    gains_from_dict,
    load_gains,
    make_pid_controller,
    save_gains,
)
from sma_casadi.errors import InputError


class ReferencePID:
    """The documented discrete PID, written from the docstrings only.

    u = clip(kp e + I + D, lo, hi), e = r − y;
    D ← a D − kd/(Tf + Ts) (y − y_prev), a = Tf/(Tf + Ts)  (filtered, on the measurement);
    I ← clip(I + ki Ts e, min(I, lo − P − D), max(I, hi − P − D))  (anti-windup).
    """

    def __init__(self, gains, lower, upper, ts, tf, integral=0.0, previous=0.0):
        self.kp, self.ki, self.kd = gains
        self.lower, self.upper, self.ts, self.tf = lower, upper, ts, tf
        self.integral, self.derivative, self.previous = integral, 0.0, previous

    def step(self, measurement, reference):
        error = reference - measurement
        proportional = self.kp * error
        a = self.tf / (self.tf + self.ts)
        self.derivative = (a * self.derivative
                           - self.kd / (self.tf + self.ts) * (measurement - self.previous))
        output = min(max(proportional + self.integral + self.derivative, self.lower), self.upper)
        low = min(self.integral, self.lower - proportional - self.derivative)
        high = max(self.integral, self.upper - proportional - self.derivative)
        self.integral = min(max(self.integral + self.ki * self.ts * error, low), high)
        self.previous = measurement
        return output


def random_signals(seed, n=400):
    """Positions that wander (and jump) and references that step, in mm; temperatures in °C."""
    rng = np.random.default_rng(seed)
    position = np.clip(np.cumsum(rng.normal(0, 0.2, n)) + 4, 0, 8)
    position[rng.integers(0, n, 5)] += rng.normal(0, 2, 5)
    reference = np.repeat(rng.uniform(0, 8, n // 50), 50)
    temperature = 26 + np.abs(np.cumsum(rng.normal(0, 2.0, n)))
    return position, temperature, reference


LIMITS = ControllerLimits(sample_time=0.01, vmax=10.0, tmax=90.0, ambient_temperature=26.0,
                          derivative_filter=0.05)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pid_matches_documented_equations(seed):
    gains = PIDGains(kp=2.0, ki=15.0, kd=0.3)
    controller = PIDController(gains, LIMITS)
    position, temperature, reference = random_signals(seed)
    expected = ReferencePID(gains.to_vector(), 0.0, 10.0, 0.01, 0.05, previous=position[0])
    controller.reset([position[0], temperature[0]])
    saturated = 0
    for y, t, r in zip(position, temperature, reference, strict=True):
        v = controller.step(0.0, {"position_mm": y, "temperature_C": t}, [r])
        assert v == pytest.approx(expected.step(y, r), abs=1e-12)
        saturated += v in (0.0, 10.0)
    assert 0 < saturated < len(position), "the signals must exercise both saturation and not"


@pytest.mark.parametrize("seed", [0, 1])
def test_cascade_matches_documented_equations(seed):
    gains = CascadeGains(outer=PIDGains(3.0, 20.0, 0.1), inner=PIDGains(0.8, 10.0, 0.02))
    controller = CascadePIDController(gains, LIMITS)
    position, temperature, reference = random_signals(seed)
    outer = ReferencePID(gains.outer.to_vector(), 26.0, 90.0, 0.01, 0.05, integral=26.0,
                         previous=position[0])
    inner = ReferencePID(gains.inner.to_vector(), 0.0, 10.0, 0.01, 0.05,
                         previous=temperature[0])
    memory = controller.initial_memory([position[0], temperature[0]])
    references = []
    for y, t, r in zip(position, temperature, reference, strict=True):
        v, memory, temperature_ref = controller.step_function(memory, [y, t], r,
                                                              controller.gain_vector)
        expected_ref = outer.step(y, r)
        assert float(temperature_ref) == pytest.approx(expected_ref, abs=1e-10)
        assert float(v) == pytest.approx(inner.step(t, expected_ref), abs=1e-10)
        references.append(float(temperature_ref))
    references = np.array(references)
    assert references.min() >= 26.0 and references.max() <= 90.0
    assert np.any(references == 26.0) and np.any(references == 90.0)


def test_cascade_starts_without_heating():
    controller = CascadePIDController(CascadeGains(PIDGains(1.0), PIDGains(1.0)), LIMITS)
    memory = controller.initial_memory([0.0, 26.0])
    v, _, temperature_ref = controller.step_function(memory, [0.0, 26.0], 0.0,
                                                     controller.gain_vector)
    assert float(temperature_ref) == 26.0 and float(v) == 0.0


def test_anti_windup_never_winds_further_into_saturation():
    """While the output is saturated the integral never moves further into saturation."""
    controller = PIDController(PIDGains(kp=1.0, ki=50.0, kd=0.0), LIMITS)
    memory = controller.initial_memory([0.0, 26.0])
    integrals = []
    for _ in range(200):   # a reference far out of reach: saturated high all along
        v, memory, _ = controller.step_function(memory, [0.0, 26.0], 20.0, controller.gain_vector)
        assert float(v) == 10.0
        integrals.append(float(memory[0]))
    # p = kp e = 20 V alone exceeds vmax: the integral (starting at 0) must not grow at all,
    # where a naive integrator would reach ki Ts e · 200 = 2000 V.
    assert max(integrals) <= 0.0
    # Recovery is immediate when the error changes sign: no wound-up integral to unwind.
    v, memory, _ = controller.step_function(memory, [5.0, 26.0], 4.0, controller.gain_vector)
    assert float(v) < 10.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_anti_windup_property_random(seed):
    gains = PIDGains(kp=2.0, ki=30.0, kd=0.2)
    controller = PIDController(gains, LIMITS)
    position, temperature, reference = random_signals(seed, 300)
    memory = controller.initial_memory([position[0], temperature[0]])
    for y, r in zip(position, reference, strict=True):
        integral = float(memory[0])
        v, memory, _ = controller.step_function(memory, [y, 26.0], r, gains.to_vector())
        new_integral, derivative = float(memory[0]), float(memory[1])
        unsaturated = gains.kp * (r - y) + new_integral + derivative
        if new_integral > integral + 1e-12:   # moved up: it must not push u above vmax
            assert unsaturated <= 10.0 + 1e-9
        if new_integral < integral - 1e-12:   # moved down: not below 0 V
            assert unsaturated >= -1e-9
        assert 0.0 <= float(v) <= 10.0


@pytest.mark.parametrize("kind", ["pid", "cascade"])
def test_smoothed_controller_approaches_exact(kind):
    if kind == "pid":
        gains = PIDGains(2.0, 15.0, 0.3)
        build = PIDController
    else:
        gains = CascadeGains(PIDGains(3.0, 20.0, 0.1), PIDGains(0.8, 10.0, 0.02))
        build = CascadePIDController
    position, temperature, reference = random_signals(4, 300)

    def voltages(smoothing):
        limits = ControllerLimits(sample_time=0.01, smoothing=smoothing)
        controller = build(gains, limits)
        controller.reset([position[0], temperature[0]])
        return np.array([controller.step(0.0, [y, t], [r])
                         for y, t, r in zip(position, temperature, reference, strict=True)])

    exact = voltages(0.0)
    errors = [np.max(np.abs(voltages(s) - exact)) for s in (1.0, 0.1, 0.01, 0.001)]
    assert errors[0] > 1e-3
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 0.01


def test_smoothed_controller_is_differentiable():
    import casadi as ca

    controller = PIDController(PIDGains(2.0, 15.0, 0.3), ControllerLimits(smoothing=0.1))
    gains = ca.SX.sym("g", 3)
    v, _, _ = controller.step_function([0.0, 0.0, 1.0], [1.0, 26.0], 30.0, gains)
    grad = ca.Function("g", [gains], [ca.jacobian(v, gains)])([2.0, 15.0, 0.3])
    # Saturated high, yet the smoothed output still feels kp.
    assert float(grad[0]) > 0


def test_gains_files(tmp_path):
    pid = PIDGains(1.5, 2.5, 0.1)
    path = save_gains(tmp_path / "GAINS.json", "pid", pid, objective=1.0)
    assert json.loads(path.read_text())["gains"] == {"kp": 1.5, "ki": 2.5, "kd": 0.1}
    assert load_gains(path) == ("pid", pid)
    cascade = CascadeGains(PIDGains(1.0, 2.0), PIDGains(3.0, 4.0, 0.5))
    assert load_gains(save_gains(tmp_path / "c.json", "cascade", cascade)) == ("cascade", cascade)
    assert gains_from_dict("pid", {"kp": 2}) == PIDGains(2.0, 0.0, 0.0)
    assert cascade.to_vector() == [1.0, 2.0, 0.0, 3.0, 4.0, 0.5]


@pytest.mark.parametrize(("kind", "gains", "words"), [
    ("pid", {"ki": 1.0}, "kp"),
    ("pid", {"kp": "big"}, "finite number"),
    ("pid", {"kp": 1.0, "kx": 1.0}, "unknown gain"),
    ("cascade", {"outer": {"kp": 1.0}}, "outer' and 'inner"),
    ("lqr", {"kp": 1.0}, "unknown controller"),
])
def test_bad_gains(kind, gains, words):
    with pytest.raises(InputError, match=words):
        gains_from_dict(kind, gains, "G.json")


def test_limits_and_gains_are_frozen():
    with pytest.raises(AttributeError):
        LIMITS.vmax = 5.0
    with pytest.raises(AttributeError):
        PIDGains(1.0).kp = 2.0


def test_one_factory_builds_both_kinds():
    limits = ControllerLimits(vmax=8.0)
    pid = make_pid_controller("pid", PIDGains(1.0, 2.0), limits)
    cascade = make_pid_controller("cascade", CascadeGains(PIDGains(5.0), PIDGains(0.8)))
    assert isinstance(pid, PIDController) and pid.limits is limits
    assert isinstance(cascade, CascadePIDController) and cascade.limits == ControllerLimits()
    with pytest.raises(InputError, match="expected pid or cascade"):
        make_pid_controller("nmpc", PIDGains(1.0), limits)


def test_limits_for_a_wire():
    from sma_casadi.parameters import preset

    wire = preset("paper").replace(ambient_temperature=31.0)
    assert ControllerLimits.for_parameters(wire) == ControllerLimits(ambient_temperature=31.0)
    assert ControllerLimits.for_parameters(wire, tmax=80.0, sample_time=0.02) == \
        ControllerLimits(ambient_temperature=31.0, tmax=80.0, sample_time=0.02)
    assert ControllerLimits.for_parameters(wire, ambient_temperature=20.0).ambient_temperature \
        == 20.0

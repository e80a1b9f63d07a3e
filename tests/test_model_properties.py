"""Properties of the model over random states and inputs (hypothesis): no NaN/inf,
ξ ∈ [0, 1], temperature finite and rising with voltage, for T ∈ [−40, 400] °C,
ξ ∈ [0, 1] and voltages up to the largest one the inputs are allowed
(:func:`sma_casadi.stepsize.max_voltage`), integrated with the RK4 step that
:func:`sma_casadi.stepsize.substeps_for` chooses."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from sma_casadi import SMAModel, preset  # noqa: E402
from sma_casadi.hysteresis import major_curves  # noqa: E402
from sma_casadi.stepsize import check_voltage, max_voltage, substeps_for  # noqa: E402

MODEL = SMAModel()
SAMPLE_TIME = 0.01
PRESETS = {name: preset(name) for name in ("paper", "flexinol_381um")}
#: SMA_FUZZ_EXAMPLES (as in test_fuzz.py) raises the examples for a longer run.
PROPERTY = settings(max_examples=int(os.environ.get("SMA_FUZZ_EXAMPLES", "60")), deadline=None,
                    derandomize=True)


def step(params, temperature, xi, voltage):
    """One sample with the voltage held, on the step the stability rule allows."""
    n = substeps_for(params, SAMPLE_TIME, MODEL.settings.max_step, voltage, temperature)
    run = MODEL.rk4_steps(n)
    out = run([temperature, xi], np.full((1, n), voltage), params.to_vector(),
              np.full((1, n), SAMPLE_TIME / n))
    return np.asarray(out)[:, -1]


@PROPERTY
@given(name=st.sampled_from(sorted(PRESETS)), temperature=st.floats(-40, 400),
       xi=st.floats(0, 1), fraction=st.floats(0, 1), other=st.floats(0, 1))
def test_one_sample_is_finite_bounded_and_rises_with_voltage(name, temperature, xi, fraction,
                                                             other):
    params = PRESETS[name]
    top = max_voltage(params)
    low, high = sorted((fraction * top, other * top))
    cold, hot = step(params, temperature, xi, low), step(params, temperature, xi, high)
    for state in (cold, hot):
        assert np.all(np.isfinite(state)), state
        assert 0.0 <= state[1] <= 1.0, state
    assert hot[0] >= cold[0] - 1e-9 * max(1.0, abs(cold[0])), (low, high, cold, hot)


@PROPERTY
@given(name=st.sampled_from(sorted(PRESETS)), temperature=st.floats(-40, 400),
       xi=st.floats(0, 1), voltage=st.floats(0, 1e4))
def test_rate_is_finite_everywhere(name, temperature, xi, voltage):
    rate = np.asarray(MODEL.rate([temperature, xi], voltage, PRESETS[name].to_vector()))
    assert np.all(np.isfinite(rate))


def test_voltage_beyond_the_melting_bound_is_refused_in_one_line():
    params = PRESETS["paper"]
    with pytest.raises(ValueError, match="at most") as err:
        check_voltage(params, 1e6, "log.csv column voltage_V")
    assert "\n" not in str(err.value)
    check_voltage(params, 0.99 * max_voltage(params))


@PROPERTY
@given(name=st.sampled_from(sorted(PRESETS)), temperature=st.floats(-40, 400),
       position=st.floats(0, 1), fraction=st.floats(0, 1))
def test_the_chosen_step_is_converged(name, temperature, position, fraction):
    # Halving the chosen step moves the state by little: the step resolves ξ through
    # the transformation band and T through the stiff hot end. The states are those the
    # model can reach: inside the band ξ_C(T) ≤ ξ ≤ ξ_H(T), which is forward-invariant
    # (a state outside it, e.g. ξ = 0 at 0 °C, sits on the clamp's kink, where RK4
    # converges only to first order).
    params = PRESETS[name]
    xi_heat, xi_cool = (float(x) for x in major_curves(
        temperature, params.mu_plus, params.sigma_plus, params.mu_minus, params.sigma_minus))
    xi = xi_cool + position * (xi_heat - xi_cool)
    voltage = fraction * max_voltage(params)
    n = substeps_for(params, SAMPLE_TIME, MODEL.settings.max_step, voltage, temperature)
    theta = params.to_vector()
    coarse, fine = (np.asarray(MODEL.rk4_steps(m)([temperature, xi], np.full((1, m), voltage),
                                                  theta, np.full((1, m), SAMPLE_TIME / m)))[:, -1]
                    for m in (n, 2 * n))
    change = abs(fine[0] - temperature)
    assert abs(coarse[0] - fine[0]) <= 0.05 + 0.01 * change, (voltage, coarse, fine)
    assert abs(coarse[1] - fine[1]) <= 0.01, (coarse, fine)

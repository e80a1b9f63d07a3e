"""Oracle: whole-run optimal control beats (or matches) the cascade and respects the limits."""

import numpy as np

from mpc.oracle import OracleController, OracleSettings, _sine_from_preview, solve_oracle
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller

PARAMS = preset("paper")
LIMITS = ControllerLimits()


def test_oracle_beats_cascade_and_plays_back():
    ts, n, window = 0.01, 150, 50
    reference = Sine(2.0)(np.arange(n) * ts)
    solution = solve_oracle(PARAMS, LIMITS, reference, window,
                            settings=OracleSettings(max_iter=60))
    assert np.all(solution.voltage >= 0) and np.all(solution.voltage <= LIMITS.vmax)
    assert solution.temperature.max() <= LIMITS.tmax + 1.0

    class Short(Sine):
        def default_duration(self):
            return n * ts

    oracle = OracleController(PARAMS, LIMITS, OracleSettings(max_iter=60),
                              reference=Short(2.0), duration=n * ts)
    run = run_closed_loop(oracle, PARAMS, Short(2.0), ClosedLoopSettings(duration=n * ts))
    np.testing.assert_allclose(run.position, solution.position, atol=1e-6)
    cascade = run_closed_loop(default_controller("cascade", PARAMS, LIMITS), PARAMS,
                              Short(2.0), ClosedLoopSettings(duration=n * ts))
    window_error = run.position[-window:] - run.reference[-window:]
    cascade_error = cascade.position[-window:] - cascade.reference[-window:]
    assert np.sqrt(np.mean(window_error**2)) <= np.sqrt(np.mean(cascade_error**2))


def test_sine_recognised_from_preview():
    preview = Sine(0.05)(np.arange(4001) * 0.01)
    sine = _sine_from_preview(preview, 0.01)
    assert abs(sine.freq_hz - 0.05) < 0.002
    assert abs(sine.offset - 4.0) < 1e-3 and abs(sine.amplitude - 3.0) < 1e-3

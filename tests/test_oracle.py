"""Oracle: whole-run optimal control is at least as good as the NMPC and the cascade."""

import numpy as np
import pytest

from mpc.nmpc import NMPCController
from mpc.oracle import OracleController, OracleSettings, sine_from_preview
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller

PARAMS = preset("paper")
LIMITS = ControllerLimits()
TS, N, WINDOW = 0.01, 150, 50


class Short(Sine):
    """2 Hz sine over 1.5 s: the window (the last period) is the last 50 samples."""

    def default_duration(self):
        return N * TS


def _window_rmse(run):
    error = run.position[-WINDOW:] - run.reference[-WINDOW:]
    return float(np.sqrt(np.mean(error**2)))


@pytest.mark.slow
def test_oracle_beats_cascade_and_nmpc_and_plays_back():
    loop = ClosedLoopSettings(duration=N * TS)
    cascade = run_closed_loop(default_controller("cascade", PARAMS, LIMITS), PARAMS,
                              Short(2.0), loop)
    nmpc = run_closed_loop(NMPCController(PARAMS, LIMITS), PARAMS, Short(2.0), loop)
    settings = OracleSettings(max_iter=40)
    for guess, rival in ((None, cascade), (nmpc.voltage, nmpc)):
        oracle = OracleController(PARAMS, LIMITS, settings, reference=Short(2.0),
                                  guess_voltage=guess)
        run = run_closed_loop(oracle, PARAMS, Short(2.0), loop)
        solution = oracle.solution
        assert np.all(run.voltage >= 0) and np.all(run.voltage <= LIMITS.vmax)
        assert run.temperature.max() <= LIMITS.tmax + 1e-6
        # prepare() solved exactly this run; the playback reproduces the prediction
        np.testing.assert_allclose(run.position, solution.position, atol=1e-6)
        assert _window_rmse(run) <= _window_rmse(rival) + 1e-9
        assert solution.guess_rmse_mm == np.float64(solution.guess_rmse_mm)
    # on this short run Ipopt improves on the cascade's run
    assert _window_rmse(run) <= _window_rmse(nmpc)


def test_sine_recognised_from_preview():
    preview = Sine(0.05)(np.arange(4001) * 0.01)
    sine = sine_from_preview(preview, 0.01)
    assert abs(sine.freq_hz - 0.05) < 0.002
    assert abs(sine.offset - 4.0) < 1e-3 and abs(sine.amplitude - 3.0) < 1e-3


def test_lead_time_replays_the_guess_before_the_optimised_part():
    """With ``lead_time`` only the last samples before the window are optimised: the
    input before them is the guess's, the playback is exact and never worse."""
    loop = ClosedLoopSettings(duration=N * TS)
    cascade = run_closed_loop(default_controller("cascade", PARAMS, LIMITS), PARAMS,
                              Short(2.0), loop)
    settings = OracleSettings(max_iter=40, lead_time=0.3, substeps=2)
    oracle = OracleController(PARAMS, LIMITS, settings, reference=Short(2.0),
                              guess_voltage=cascade.voltage)
    run = run_closed_loop(oracle, PARAMS, Short(2.0), loop)
    replayed = N - WINDOW - 30
    np.testing.assert_allclose(run.voltage[:replayed], cascade.voltage[:replayed])
    np.testing.assert_allclose(run.position, oracle.solution.position, atol=1e-6)
    assert _window_rmse(run) <= _window_rmse(cascade) + 1e-9
    assert oracle.solution.improved and _window_rmse(run) < _window_rmse(cascade) - 1e-3


def test_lead_weight_zero_counts_the_window_alone():
    """``lead_weight=0``: the strict bound on the window's metric, careless before it;
    the default also tracks over the optimised lead-in, at a small cost in the window."""
    loop = ClosedLoopSettings(duration=N * TS)
    cascade = run_closed_loop(default_controller("cascade", PARAMS, LIMITS), PARAMS,
                              Short(2.0), loop)
    lead_in = slice(N - WINDOW - 30, N - WINDOW)
    results = {}
    for weight in (0.0, 1.0):
        settings = OracleSettings(max_iter=40, lead_time=0.3, substeps=2, lead_weight=weight)
        oracle = OracleController(PARAMS, LIMITS, settings, reference=Short(2.0),
                                  guess_voltage=cascade.voltage)
        run = run_closed_loop(oracle, PARAMS, Short(2.0), loop)
        error = run.position - run.reference
        results[weight] = (_window_rmse(run), float(np.sqrt(np.mean(error[lead_in] ** 2))))
    assert results[0.0][0] <= results[1.0][0] + 1e-9
    assert results[1.0][1] < 0.9 * results[0.0][1]

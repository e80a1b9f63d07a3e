"""The RTI step on preallocated buffers (mpc.nmpc.rti.RTIStepBuffer) and the
linearisation that reuses the chosen start's simulation."""

from __future__ import annotations

import pickle

import casadi as ca
import numpy as np

from mpc.nmpc import NMPC, NMPCSettings
from mpc.nmpc.rti import linearisation_functions, stage_functions
from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import preset

PARAMS = preset("paper")
LIMITS = ControllerLimits.for_parameters(PARAMS)
FAST = NMPCSettings(horizon=6, compile_stages=False)


def _states(problem, steps=8):
    """A few (state, reference, warm) triples along a chained run of the step."""
    reference = np.linspace(1.0, 6.0, problem.settings.horizon + 1)
    state = np.array([26.0, 1.0])
    warm = problem.initial_warm_start(state)
    triples = []
    for k in range(steps):
        triples.append((state.copy(), reference, warm))
        warm = problem.rti.evaluate(state, reference, warm)[1]
        state = state + np.array([3.0, -0.02 * k])
    return triples


def test_buffer_gives_the_step_functions_outputs_bit_for_bit():
    problem = NMPC(PARAMS, LIMITS, FAST)
    for state, reference, warm in _states(problem):
        voltage, warm_next, solution, residual, length = problem.rti.evaluate(
            state, reference, warm)
        called = problem.step_function(state, reference, warm)
        assert voltage == float(called[0])
        np.testing.assert_array_equal(warm_next, np.asarray(ca.densify(called[1])).ravel())
        np.testing.assert_array_equal(solution, np.asarray(ca.densify(called[2])).ravel())
        assert residual == float(called[3]) and length == float(called[4])


def test_outputs_are_copies_and_the_buffer_survives_pickling():
    problem = NMPC(PARAMS, LIMITS, FAST)
    (state, reference, warm), (state2, _, _) = _states(problem, 2)
    first = problem.rti.evaluate(state, reference, warm)[1]
    kept = first.copy()
    problem.rti.evaluate(state2, reference, first)
    np.testing.assert_array_equal(first, kept)  # not overwritten by the next call
    again = pickle.loads(pickle.dumps(problem.rti.evaluate))
    np.testing.assert_array_equal(again(state, reference, warm)[1], kept)


def test_linearisation_with_the_end_state_given_equals_the_stage():
    # the step linearises with the simulated end state (linearisation_functions); the
    # stages integrate and linearise together: the same one-sided Jacobians
    problem = NMPC(PARAMS, LIMITS, FAST)
    _, stages = stage_functions(problem.formulation)
    given = linearisation_functions(problem.formulation)
    cases = [((40.0, 1.0), 0.8, 3.0), ((70.0, 0.6), 0.2, 2.0), ((65.0, 0.3), 0.0, 5.0),
             ((60.0, 0.5), 0.05, 3.5)]
    for (stage, h), (jacobian, h_given) in zip(stages, given, strict=True):
        assert h == h_given
        for x, u, r_next in cases:
            x_next, a, b = stage(x, u, h, r_next)
            a_given, b_given = jacobian(x, x_next, u, h, r_next)
            np.testing.assert_array_equal(np.asarray(a_given), np.asarray(a))
            np.testing.assert_array_equal(np.asarray(b_given), np.asarray(b))


def test_solve_takes_column_vectors_and_dm_like_the_function():
    problem = NMPC(PARAMS, LIMITS, FAST)
    state, reference, warm = _states(problem, 1)[0]
    flat = problem.rti.evaluate(state, reference, warm)
    column = problem.rti.evaluate(state[:, None], reference[:, None], ca.DM(warm))
    assert flat[0] == column[0]
    np.testing.assert_array_equal(flat[1], column[1])


def test_two_threads_on_one_buffer_get_their_own_results():
    import threading

    problem = NMPC(PARAMS, LIMITS, FAST)
    triples = _states(problem, 4)
    expected = [problem.rti.evaluate(*t)[1] for t in triples]
    results, errors = {}, []

    def work(i):
        try:
            for _ in range(30):
                got = problem.rti.evaluate(*triples[i])[1]
                if not np.array_equal(got, expected[i]):
                    errors.append(i)
            results[i] = True
        except Exception as err:  # noqa: BLE001 - reported below
            errors.append(repr(err))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(results) == 4

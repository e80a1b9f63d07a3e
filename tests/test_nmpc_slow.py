"""NMPC on slow references: the branch-constrained QP step ends the stick-slip (issue 15)."""

import numpy as np
import pytest

from mpc.nmpc import NMPC, NMPCController, NMPCError, NMPCSettings
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

PARAMS = preset("paper")
LIMITS = ControllerLimits()


def _run(mode):
    controller = NMPCController(PARAMS, LIMITS, NMPCSettings(branch_constraints=mode),
                                keep_plans=True)
    run = run_closed_loop(controller, PARAMS, Sine(0.05), ClosedLoopSettings())
    return controller, run


@pytest.mark.slow
def test_slow_sine_tracks_without_stick_slip():
    # 0.05 Hz on ``paper`` (20 s): without the branch step the free Gauss-Newton step
    # is rejected on the falling half, the wire holds, then slips (0.012 mm before
    # issue 15's fix; 0.0012 mm with it; the tuned cascade leaves 0.041 mm).
    controller, run = _run("fallback")
    _, free = _run("off")
    assert run.failures == 0
    assert run.metrics.rmse_mm < 0.005
    assert run.metrics.rmse_mm < 0.5 * free.metrics.rmse_mm
    assert run.metrics.max_temperature_C <= LIMITS.tmax
    # The line search keeps the start far less often on the falling half.
    window = run.time >= run.time[-1] - 1.0 / 0.05 + LIMITS.sample_time
    phase = (run.time * 0.05) % 1.0
    falling = window & (phase > 0.3) & (phase < 0.7)
    kept = np.array([plan.step_length == 0 for plan in controller.plans])
    assert kept[falling].mean() < 0.05


def test_unknown_branch_constraints_are_refused():
    with pytest.raises(NMPCError, match="branch_constraints"):
        NMPC(PARAMS, LIMITS, NMPCSettings(branch_constraints="always"))


@pytest.mark.parametrize("name, offset_free, branch", [
    ("nmpc", False, "off"), ("nmpc_of", True, "off"), ("nmpc_branch", False, "fallback"),
    ("nmpc_of_branch", True, "fallback")])
def test_bench_registry_variants_have_their_settings(name, offset_free, branch):
    from sma_casadi.bench_tasks import CONTROLLERS, make_controller

    assert name in CONTROLLERS
    limits = ControllerLimits()
    controller = make_controller(name, preset("paper"), limits)
    settings = controller.problem.settings
    assert (settings.offset_free, settings.branch_constraints) == (offset_free, branch)
    assert controller.name == name


def test_codegen_refuses_the_branch_constrained_step():
    from mpc.codegen import CodegenError
    from mpc.codegen.nmpc_spec import nmpc_spec

    nmpc = NMPC(preset("paper"), ControllerLimits(),
                NMPCSettings(branch_constraints="fallback", compile_stages=False))
    with pytest.raises(CodegenError, match="branch"):
        nmpc_spec(nmpc)


def test_the_step_reports_the_residual_and_multipliers_of_the_applied_qp():
    # With branch_constraints on, a sample whose branch step was applied reports the
    # branch QP's residual and multipliers (it reported the free QP's); elsewhere the
    # step is the free one's, bit for bit (the free problem: the same QP, no branch step).
    from mpc.codegen import record_nmpc_run
    from mpc.nmpc.rti import QP_RESIDUAL_TOLERANCE

    controller = NMPCController(PARAMS, LIMITS, NMPCSettings(branch_constraints="fallback"))
    free = NMPC(PARAMS, LIMITS, NMPCSettings())
    # 0.05 Hz on ``paper``: the branch step is applied at 24 of the first 500 samples
    replay = record_nmpc_run(controller, PARAMS, Sine(0.05), 5.0)
    problem = controller.problem
    n_w, n_duals = problem.n_w, problem.n_w + problem.n_g
    controller.reset(replay.samples[0])
    applied = 0
    for sample, preview in zip(replay.samples, replay.previews, strict=True):
        warm = controller.warm.copy()
        state = problem.model_state(sample["temperature_C"], sample["position_mm"])
        node = problem.node_reference(preview)
        _, _, solution, residual, length = problem.rti.evaluate(state, node, warm)
        _, _, free_solution, free_residual, free_length = free.rti.evaluate(state, node, warm)
        if free_length > 0 or length == 0:  # the free step (or the start) was applied
            assert residual == free_residual
            assert np.array_equal(solution, free_solution)
        else:  # the branch step: a solved QP, not the free one's (its residual or its
            # multipliers, equal where the branch rows are inactive, may agree)
            applied += 1
            assert residual <= QP_RESIDUAL_TOLERANCE
            duals = slice(n_w, n_w + n_duals)
            assert (residual != free_residual
                    or not np.array_equal(solution[duals], free_solution[duals]))
        controller.step(0.0, sample, preview)
    assert applied > 10

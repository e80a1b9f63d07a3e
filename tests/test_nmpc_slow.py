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

"""C code generation of the NMPC: the real-time-iteration step (daqp) compiled, vs Python."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest

from mpc.codegen import (
    CodegenSettings,
    build_harness,
    find_c_compiler,
    generate_c_code,
    library_flags,
    nmpc_spec,
    record_nmpc_run,
    run_harness,
)
from sma_casadi.cli import main
from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

nmpc = pytest.importorskip("mpc.nmpc", reason="mpc.nmpc not available")
rti = pytest.importorskip("mpc.rti", reason="mpc.rti not available")

needs_compiler = pytest.mark.skipif(
    find_c_compiler() is None,
    reason="no C compiler (cc, gcc or clang) found: compiled NMPC tests skipped")

PARAMS = preset("paper")
LIMITS = ControllerLimits()
# A short horizon keeps the generated step small enough to compile in a few seconds.
SETTINGS = nmpc.NMPCSettings(horizon=5, interval=0.05, compile_stages=False)
STEPS = 150


@pytest.fixture(scope="module")
def controller():
    return nmpc.NMPCController(PARAMS, LIMITS, SETTINGS)


@pytest.fixture(scope="module")
def run(controller):
    """The Python controller from the cold start, replayed below through the C one."""
    replay = record_nmpc_run(controller, PARAMS, Sine(0.5), STEPS * LIMITS.sample_time)
    return replay.measurements, replay.nodes, replay.voltages


@pytest.fixture(scope="module")
def code(controller, tmp_path_factory):
    return generate_c_code(nmpc_spec(controller.problem), tmp_path_factory.mktemp("nmpc"))


def test_spec_bakes_in_horizon_limits_and_node_layout(controller, code):
    problem = controller.problem
    spec = nmpc_spec(problem)
    assert spec.preview == SETTINGS.horizon + 1 and spec.n_memory == problem.n_warm
    # the C start-up rule is NMPC.initial_warm_start of NMPC.model_state
    for measurement in ([0.0, 26.0], [3.3, 71.0], [9.0, 95.0]):
        expected = problem.initial_warm_start(problem.model_state(measurement[1],
                                                                  measurement[0]))
        np.testing.assert_array_equal(np.asarray(spec.init(measurement)).ravel(), expected)
    header = code.files["header"].read_text()
    assert re.search(r"double sma_nmpc_step\(sma_nmpc_memory \*memory, const double "
                     r"measurement\[SMA_NMPC_N_MEASUREMENT\],\s+const double "
                     r"reference\[SMA_NMPC_PREVIEW\]\);", header)
    defines = dict(re.findall(r"#define SMA_NMPC_(\w+) (\S+)", header))
    assert int(defines["HORIZON_NODES"]) == SETTINGS.horizon + 1
    assert int(defines["PREVIEW_SAMPLES"]) == problem.preview_length
    assert float(defines["TMAX_C"]) == LIMITS.tmax and float(defines["VMAX_V"]) == LIMITS.vmax
    arrays = dict(re.findall(r"#define SMA_NMPC_(\w+) \{([^}]*)\}", header))
    np.testing.assert_allclose([float(v) for v in arrays["NODE_TIMES_S"].split(",")],
                               problem.node_times)
    np.testing.assert_array_equal([int(v) for v in arrays["NODE_SAMPLES"].split(",")],
                                  problem.node_samples)
    assert "daqp" in header  # the header says what it links and that daqp allocates


def test_generated_source_calls_daqp_without_allocating_itself(code):
    source = code.files["casadi_source"].read_text()
    assert code.libraries == ("daqp",)
    assert "#include <daqp/api.h>" in source and "daqp_solve(" in source
    assert "sqpmethod" not in source and "qrqp" not in source  # not the old variant
    assert not re.search(r"\b(malloc|calloc|realloc)\s*\(", source)
    # daqp's setup into static arrays instead of its mallocs, and nothing freed
    assert "flag = setup_daqp(" not in source and "free_daqp_workspace(" not in source
    assert source.count("sma_nmpc_casadi_daqp_setup_static(&d->daqp") == 1
    # a daqp failure does not abort the step (Python's error_on_fail=False)
    assert source.count("rti_qp failures are not fatal") == 1
    rule = code.files["makefile_rule"].read_text()
    assert "-I$(CASADI_DIR)/include" in rule and "$(CASADI_DIR)/libdaqpstat.a" in rule
    assert "CASADI_DIR ?= " in code.files["makefile"].read_text()


def test_single_precision_is_refused_with_daqp(controller, tmp_path):
    # daqp from the casadi wheel is double: float buffers would be reinterpreted
    with pytest.raises(InputError, match="DAQP_SINGLE_PRECISION"):
        generate_c_code(nmpc_spec(controller.problem), tmp_path / "f",
                        CodegenSettings(real_type="float"))
    assert not (tmp_path / "f").exists()


def test_fallback_is_the_python_controllers(controller, monkeypatch):
    """With every QP rejected, the C step's fallback must replay NMPCController's."""
    problem = controller.problem
    step_accepting = nmpc_spec(problem).step
    fresh = nmpc.NMPCController(PARAMS, LIMITS, SETTINGS, keep_plans=True)
    preview = np.full(problem.preview_length, 6.0)
    nodes = problem.node_reference(preview)

    def sample(k):
        return {"position_mm": 1.0 + 0.1 * k, "temperature_C": 40.0 + k}

    def measurement(k):
        return [sample(k)["position_mm"], sample(k)["temperature_C"]]

    # one accepted step plans power, so that the fallbacks below apply a voltage
    fresh.reset(sample(0))
    fresh.step(0.0, sample(0), preview)
    assert fresh.plans[-1].success
    memory = np.asarray(fresh.plans[-1].warm_next, dtype=float).ravel()
    tolerance = rti.QP_RESIDUAL_TOLERANCE
    monkeypatch.setattr(rti, "QP_RESIDUAL_TOLERANCE", -1.0)
    step_rejecting = nmpc_spec(problem).step
    for k in range(1, 6):
        expected = fresh.step(0.0, sample(k), preview)
        # NMPCController's fallback memory: the shifted plan, u_previous the applied input
        shifted = problem.shift(memory)
        shifted[-1] = (expected / LIMITS.vmax) ** 2
        voltage, memory = step_rejecting(memory, measurement(k), nodes)
        memory = np.asarray(memory).ravel()
        assert float(voltage) == pytest.approx(expected, abs=1e-12)
        assert k > 1 or expected > 0.1
        np.testing.assert_allclose(memory, shifted, rtol=0, atol=1e-12)
    assert fresh.failures == 5
    # the memory the fallbacks left is Python's: the next accepted step agrees in full
    monkeypatch.setattr(rti, "QP_RESIDUAL_TOLERANCE", tolerance)
    expected = fresh.step(0.0, sample(6), preview)
    assert fresh.plans[-1].success
    voltage, memory = step_accepting(memory, measurement(6), nodes)
    assert float(voltage) == pytest.approx(expected, abs=1e-12)
    np.testing.assert_allclose(np.asarray(memory).ravel(), fresh.plans[-1].warm_next,
                               rtol=0, atol=1e-12)


@needs_compiler
def test_compiled_nmpc_matches_the_python_controller(run, code):
    measurements, nodes, voltages = run
    # a non-trivial run from the cold start: both bounds reached and values in between
    assert voltages.min() == 0.0 and voltages.max() == LIMITS.vmax
    assert np.any((voltages > 0.1) & (voltages < LIMITS.vmax - 0.1))
    compiled = run_harness(build_harness(code, flags=("-O1", "-std=c99")), measurements, nodes)
    np.testing.assert_allclose(compiled.voltage, voltages, rtol=0, atol=1e-6)


def _allocations_per_step(code, tmp_path, steps=20):
    """(mallocs, frees, status) over ``steps`` NMPC steps after init, counted in C."""
    counter = tmp_path / "count.c"
    counter.write_text("""#include <stdio.h>
#include <stdlib.h>
#include "sma_nmpc.h"
void *__real_malloc(size_t); void __real_free(void *);
static long allocated, freed, counting;
void *__wrap_malloc(size_t n) { allocated += counting; return __real_malloc(n); }
void __wrap_free(void *p) { freed += counting && p; __real_free(p); }
int main(void) {
    sma_nmpc_memory memory;
    double y[2] = {0.0, 25.0}, r[SMA_NMPC_PREVIEW];
    int i;
    for (i = 0; i < SMA_NMPC_PREVIEW; ++i) r[i] = 5.0;
    sma_nmpc_init(&memory, y);
    counting = 1;
    for (i = 0; i < STEPS; ++i) { sma_nmpc_step(&memory, y, r); y[1] += 2.0; }
    counting = 0;
    printf("%ld %ld %d\\n", allocated, freed, memory.status);
    return 0;
}
""".replace("STEPS", str(steps)))
    includes, links = library_flags(code.libraries)
    executable = tmp_path / "count"
    built = subprocess.run([find_c_compiler(), "-O0", *includes, f"-I{code.directory}",
                            "-o", str(executable), str(counter),
                            *map(str, code.controller_sources), *links, "-lm",
                            "-Wl,--wrap=malloc,--wrap=free"], capture_output=True, text=True)
    if built.returncode != 0:
        pytest.skip(f"the linker has no --wrap: {built.stderr.strip()[:200]}")
    return tuple(map(int, subprocess.run(
        [str(executable)], capture_output=True, text=True, check=True).stdout.split()))


@needs_compiler
def test_nmpc_step_allocates_nothing(code, tmp_path):
    """daqp's workspace is static (mpc.codegen.patch.static_daqp_workspace): no malloc."""
    allocated, freed, status = _allocations_per_step(code, tmp_path)
    assert status == 0
    assert allocated == 0 and freed == 0


@needs_compiler
def test_unpatched_daqp_allocates_in_every_step(controller, tmp_path):
    """Without the patch (CasADi's own call) daqp mallocs and frees in every step:
    what the counter above would see."""
    code = generate_c_code(nmpc_spec(controller.problem), tmp_path / "unpatched",
                           CodegenSettings(static_qp_workspace=False))
    source = code.files["casadi_source"].read_text()
    assert "flag = setup_daqp(" in source and "daqp_setup_static" not in source
    allocated, freed, status = _allocations_per_step(code, tmp_path)
    assert status == 0
    assert allocated > 0 and allocated % 20 == 0  # the same allocations every step
    assert freed == allocated


def test_cli_writes_nmpc_sources(tmp_path, capsys):
    out = tmp_path / "nmpc"
    assert main(["codegen", "--controller", "nmpc", "--out", str(out), "--horizon", "3",
                 "--no-harness"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"sma_nmpc.h", "sma_nmpc.c", "sma_nmpc_casadi.c", "sma_nmpc_casadi.h"}
    assert "#define SMA_NMPC_HORIZON_NODES 4" in (out / "sma_nmpc.h").read_text()
    assert "daqp_setup_static(" in (out / "sma_nmpc_casadi.c").read_text()
    sqp = tmp_path / "sqp"
    assert main(["codegen", "--controller", "nmpc", "--solver", "sqp", "--out", str(sqp),
                 "--horizon", "2", "--max-iter", "2", "--no-harness"]) == 0
    assert "casadi_qrqp" in (sqp / "sma_nmpc_casadi.c").read_text()
    capsys.readouterr()
    for argv, message in (
            (["--controller", "nmpc", "--out", str(tmp_path / "x"), "--interval", "0.015"],
             "not a multiple"),
            (["--controller", "nmpc", "--out", str(tmp_path / "x"), "--max-iter", "2"],
             "--solver sqp"),
            (["--controller", "pid", "--out", str(tmp_path / "y"), "--horizon", "3"],
             "only for nmpc"),
            (["--controller", "pid", "--out", str(tmp_path / "y"), "--solver", "rti"],
             "only for nmpc")):
        assert main(["codegen", *argv]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()

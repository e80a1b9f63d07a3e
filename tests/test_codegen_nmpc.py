"""C code generation of the NMPC: the CasADi sqpmethod + qrqp solver compiled, vs Python."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mpc.codegen import build_harness, find_c_compiler, generate_c_code, nmpc_spec, run_harness
from sma_casadi.cli import main
from sma_casadi.controllers import ControllerLimits
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

nmpc = pytest.importorskip("mpc.nmpc", reason="mpc.nmpc not available")

PARAMS = preset("paper")
LIMITS = ControllerLimits()
# A short horizon keeps the generated solver small enough to compile in a few seconds.
SETTINGS = nmpc.NMPCSettings(horizon=3, interval=0.05)


@pytest.fixture(scope="module")
def problem():
    return nmpc.NMPC(PARAMS, LIMITS, SETTINGS)


def _python_closed_loop(problem, samples=250):
    """Closed loop of the plant with the CasADi nmpc_step Function called from Python."""
    step = problem.codegen_function()
    model = SMAModel()
    plant = model.discrete_step(LIMITS.sample_time, None)
    theta = PARAMS.to_vector()
    reference = Sine(0.5)
    x = np.asarray(model.initial_state(PARAMS), dtype=float)
    outputs = model.outputs
    measurements, references, voltages = [], [], []
    warm = None
    node_times = getattr(problem, "node_times", problem.interval * np.arange(step.size1_in(1)))
    for k in range(samples):
        y = np.asarray(outputs(x, 0.0, theta)).ravel()
        measurement = np.array([y[4], y[0]])  # position_mm, temperature_C
        state = problem.model_state(measurement[1], measurement[0])
        if warm is None:
            warm = problem.initial_warm_start(state)
        nodes = reference(k * LIMITS.sample_time + node_times)
        voltage, warm = step(state, nodes, warm)
        warm = np.asarray(warm).ravel()
        measurements.append(measurement)
        references.append(nodes)
        voltages.append(float(voltage))
        x = np.asarray(plant(x, float(voltage), theta)).ravel()
    return np.array(measurements), np.array(references), np.array(voltages)


def test_spec_bakes_in_horizon_and_limits(problem, tmp_path):
    spec = nmpc_spec(problem)
    assert spec.preview == SETTINGS.horizon + 1 and spec.n_memory == problem.n_warm
    # the C start-up rule is NMPC.initial_warm_start of NMPC.model_state
    for measurement in ([0.0, 26.0], [3.3, 71.0], [9.0, 95.0]):
        expected = problem.initial_warm_start(problem.model_state(measurement[1],
                                                                  measurement[0]))
        np.testing.assert_array_equal(np.asarray(spec.init(measurement)).ravel(), expected)
    code = generate_c_code(spec, tmp_path)
    header = code.files["header"].read_text()
    assert re.search(r"double sma_nmpc_step\(sma_nmpc_memory \*memory, const double "
                     r"measurement\[SMA_NMPC_N_MEASUREMENT\],\s+const double "
                     r"reference\[SMA_NMPC_PREVIEW\]\);", header)
    defines = dict(re.findall(r"#define SMA_NMPC_(\w+) (\S+)", header))
    assert int(defines["HORIZON_NODES"]) == SETTINGS.horizon + 1
    assert float(defines["TMAX_C"]) == LIMITS.tmax and float(defines["VMAX_V"]) == LIMITS.vmax
    node_times = re.search(r"#define SMA_NMPC_NODE_TIMES_S \{([^}]*)\}", header).group(1)
    assert len(node_times.split(",")) == SETTINGS.horizon + 1
    source = code.files["casadi_source"].read_text()
    assert "casadi_qrqp" in source and "casadi_sqpmethod" in source  # the solver is in the C
    assert not re.search(r"\b(malloc|calloc|realloc)\s*\(", source)


@pytest.mark.skipif(find_c_compiler() is None,
                    reason="no C compiler (cc, gcc or clang) found: compiled NMPC test skipped")
def test_compiled_nmpc_matches_the_casadi_function(problem, tmp_path):
    measurements, references, voltages = _python_closed_loop(problem)
    # a non-trivial run: both bounds reached and values in between
    assert voltages.min() == 0.0 and voltages.max() == LIMITS.vmax
    assert np.any((voltages > 0.1) & (voltages < LIMITS.vmax - 0.1))
    code = generate_c_code(nmpc_spec(problem), tmp_path)
    # -O0: the solver source is large and its optimised build is slow; the result is
    # the same arithmetic (checked to 1e-6 here, as the issue asks).
    compiled = run_harness(build_harness(code, flags=("-O0",)), measurements, references)
    np.testing.assert_allclose(compiled.voltage, voltages, rtol=0, atol=1e-6)


def test_cli_writes_nmpc_sources(tmp_path, capsys):
    out = tmp_path / "nmpc"
    assert main(["codegen", "--controller", "nmpc", "--out", str(out), "--horizon", "3",
                 "--max-iter", "2", "--no-harness"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"sma_nmpc.h", "sma_nmpc.c", "sma_nmpc_casadi.c", "sma_nmpc_casadi.h"}
    header = (out / "sma_nmpc.h").read_text()
    assert "#define SMA_NMPC_HORIZON_NODES 4" in header
    assert main(["codegen", "--controller", "nmpc", "--out", str(tmp_path / "x"),
                 "--interval", "0.015"]) == 2
    assert "not a multiple" in capsys.readouterr().err
    assert main(["codegen", "--controller", "pid", "--out", str(tmp_path / "y"),
                 "--horizon", "3"]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()

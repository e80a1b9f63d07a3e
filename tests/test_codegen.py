"""C code generation of PID and cascade: generated files, CLI, and compiled C vs Python."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from mpc.codegen import (
    CControllerSpec,
    CodegenError,
    CodegenSettings,
    GeneratedCode,
    build_harness,
    controller_spec,
    find_c_compiler,
    generate_c_code,
    generate_controller_code,
    run_harness,
)
from sma_casadi.cli import main
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import (
    CascadeGains,
    CascadePIDController,
    ControllerLimits,
    PIDController,
    PIDGains,
)
from sma_casadi.parameters import preset
from sma_casadi.tuning_rules import default_gains

needs_compiler = pytest.mark.skipif(
    find_c_compiler() is None,
    reason="no C compiler (cc, gcc or clang) found: compiled-code tests skipped")

PARAMS = preset("paper")
LIMITS = ControllerLimits(vmax=10.0, tmax=80.0)
PID_GAINS = PIDGains(kp=1.5, ki=9.0, kd=0.05)
CASCADE_GAINS = CascadeGains(outer=PIDGains(kp=10.0, ki=40.0, kd=0.2),
                             inner=PIDGains(kp=1.0, ki=10.0, kd=0.02))


class _Staircase:
    """Up and down steps, then a sine: drives both saturations and the anti-windup."""

    period = 4.0

    def default_duration(self):
        return 12.0

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        steps = np.select([t < 0.5, t < 3.0, t < 6.0], [1.0, 7.5, 0.5], 4.0)
        return np.where(t < 8.0, steps, 4.0 + 3.0 * np.sin(2 * np.pi * 0.5 * (t - 8.0)))


def _closed_loop(controller):
    run = run_closed_loop(controller, PARAMS, _Staircase(), ClosedLoopSettings())
    return run, np.column_stack([run.position, run.temperature])


def _python_steps(controller, measurements, references):
    controller.reset(measurements[0])
    return np.array([controller.step(0.0, m, [r]) for m, r in zip(measurements, references,
                                                                  strict=True)])


def test_generated_files_declare_the_documented_api(tmp_path):
    code = generate_c_code(controller_spec(PIDController(PID_GAINS, LIMITS)), tmp_path)
    assert isinstance(code, GeneratedCode) and code.prefix == "sma_pid"
    header = code.files["header"].read_text()
    assert re.search(r"void sma_pid_init\(sma_pid_memory \*memory, const double measurement\[",
                     header)
    assert re.search(r"double sma_pid_step\(sma_pid_memory \*memory, const double measurement\["
                     r"SMA_PID_N_MEASUREMENT\],\s+double reference\);", header)
    assert "#define SMA_PID_N_MEMORY 3" in header
    # baked-in values read back from the header are the ones given
    defines = dict(re.findall(r"#define SMA_PID_(\w+) (\S+)", header))
    assert float(defines["KP"]) == PID_GAINS.kp and float(defines["KD"]) == PID_GAINS.kd
    assert float(defines["VMAX_V"]) == LIMITS.vmax
    assert float(defines["SAMPLE_TIME_S"]) == LIMITS.sample_time
    # embedded constraints: no allocation, nothing but libm in the controller sources
    for path in code.controller_sources:
        text = path.read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), path.name
        system = set(re.findall(r"#include <([^>]+)>", text))
        assert system <= {"math.h"}, (path.name, system)
    assert code.source_bytes > 0
    assert "sma_pid_harness:" in code.files["makefile_rule"].read_text()


def test_settings_are_checked(tmp_path):
    spec = controller_spec(PIDController(PID_GAINS, LIMITS))
    from sma_casadi.errors import InputError

    with pytest.raises(InputError, match="C identifier"):
        generate_c_code(spec, tmp_path / "a", CodegenSettings(prefix="my-pid"))
    with pytest.raises(InputError, match="real type"):
        generate_c_code(spec, tmp_path / "b", CodegenSettings(real_type="long double"))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(CodegenError, match="smoothing"):
        controller_spec(PIDController(PID_GAINS, ControllerLimits(smoothing=0.1)))
    no_harness = generate_c_code(spec, tmp_path / "c", CodegenSettings(harness=False))
    with pytest.raises(CodegenError, match="without the harness"):
        build_harness(no_harness)


def test_one_compiler_policy_for_the_jit_and_the_generated_code(monkeypatch):
    from sma_casadi import compile as jit

    assert find_c_compiler is jit.find_c_compiler
    options = jit.jit_options()
    compiler = find_c_compiler()
    assert (options is None) == (compiler is None)
    if compiler is not None:
        assert options["jit_options"]["compiler"] == compiler
    monkeypatch.setenv("CC", "no-such-compiler-sma")
    monkeypatch.setenv("PATH", "")
    assert find_c_compiler() is None and jit.jit_options() is None


@needs_compiler
@pytest.mark.parametrize("kind", ["pid", "cascade"])
def test_compiled_controller_matches_python_in_closed_loop(tmp_path, kind):
    if kind == "pid":
        controller = PIDController(PID_GAINS, LIMITS)
    else:
        controller = CascadePIDController(CASCADE_GAINS, LIMITS)
    run, measurements = _closed_loop(controller)
    # the trajectory exercises both voltage saturations (and so the anti-windup)
    assert np.any(run.voltage == 0.0) and np.any(run.voltage == LIMITS.vmax)
    if kind == "cascade":
        # ... and both limits of the temperature reference
        assert np.nanmax(run.inner_reference) == LIMITS.tmax
        assert np.nanmin(run.inner_reference) == LIMITS.ambient_temperature
    code = generate_c_code(controller_spec(controller), tmp_path)
    compiled = run_harness(build_harness(code), measurements, run.reference)
    assert compiled.voltage.shape == run.voltage.shape
    np.testing.assert_allclose(compiled.voltage, run.voltage, rtol=0, atol=1e-9)
    python = _python_steps(controller, measurements, run.reference)
    np.testing.assert_allclose(compiled.voltage, python, rtol=0, atol=1e-9)


@needs_compiler
def test_single_precision_build_stays_close(tmp_path):
    controller = CascadePIDController(CASCADE_GAINS, LIMITS)
    run, measurements = _closed_loop(controller)
    code = generate_c_code(controller_spec(controller), tmp_path,
                           CodegenSettings(real_type="float", prefix="cascade_f32"))
    assert "#define casadi_real float" in code.files["casadi_source"].read_text()
    compiled = run_harness(build_harness(code), measurements, run.reference, repeats=3)
    error = np.max(np.abs(compiled.voltage - run.voltage))
    assert 0 < error < 1e-3 * LIMITS.vmax  # rounded differently, but the same controller
    assert compiled.time_per_step_s > 0 and compiled.steps_timed == 3 * run.voltage.size
    figure = compiled.plot(run.time, {"Python": run.voltage}, path=tmp_path / "voltage.png")
    assert len(figure.axes) == 2 and (tmp_path / "voltage.png").stat().st_size > 0


@needs_compiler
def test_cli_default_gains_two_controllers_one_directory_make(tmp_path):
    out = tmp_path / "c"
    for kind in ("pid", "cascade"):
        assert main(["codegen", "--controller", kind, "--out", str(out), "--tmax", "85"]) == 0
    assert {"sma_pid.mk", "sma_cascade.mk", "Makefile"} <= {p.name for p in out.iterdir()}
    make = shutil.which("make")
    if make:
        done = subprocess.run([make, "-C", str(out)], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
    else:  # the same rule the Makefile holds
        for kind in ("pid", "cascade"):
            build_harness(_code_in(out, kind))
    limits = ControllerLimits(tmax=85.0, ambient_temperature=PARAMS.ambient_temperature)
    controller = CascadePIDController(default_gains("cascade", PARAMS, limits), limits)
    run, measurements = _closed_loop(controller)
    compiled = run_harness(out / "sma_cascade_harness", measurements, run.reference)
    np.testing.assert_allclose(compiled.voltage, run.voltage, rtol=0, atol=1e-9)


def _code_in(directory, kind):
    spec = controller_spec(PIDController(PID_GAINS) if kind == "pid"
                           else CascadePIDController(CASCADE_GAINS))
    files = {"harness": directory / f"sma_{kind}_harness.c",
             "source": directory / f"sma_{kind}.c",
             "casadi_source": directory / f"sma_{kind}_casadi.c"}
    return GeneratedCode(kind, f"sma_{kind}", directory, files, spec.n_memory,
                         spec.n_measurement, spec.preview, {})


@needs_compiler
def test_cli_gains_file_is_baked_in_and_built(tmp_path, capsys):
    gains = tmp_path / "GAINS.json"
    gains.write_text(json.dumps({"controller": "pid", "gains": PID_GAINS.to_dict()}))
    out = tmp_path / "pid"
    assert main(["codegen", "--controller", "pid", "--out", str(out), "--gains", str(gains),
                 "--vmax", "10", "--build", "--prefix", "lab_pid"]) == 0
    assert "built" in capsys.readouterr().out
    controller = PIDController(PID_GAINS, LIMITS)
    run, measurements = _closed_loop(controller)
    compiled = run_harness(out / "lab_pid_harness", measurements, run.reference)
    np.testing.assert_allclose(compiled.voltage, run.voltage, rtol=0, atol=1e-9)


def test_cli_rejects_bad_input_without_writing(tmp_path, capsys):
    gains = tmp_path / "GAINS.json"
    gains.write_text(json.dumps({"controller": "pid", "gains": {"kp": 1.0}}))
    out = tmp_path / "never"
    cases = [["--controller", "cascade", "--gains", str(gains)],
             ["--controller", "pid", "--prefix", "2pid", "--gains", str(gains)],
             ["--controller", "pid", "--vmax", "-1"],
             ["--controller", "pid", "--tmax", "20"],
             ["--controller", "fuzzy"]]
    for extra in cases:
        assert main(["codegen", "--out", str(out), *extra]) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_generate_controller_code_needs_gains_or_model(tmp_path):
    from sma_casadi.errors import InputError

    with pytest.raises(InputError, match="model parameters"):
        generate_controller_code("pid", tmp_path)
    code = generate_controller_code("pid", tmp_path, gains=PID_GAINS)
    assert code.constants["KI"] == PID_GAINS.ki


@needs_compiler
def test_functions_missing_from_libm_are_supplied_as_casadi_computes_them(tmp_path):
    memory, measurement, reference = ca.SX.sym("m"), ca.SX.sym("y", 2), ca.SX.sym("r")
    step = ca.Function("step", [memory, measurement, reference],
                       [ca.erfinv(reference) + 0 * measurement[0], memory + 1])
    init = ca.Function("init", [measurement], [ca.DM(0)])
    spec = CControllerSpec("erfinv_probe", step, init, "erfinv probe", "y", "m", "r")
    code = generate_c_code(spec, tmp_path, CodegenSettings(prefix="probe"))
    assert "libm_extra" in code.files
    references = np.concatenate([np.linspace(-0.999, 0.999, 301), [-0.7, 0.7, 0.0]])
    compiled = run_harness(build_harness(code), np.zeros((references.size, 2)), references)
    expected = np.asarray(ca.erfinv(ca.DM(references))).ravel()
    np.testing.assert_allclose(compiled.voltage, expected, rtol=1e-14, atol=1e-15)


@needs_compiler
def test_jit_code_calling_erfinv_links_and_matches_casadi():
    # The JIT includes the same erfinv C as the generated code (sma_casadi/csrc/erfinv.c):
    # without it the process dies with "undefined symbol: erfinv".
    from sma_casadi.compile import compiled, libm_gap_source

    x = ca.SX.sym("x")
    interpreted = ca.Function("erfinv_jit_probe", [x], [ca.erfinv(x)])
    fast = compiled(interpreted)
    assert fast is not interpreted
    points = np.concatenate([np.linspace(-0.999999, 0.999999, 2001), [-1, 1, 0, -0.7, 0.7, 2]])
    expected = np.array([float(interpreted(p)) for p in points])
    got = np.array([float(fast(p)) for p in points])
    np.testing.assert_array_equal(got, expected)
    assert "sma_casadi_erfinv" in libm_gap_source("erfinv")


@needs_compiler
@pytest.mark.skipif(shutil.which("awk") is None, reason="no awk")
def test_documented_awk_line_feeds_a_bench_trajectory_to_the_harness(tmp_path, capsys):
    from pathlib import Path

    doc = (Path(__file__).parents[1] / "docs" / "codegen.md").read_text()
    awk = next(line for line in doc.splitlines() if line.startswith("awk -F,"))
    assert main(["bench", "--controllers", "cascade", "--freqs", "0.2", "--duration", "2",
                 "--out", tmp_path / "b.json", "--trajectories", tmp_path / "traj",
                 "--jobs", "1", "--quiet"]) == 0
    assert main(["codegen", "--controller", "cascade", "--out", tmp_path / "fw",
                 "--build"]) == 0
    capsys.readouterr()
    subprocess.run(awk, shell=True, check=True, cwd=tmp_path)
    replay = subprocess.run([str(tmp_path / "fw" / "sma_cascade_harness"), "traj.txt"],
                            cwd=tmp_path, check=True, capture_output=True, text=True)
    table = np.genfromtxt(tmp_path / "traj" / "cascade_0.2.csv", delimiter=",", names=True,
                          comments="#")
    voltage = np.array(replay.stdout.split(), dtype=float)
    assert voltage.size == table.size == 200
    assert np.max(np.abs(voltage - table["voltage_V"])) < 1e-9

"""The JIT's disk cache: compiled once per machine, loaded afterwards, never from others."""

import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")

ROOT = Path(__file__).resolve().parents[1]

# builds two functions, prints their values and the directory the libraries went to
SCRIPT = textwrap.dedent("""
    import casadi as ca
    from sma_casadi.compile import compiled_many, jit_directory
    x = ca.SX.sym("x", 2)
    f = ca.Function("cache_f", [x], [ca.sin(x[0]) * ca.erfinv(x[1] / 2)])
    g = ca.Function("cache_g", [x], [ca.exp(x[0]) + x[1] ** 3])
    cf, cg = compiled_many([f, g])
    print(float(cf([0.3, 0.4])), float(f([0.3, 0.4])), float(cg([0.5, -1])), float(g([0.5, -1])))
    print(jit_directory())
""")


def _wrapper(tmp_path: Path) -> Path:
    """A C compiler that logs each build (``-shared`` in its arguments), then runs gcc."""
    real = shutil.which("cc") or shutil.which("gcc")
    log = tmp_path / "cc.log"
    cc = tmp_path / "logging-cc"
    cc.write_text(f'#!/bin/sh\ncase "$*" in *-shared*) echo build >> "{log}";; esac\n'
                  f'exec "{real}" "$@"\n')
    cc.chmod(0o755)
    return cc


def _run(tmp_path: Path, **env) -> list[str]:
    environment = {**os.environ, "TMPDIR": str(tmp_path), "CC": str(_wrapper(tmp_path)),
                   "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
                   **env}
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          env=environment, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout.split("\n")


def _builds(tmp_path: Path) -> int:
    log = tmp_path / "cc.log"
    return len(log.read_text().split()) if log.exists() else 0


def test_a_second_process_loads_the_libraries_without_compiling(tmp_path):
    first = _run(tmp_path)
    values = [float(v) for v in first[0].split()]
    assert values[0] == values[1] and values[2] == values[3]   # compiled == interpreted
    assert _builds(tmp_path) == 2                               # one build per function
    second = _run(tmp_path)
    assert second[0] == first[0]
    assert _builds(tmp_path) == 2                               # loaded from the cache
    directory = Path(first[1])
    assert sorted(p.suffix for p in directory.iterdir() if p.name.startswith("sma_cache_")) \
        == [".so", ".so"]                                      # no scratch sources left


def test_the_cache_can_be_turned_off(tmp_path):
    _run(tmp_path)
    _run(tmp_path, SMA_CASADI_JIT_CACHE="off")
    assert _builds(tmp_path) == 4


def test_a_directory_others_can_write_to_is_not_used(tmp_path):
    shared = tmp_path / f"sma_casadi_jit_{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)
    used = Path(_run(tmp_path)[1])
    assert used != shared and not list(shared.iterdir())
    assert stat.S_IMODE(used.stat().st_mode) == 0o700


def test_a_compiler_error_is_one_line_and_leaves_no_scratch_files(tmp_path, monkeypatch):
    from sma_casadi import compile as jit

    monkeypatch.setattr(jit, "_JIT_DIR", str(tmp_path))
    with pytest.raises(jit.CompileError, match="C compilation failed: .*error"):
        jit.build_libraries([("broken", "int f( {")], ["-O0"])
    assert not list(tmp_path.iterdir())


def test_the_compiled_closed_loop_gives_the_interpreted_run_bit_for_bit():
    # ClosedLoopSettings(jit=True) goes through the disk cache (an external Function),
    # not CasADi's own JIT; the run must not move.
    import numpy as np

    from sma_casadi.bench_tasks import make_controller
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
    from sma_casadi.controllers import ControllerLimits
    from sma_casadi.parameters import preset
    from sma_casadi.reference import Sine

    params = preset("paper")
    limits = ControllerLimits.for_parameters(params)
    runs = [run_closed_loop(make_controller("cascade", params, limits), params, Sine(0.5),
                            ClosedLoopSettings(jit=jit)) for jit in (False, True)]
    for signal in ("position", "temperature", "voltage"):
        assert np.array_equal(getattr(runs[0], signal), getattr(runs[1], signal))

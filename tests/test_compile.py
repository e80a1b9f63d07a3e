"""The JIT's disk cache: compiled once per machine, loaded afterwards, never from others."""

import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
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


def _wrapper(tmp_path: Path, delay: float = 0.0) -> Path:
    """A C compiler that logs each build (``-shared`` in its arguments), waits ``delay``
    seconds, then runs gcc."""
    real = shutil.which("cc") or shutil.which("gcc")
    log = tmp_path / "cc.log"
    cc = tmp_path / "logging-cc"
    wait = f"sleep {delay:g}\n" if delay else ""
    cc.write_text(f'#!/bin/sh\ncase "$*" in *-shared*) echo build >> "{log}";; esac\n'
                  f'{wait}exec "{real}" "$@"\n')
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
    assert not used.exists()   # the process's own directory, removed at its exit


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


def test_a_compiler_error_inside_a_function_names_the_error(tmp_path, monkeypatch):
    from sma_casadi import compile as jit

    monkeypatch.setattr(jit, "_JIT_DIR", str(tmp_path))
    with pytest.raises(jit.CompileError) as raised:
        jit.build_libraries([("broken", "double f(double x) { return y; }\n")], ["-O0"])
    # gcc's first line is "x.c: In function 'f':", which says nothing (and this test's
    # directory has "error" in its name)
    message = str(raised.value).replace("‘", "'").replace("’", "'")
    assert "error: 'y' undeclared" in message
    assert "\n" not in message and str(tmp_path) not in message


def _slow_cc(tmp_path: Path) -> Path:
    """A C compiler that logs its source argument and takes a second before gcc runs."""
    real = shutil.which("cc") or shutil.which("gcc")
    cc = tmp_path / "slow-cc"
    cc.write_text(f'#!/bin/sh\nfor a in "$@"; do case "$a" in *.c) echo "$a" >> '
                  f'"{tmp_path}/sources.log";; esac; done\nsleep 1\nexec "{real}" "$@"\n')
    cc.chmod(0o755)
    return cc


def _build_in_two_threads(tmp_path, monkeypatch, lock: bool):
    """Two threads build the same library at once with a slow compiler: (the cache
    directory, each thread's result or exception)."""
    import threading

    from sma_casadi import compile as jit

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setattr(jit, "_JIT_DIR", str(cache))
    if not lock:
        monkeypatch.setattr(jit, "_CAN_LOCK", False)
    monkeypatch.setenv("CC", str(_slow_cc(tmp_path)))
    outcomes = []

    def build():
        try:
            outcomes.append(jit.build_libraries([("same", "int f(void) { return 1; }\n")],
                                                ["-O0"]))
        except Exception as err:   # noqa: BLE001 - the test reports it
            outcomes.append(err)

    threads = [threading.Thread(target=build) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return cache, outcomes


def test_threads_building_the_same_library_at_once_compile_it_once(tmp_path, monkeypatch):
    cache, outcomes = _build_in_two_threads(tmp_path, monkeypatch, lock=True)
    assert all(isinstance(o, list) for o in outcomes), outcomes
    # one compiled (a Dask worker's threads share a process), the other waited for it
    assert len((tmp_path / "sources.log").read_text().split()) == 1
    assert outcomes[0] == outcomes[1]
    assert [p.suffix for p in cache.iterdir()] == [".so"]


def test_without_a_build_lock_threads_compile_into_files_of_their_own(tmp_path,
                                                                      monkeypatch):
    cache, outcomes = _build_in_two_threads(tmp_path, monkeypatch, lock=False)
    assert all(isinstance(o, list) for o in outcomes), outcomes
    sources = (tmp_path / "sources.log").read_text().split()
    assert len(sources) == 2 and sources[0] != sources[1]   # both compiled, apart
    assert [p.suffix for p in cache.iterdir()] == [".so"]


def test_a_source_given_twice_is_built_once(tmp_path, monkeypatch):
    from sma_casadi import compile as jit

    monkeypatch.setattr(jit, "_JIT_DIR", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    monkeypatch.setenv("CC", str(_slow_cc(tmp_path)))
    first, second = jit.build_libraries([("twice", "int f(void) { return 2; }\n")] * 2, ["-O0"])
    assert first == second and first.is_file()
    assert len((tmp_path / "sources.log").read_text().split()) == 1


def test_an_interrupt_while_waiting_on_a_compiler_stops_it_and_cleans_up(tmp_path,
                                                                         monkeypatch):
    from sma_casadi import compile as jit

    monkeypatch.setattr(jit, "_JIT_DIR", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    monkeypatch.setenv("CC", str(_slow_cc(tmp_path)))
    jit._compiler_identity(jit.find_c_compiler())   # its `cc --version` before the patch
    started = []
    real_popen = subprocess.Popen

    def popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        return started[-1]

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(subprocess, "Popen", popen)
    monkeypatch.setattr(real_popen, "communicate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        jit.build_libraries([("a", "int a(void) { return 1; }\n"),
                             ("b", "int b(void) { return 2; }\n")], ["-O0"])
    assert started and all(p.returncode is not None for p in started)   # none left running
    assert not list((tmp_path / "cache").iterdir())


@pytest.mark.parametrize("squatter", ["file", "dangling symlink", "directory others write"])
def test_something_else_in_the_cache_directory_s_place_is_not_used(tmp_path, monkeypatch,
                                                                   squatter):
    import tempfile

    from sma_casadi import compile as jit

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(jit, "_JIT_DIR", None)
    place = tmp_path / f"sma_casadi_jit_{os.getuid()}"
    if squatter == "file":
        place.write_text("not a directory")
    elif squatter == "dangling symlink":
        place.symlink_to(tmp_path / "nowhere")
    else:
        place.mkdir()
        place.chmod(0o777)
    used = Path(jit.jit_directory())
    assert used != place and used.is_dir() and stat.S_IMODE(used.stat().st_mode) == 0o700


def test_a_damaged_library_in_the_cache_is_built_again(tmp_path):
    first = _run(tmp_path)
    [library] = Path(first[1]).glob("sma_cache_f_*.so")
    library.write_bytes(b"")                       # a crash left it empty
    again = _run(tmp_path)                         # loads cache_g, builds cache_f again
    assert again[0] == first[0] and _builds(tmp_path) == 3
    assert library.stat().st_size > 0


KERNEL_SCRIPT = textwrap.dedent("""
    from sma_casadi.batch import batch_step_function
    from sma_casadi.batchkernel import plant_kernel
    from sma_casadi.model import ModelSettings
    from sma_casadi.parameters import preset
    from sma_casadi.tuning_rules import default_controller
    controller = default_controller("cascade", preset("paper"))
    print(plant_kernel(batch_step_function(controller, 0.01, None, ModelSettings())).path)
""")


def test_a_damaged_batch_kernel_in_the_cache_is_built_again(tmp_path):
    from sma_casadi.batchkernel import kernel_available

    if not kernel_available():
        pytest.skip("no C compiler with libmvec")
    environment = {**os.environ, "TMPDIR": str(tmp_path),
                   "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}

    def run():
        done = subprocess.run([sys.executable, "-c", KERNEL_SCRIPT], capture_output=True,
                              text=True, env=environment, timeout=300)
        assert done.returncode == 0, done.stderr
        return Path(done.stdout.strip())

    library = run()
    library.write_bytes(b"")                       # a crash left it empty
    assert run() == library and library.stat().st_size > 0


def test_native_code_is_keyed_by_the_cpu(tmp_path, monkeypatch):
    # -march=native code may not run on another CPU sharing the cache: its key changes
    # with the CPU, other code's does not.
    from sma_casadi import compile as jit

    monkeypatch.setattr(jit, "_JIT_DIR", str(tmp_path))
    source = [("keyed", "double f(double x) { return 2 * x; }\n")]
    native = jit.build_libraries(source, ["-O1", "-march=native"])
    plain = jit.build_libraries(source, ["-O1"])
    monkeypatch.setattr(jit, "_host_identity", lambda flags: "another cpu" if any(
        f.endswith("=native") for f in flags) else "")
    assert jit.build_libraries(source, ["-O1", "-march=native"]) != native
    assert jit.build_libraries(source, ["-O1"]) == plain


def test_processes_starting_together_on_an_empty_cache_compile_each_library_once(tmp_path):
    # the workers of a pool start at once: one compiles, the other waits and loads
    environment = {**os.environ, "TMPDIR": str(tmp_path), "CC": str(_wrapper(tmp_path, 1.0)),
                   "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    runs = [subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=environment)
            for _ in range(2)]
    outputs = [run.communicate(timeout=300) for run in runs]
    assert all(run.returncode == 0 for run in runs), [err for _, err in outputs]
    assert outputs[0][0].split("\n")[0] == outputs[1][0].split("\n")[0]
    assert _builds(tmp_path) == 2   # two functions, each compiled once


def test_the_cache_keeps_under_its_size_by_removing_the_least_recently_used(tmp_path,
                                                                          monkeypatch):
    from sma_casadi import compile as jit

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setattr(jit, "_JIT_DIR", str(cache))
    sources = [(f"lru{i}", f"int f{i}(void) {{ return {i}; }}\n") for i in range(4)]
    paths = [jit.build_libraries([source], ["-O0"])[0] for source in sources]
    size = paths[0].stat().st_size
    for age, path in enumerate(paths):   # lru0 the oldest ... lru3 the newest
        os.utime(path, (1e9 + age, 1e9 + age))
    # finding lru0 in the cache makes it the most recently used
    assert jit.build_libraries([sources[0]], ["-O0"]) == [paths[0]]
    # room for three: the two least recently used go (down to three quarters)
    removed = jit.prune_cache(cache, limit=int(3.2 * size))
    assert removed == [paths[1], paths[2]]
    assert paths[0].is_file() and paths[3].is_file()
    # under the limit nothing goes; what the caller keeps never goes
    assert jit.prune_cache(cache, limit=10 * size) == []
    assert jit.prune_cache(cache, keep=[paths[0]], limit=1) == [paths[3]]
    assert paths[0].is_file()


def test_a_build_prunes_the_cache_and_a_removed_library_is_rebuilt(tmp_path, monkeypatch):
    import casadi as ca

    from sma_casadi import compile as jit

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setattr(jit, "_JIT_DIR", str(cache))
    monkeypatch.setattr(jit, "_COMPILED", {})
    x = ca.SX.sym("x")
    old = jit.compiled(ca.Function("lru_old", [x], [ca.sin(x)]))
    [library] = list(cache.glob("sma_lru_old_*.so"))
    monkeypatch.setenv("SMA_CASADI_JIT_CACHE_MB", str(1.5 * library.stat().st_size / 2**20))
    new = jit.compiled(ca.Function("lru_new", [x], [ca.cos(x)]))
    assert not library.exists() and len(list(cache.glob("*.so"))) == 1
    assert float(old(0.5)) == pytest.approx(np.sin(0.5))   # loaded before: still usable
    monkeypatch.setattr(jit, "_COMPILED", {})
    again = jit.compiled(ca.Function("lru_old", [x], [ca.sin(x)]))   # built again
    assert float(again(0.5)) == float(old(0.5)) and library.exists()
    assert float(new(0.5)) == pytest.approx(np.cos(0.5))


def test_a_bad_cache_size_warns_and_keeps_the_default(monkeypatch):
    from sma_casadi import compile as jit

    for text in ("lots", "-5", "0", "inf"):
        monkeypatch.setenv("SMA_CASADI_JIT_CACHE_MB", text)
        with pytest.warns(UserWarning, match="SMA_CASADI_JIT_CACHE_MB"):
            assert jit.cache_limit_bytes() == jit.DEFAULT_CACHE_MB * 2**20
    monkeypatch.setenv("SMA_CASADI_JIT_CACHE_MB", "0.5")
    assert jit.cache_limit_bytes() == 2**19

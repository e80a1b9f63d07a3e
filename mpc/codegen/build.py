"""Compile and run the generated code: libraries, the harness, trajectories.

The compiler is :func:`sma_casadi.compile.find_c_compiler`, the one the JIT uses too.
"""

from __future__ import annotations

import re
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from sma_casadi.compile import find_c_compiler
from sma_casadi.data import atomic_write_text

from .errors import CodegenError, CompilerError

__all__ = ["EXTERNAL_LIBRARIES", "casadi_package_dir", "linked_libraries", "library_flags",
           "find_c_compiler", "build_harness", "write_harness_input", "HarnessRun",
           "run_harness"]

#: Libraries the CasADi-generated code may call, by name: (the include that reveals
#: it, include directory and static library inside the casadi package, shared fallback).
EXTERNAL_LIBRARIES = {"daqp": ("daqp/api.h", "include", "libdaqpstat.a", "daqp")}


def casadi_package_dir() -> Path:
    """Directory of the installed casadi package (it ships daqp's headers and library).

    Returns
    -------
    Path
    """
    return Path(ca.__file__).resolve().parent


def linked_libraries(source: str) -> tuple:
    """The :data:`EXTERNAL_LIBRARIES` a CasADi-generated C source includes.

    Parameters
    ----------
    source : str
        Text of ``P_casadi.c``.

    Returns
    -------
    tuple of str
    """
    return tuple(name for name, (header, *_) in EXTERNAL_LIBRARIES.items()
                 if re.search(rf"#include <{re.escape(header)}>", source))


def library_flags(libraries, casadi_dir=None) -> tuple[list[str], list[str]]:
    """Compiler and linker arguments for the external ``libraries`` of generated code.

    Links the static library shipped in the casadi wheel (``libdaqpstat.a``) when it
    is there, else the shared one with an rpath.

    Parameters
    ----------
    libraries : sequence of str
        Keys of :data:`EXTERNAL_LIBRARIES` (:attr:`GeneratedCode.libraries`).
    casadi_dir : str or Path, optional
        Default: :func:`casadi_package_dir`.

    Returns
    -------
    (list of str, list of str)
        Include flags, then the libraries to link (before ``-lm``).
    """
    base = Path(casadi_dir) if casadi_dir else casadi_package_dir()
    includes, links = [], []
    for name in libraries:
        _, include, static, shared = EXTERNAL_LIBRARIES[name]
        includes.append(f"-I{base / include}")
        if (base / static).exists():
            links.append(str(base / static))
        else:
            links += [f"-L{base}", f"-Wl,-rpath,{base}", f"-l{shared}"]
    return includes, links


def build_harness(code, compiler: str | None = None,
                  flags=("-O2", "-std=c99", "-Wall"), output=None) -> Path:
    """Compile the example harness of ``code`` (what ``make`` does in its directory).

    Parameters
    ----------
    code : GeneratedCode
        Generated with the harness.
    compiler : str, optional
        Default: :func:`find_c_compiler`.
    flags : sequence of str
    output : str or Path, optional
        The executable; default ``<directory>/<prefix>_harness``.

    Returns
    -------
    Path
        The executable.

    Raises
    ------
    CodegenError
        ``code`` was generated without the harness.
    CompilerError
        No compiler, or it failed (its output in the message).
    """
    if "harness" not in code.files:
        raise CodegenError("generated without the harness")
    compiler = compiler or find_c_compiler()
    if compiler is None:
        raise CompilerError("no C compiler found (set CC or install cc)")
    output = Path(output) if output else code.directory / f"{code.prefix}_harness"
    includes, links = library_flags(code.libraries)
    command = [compiler, *flags, *includes, "-o", str(output), str(code.files["harness"]),
               *map(str, code.controller_sources), *links, "-lm"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise CompilerError(f"{' '.join(command)} failed:\n{done.stderr.strip()}")
    return output


def write_harness_input(path, measurements, references) -> Path:
    """Write a trajectory for the harness: one row per sample, measurement then reference.

    Parameters
    ----------
    path : str or Path
    measurements : array_like, shape (n, n_measurement)
    references : array_like, shape (n,) or (n, preview)

    Returns
    -------
    Path
    """
    measurements = np.atleast_2d(np.asarray(measurements, dtype=float))
    references = np.asarray(references, dtype=float).reshape(len(measurements), -1)
    rows = np.hstack([measurements, references])
    lines = (" ".join(repr(float(v)) for v in row) for row in rows)
    return atomic_write_text(path, "\n".join(lines) + "\n")


@dataclass(frozen=True)
class HarnessRun:
    """Voltages the compiled controller returned over a trajectory.

    Attributes
    ----------
    voltage : ndarray
        One per sample [V].
    time_per_step_s : float or None
        Mean wall time of one compiled step, when timed (``repeats > 1``).
    steps_timed : int
        Steps behind ``time_per_step_s``.
    worst_step_s, p99_step_s : float or None
        The slowest single step and the 99th percentile of ``repeats`` more replays,
        each step timed on its own (clock reads included), when timed.
    """

    voltage: np.ndarray
    time_per_step_s: float | None = None
    steps_timed: int = 0
    worst_step_s: float | None = None
    p99_step_s: float | None = None

    def plot(self, time=None, others=None, path=None, title=None):
        """The voltages, with ``others`` (e.g. Python's) overlaid, and the differences.

        Parameters
        ----------
        time : array_like, optional
            Sample times [s]; default the sample index.
        others : dict of str to array_like, optional
            Voltages to compare with, by label.
        path : str or Path, optional
            Save as PNG there.
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from sma_casadi.graphics import plot_signals

        time = np.arange(self.voltage.size) if time is None else np.asarray(time)
        series = {"compiled C": self.voltage, **(others or {})}
        panels = [("voltage [V]", series, "steps")]
        if others:
            panels.append(("C − other [V]", {k: self.voltage - np.asarray(v)
                                             for k, v in others.items()}, None))
        return plot_signals(time, panels, path=path, title=title)


def run_harness(executable, measurements, references, repeats: int = 1,
                timeout: float = 120.0) -> HarnessRun:
    """Run a compiled harness over a trajectory.

    Parameters
    ----------
    executable : str or Path
        From :func:`build_harness`.
    measurements : array_like, shape (n, n_measurement)
        ``measurements[0]`` also initialises the controller.
    references : array_like, shape (n,) or (n, preview)
    repeats : int
        > 1: also time ``repeats`` replays of the trajectory inside the C program
        (the mean step), and ``repeats`` more step by step (the worst step).
    timeout : float
        [s].

    Returns
    -------
    HarnessRun

    Raises
    ------
    CompilerError
        If the harness exits with a non-zero status (its stderr in the message).
    """
    with tempfile.TemporaryDirectory() as scratch:
        path = write_harness_input(Path(scratch, "trajectory.txt"), measurements, references)
        done = subprocess.run([str(executable), str(path), str(int(repeats))],
                              capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise CompilerError(f"{executable} exited with {done.returncode}: {done.stderr.strip()}")
    voltage = np.array([float(line) for line in done.stdout.split()])
    timed = re.search(r"time_per_step_ns (\S+) steps (\d+)", done.stderr)
    worst = re.search(r"worst_step_ns (\S+) p99_step_ns (\S+)", done.stderr)
    if timed:
        return HarnessRun(voltage, float(timed.group(1)) * 1e-9, int(timed.group(2)),
                          *((float(worst.group(1)) * 1e-9, float(worst.group(2)) * 1e-9)
                            if worst else (None, None)))
    return HarnessRun(voltage)

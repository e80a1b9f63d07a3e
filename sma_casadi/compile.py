"""Just-in-time compilation of CasADi Functions with the system C compiler.

One place decides whether a compiler is there, where its files go and what C the
compiled code may call, so that every package (identification, closed loop, NMPC)
and the generated firmware C (:mod:`mpc.codegen`) compile the same way.

CasADi's generated C calls a few functions the C library lacks (:data:`LIBM_GAPS`:
``erfinv``) as bare calls; their C implementations ship in ``sma_casadi/csrc/`` and
reproduce CasADi's own numerics. The JIT includes them (``-include`` of a prelude
header, :func:`libm_prelude`) so that JIT code calling ``erfinv`` links and gives the
interpreted Function's values; code generation ships the same text
(:func:`libm_gap_source`).

Compiled code is cached on disk, keyed by a hash of the generated C, the flags and
the compiler (:func:`build_libraries`): a Function that was compiled once on this
machine loads from its shared library in a later process instead of being compiled
again (measured: docs/identification.md, "Benchmarks"). The cache
is the per-user private temporary directory (:func:`jit_directory`), kept under
``SMA_CASADI_JIT_CACHE_MB`` (default 256) by removing the least recently used
libraries (:func:`prune_cache`); set ``SMA_CASADI_JIT_CACHE=off`` to compile afresh
in every process.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import re
import shutil
import stat
import subprocess
import tempfile
import threading
import warnings
from collections.abc import Sequence
from importlib.resources import files
from pathlib import Path

import casadi as ca

try:
    import fcntl
    _CAN_LOCK = True
except ImportError:   # not POSIX: no build lock
    fcntl = None
    _CAN_LOCK = False

__all__ = ["find_c_compiler", "jit_options", "compiled", "compiled_many", "build_libraries",
           "load_library", "jit_directory", "prune_cache", "cache_limit_bytes", "CompileError",
           "LIBM_GAPS", "libm_gap_source", "libm_prelude"]

#: Functions CasADi's generated C may call that the C library lacks, each with a C
#: implementation in ``sma_casadi/csrc/<name>.c`` that reproduces CasADi's numerics (so C
#: and Python agree). ``erfinv``: casadi/core/calculus.hpp, a rational first guess,
#: polished by two Newton steps except in the lower tail (as CasADi does: its erfinv is
#: not odd there). Each file defines ``sma_casadi_<name>`` and
#: maps the bare name to it with ``#define``.
LIBM_GAPS = ("erfinv",)

#: ``SMA_CASADI_JIT_CACHE_MB`` unless set: the cache's size bound [MB].
DEFAULT_CACHE_MB = 256

_JIT_DIR: str | None = None
_PRELUDE: str | None = None
_COMPILED: dict = {}
_COMPILER_ID: dict = {}
#: A diagnostic that is an error (gcc and clang: "x.c:1:2: error: ...", "cc: fatal error: ...").
_ERROR = re.compile(r"(^|: )(fatal )?error: ")


class CompileError(RuntimeError):
    """The C compiler failed (its first error line in the message) or was killed."""


def find_c_compiler() -> str | None:
    """The system C compiler, for the JIT and for the generated C alike.

    Returns
    -------
    str or None
        The full path of ``$CC`` if it is set and found, else of ``cc``, ``gcc`` or
        ``clang`` (the first found); None when there is none.
    """
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate):
            return shutil.which(candidate)
    return None


def libm_gap_source(name: str) -> str:
    """The C implementation of one of :data:`LIBM_GAPS` (needs ``<math.h>`` before it).

    Parameters
    ----------
    name : str
        One of :data:`LIBM_GAPS`.

    Returns
    -------
    str
        The text of ``sma_casadi/csrc/<name>.c``.
    """
    if name not in LIBM_GAPS:
        raise KeyError(f"no C implementation of {name!r} (known: {', '.join(LIBM_GAPS)})")
    return files(__package__).joinpath("csrc", f"{name}.c").read_text(encoding="utf-8")


def _private(path: Path) -> bool:
    """Whether ``path`` is a directory of this user that nobody else may write to."""
    info = path.lstat()
    return (stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid()
            and not info.st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def jit_directory() -> str:
    """The directory compiled code and its cache live in (one per user and process tree).

    ``<tmp>/sma_casadi_jit_<uid>``, created private (mode 0700); if something else
    is in its place (someone else's directory, file or symlink, or a directory
    others can write to), a fresh private temporary directory of this process is
    used instead (removed at exit), so that no library another user could have
    placed there is ever loaded.

    Returns
    -------
    str
    """
    global _JIT_DIR
    if _JIT_DIR is None:
        path = Path(tempfile.gettempdir()) / f"sma_casadi_jit_{os.getuid()}"
        try:
            path.mkdir(mode=0o700, exist_ok=True)
            usable = _private(path)
        except OSError:   # a file or a dangling symlink of someone else's in its place
            usable = False
        if not usable:
            path = Path(tempfile.mkdtemp(prefix="sma_casadi_jit_"))
            atexit.register(_remove_own, path, os.getpid())
        _JIT_DIR = str(path)
    return _JIT_DIR


def _remove_own(path: Path, creator: int) -> None:
    """Remove ``path`` at exit of the process that made it (not of a forked child)."""
    if os.getpid() == creator:
        shutil.rmtree(path, ignore_errors=True)


def _cache_enabled() -> bool:
    return os.environ.get("SMA_CASADI_JIT_CACHE", "on").strip().lower() not in (
        "0", "off", "no", "false")


def _compiler_identity(compiler: str) -> str:
    """The compiler's path and first ``--version`` line (part of every cache key)."""
    if compiler not in _COMPILER_ID:
        try:
            done = subprocess.run([compiler, "--version"], capture_output=True, text=True,
                                  timeout=30)
            first = (done.stdout.strip().splitlines() or [""])[0]
        except (OSError, subprocess.SubprocessError):
            first = ""
        _COMPILER_ID[compiler] = f"{compiler}|{first}"
    return _COMPILER_ID[compiler]


def _host_identity(flags: Sequence[str]) -> str:
    """The CPU's model and feature flags when ``flags`` ask for ``-march=native`` (or
    ``-mtune=native``), else ``""``: such code may not run on another CPU sharing the
    cache (a network temporary directory, a cluster's workers)."""
    if not any(flag.endswith("=native") for flag in flags):
        return ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            wanted = [line for line in handle
                      if line.startswith(("model name", "flags", "Features", "CPU part"))]
        return "".join(sorted(set(wanted)))
    except OSError:
        import platform

        return f"{platform.machine()}|{platform.processor()}|{platform.node()}"


def build_libraries(sources: Sequence[tuple[str, str]], flags: Sequence[str],
                    libraries: Sequence[str] = ("-lm",)) -> list[Path]:
    """Shared libraries of C sources, built at most once per machine (cached on disk).

    Each library is ``<jit_directory>/<stem>_<key>.so``, ``key`` a hash of the
    source, the flags, the libraries and the compiler's identity (and the CPU's, with
    ``-march=native``); an existing one
    is reused (unless ``SMA_CASADI_JIT_CACHE=off``). Missing ones are compiled in
    parallel (as many compilers at once as there are cores), each into a file of
    its own process and thread and renamed into place when complete, so that
    concurrent builders never load half a library nor take each other's files; a
    source given twice is built once; scratch files are removed after the build,
    also when it fails or is interrupted.

    Parameters
    ----------
    sources : sequence of (str, str)
        ``(stem, C source)`` pairs; the stem names the file (letters, digits, ``_``).
    flags : sequence of str
        Compiler flags (``-fPIC -shared`` are added).
    libraries : sequence of str
        Linker arguments after the source.

    Returns
    -------
    list of pathlib.Path
        The libraries, in the order of ``sources``.

    Raises
    ------
    CompileError
        No C compiler, a compiler error (its first error line in the message) or a compiler
        killed by a signal (an interrupt: the caller's signal handler reports it).
    """
    compiler = find_c_compiler()
    if compiler is None:
        raise CompileError("no C compiler (cc, gcc or clang) found")
    directory = Path(jit_directory())
    identity = _compiler_identity(compiler) + _host_identity(flags)
    flags = [*flags, "-fPIC", "-shared"]
    paths, pending = [], []
    for stem, source in sources:
        key = hashlib.sha256("\0".join([source, *flags, *libraries, identity]).encode()
                             ).hexdigest()[:20]
        path = directory / f"{stem}_{key}.so"
        if path not in paths and not (_cache_enabled() and _touch(path)):
            pending.append((path, source))   # a source given twice is built once
        paths.append(path)
    running: list = []   # (process or None, c_file, partial, path), until cleaned up

    def finish(entry) -> None:
        process, c_file, partial, path = entry
        _, err = process.communicate()
        c_file.unlink(missing_ok=True)
        if process.returncode != 0:
            partial.unlink(missing_ok=True)
            if process.returncode < 0:
                raise CompileError(f"C compiler killed by signal {-process.returncode}")
            # the scratch source by the library's name (the scratch is gone)
            first = _first_error(err).replace(str(c_file), f"{path.stem}.c")
            raise CompileError(f"C compilation failed: {first[:200]}")
        os.replace(partial, path)

    jobs = max(1, os.cpu_count() or 1)
    # scratch names of their own per process and thread (a Dask worker's threads
    # build in one process)
    owner = f"{os.getpid()}_{threading.get_ident()}"
    claims: list = []   # lock files held until the build is in place

    def compile_all(items) -> None:
        for path, source in items:
            scratch = f"{path.stem}_{owner}"
            c_file, partial = path.with_name(scratch + ".c"), path.with_name(scratch + ".so.part")
            running.append([None, c_file, partial, path])
            c_file.write_text(source, encoding="utf-8")
            running[-1][0] = subprocess.Popen(
                [compiler, *flags, str(c_file), "-o", str(partial), *libraries],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            while len(running) >= jobs:
                finish(running[0])   # popped once done: an interrupt inside still cleans up
                running.pop(0)
        while running:
            finish(running[0])
            running.pop(0)

    try:
        # A library another builder is compiling right now (the workers of a pool
        # starting on an empty cache) is waited for, not compiled twice; this
        # builder's own are compiled first.
        mine, theirs = [], []
        for path, source in pending:
            claim = _claim(path, wait=False)
            if claim is not None or not _CAN_LOCK:
                claims.append(claim)
                mine.append((path, source))
            else:
                theirs.append((path, source))
        compile_all(mine)
        _release(claims)   # no lock is held while waiting: no two builders wait on each other
        for path, source in theirs:
            claims.append(_claim(path, wait=True))
            if not path.is_file():   # its builder failed or was stopped: build it here
                compile_all([(path, source)])
            _release(claims)
    finally:   # an error or an interrupt: stop the other compilers, leave no scratch files
        for process, c_file, partial, _ in running:
            if process is not None:
                process.kill()
                process.wait()
            c_file.unlink(missing_ok=True)
            partial.unlink(missing_ok=True)
        _release(claims)
    if pending:
        prune_cache(directory, keep=paths)
    return paths


def _touch(path: Path) -> bool:
    """Mark a cached library as just used (its modification time: the cache's least
    recently used go first, :func:`prune_cache`); False when it is not there."""
    try:
        os.utime(path)
    except OSError:
        return False
    return path.is_file()


def cache_limit_bytes() -> int:
    """The size the compiled-code cache is kept under, ``SMA_CASADI_JIT_CACHE_MB``
    (default 256 MB; a value that is not a positive number warns and gives the default:
    a cache setting never stops a run).

    Returns
    -------
    int
        Bytes.
    """
    text = os.environ.get("SMA_CASADI_JIT_CACHE_MB", "").strip()
    if not text:
        return DEFAULT_CACHE_MB * 2**20
    try:
        megabytes = float(text)
    except ValueError:
        megabytes = float("nan")
    if not 0 < megabytes < float("inf"):
        warnings.warn(f"SMA_CASADI_JIT_CACHE_MB={text!r} is not a positive number of "
                      f"megabytes: the cache is kept under {DEFAULT_CACHE_MB} MB",
                      stacklevel=2)
        return DEFAULT_CACHE_MB * 2**20
    return int(megabytes * 2**20)


def prune_cache(directory: Path | str | None = None, keep: Sequence[Path] = (),
                limit: int | None = None) -> list[Path]:
    """Remove the least recently used libraries while the cache is over its size.

    Libraries are used (their modification time set) whenever
    :func:`build_libraries` finds them; when the ``*.so`` files together exceed
    ``limit``, the oldest go until they fill at most three quarters of it. Those in
    ``keep`` (the ones just built or loaded) stay. A library removed while another
    process loads it is rebuilt there (:func:`load_library`); one already loaded
    stays usable (a removed file's mapping lives on).

    Parameters
    ----------
    directory : path, optional
        The cache (default :func:`jit_directory`).
    keep : sequence of pathlib.Path
        Libraries not to remove.
    limit : int, optional
        Bytes (default :func:`cache_limit_bytes`).

    Returns
    -------
    list of pathlib.Path
        The libraries removed.
    """
    directory = Path(jit_directory() if directory is None else directory)
    limit = cache_limit_bytes() if limit is None else limit
    entries = []
    for path in directory.glob("*.so"):
        try:
            info = path.stat()
        except OSError:   # removed meanwhile
            continue
        entries.append((info.st_mtime, info.st_size, path))
    total = sum(size for _, size, _ in entries)
    removed: list[Path] = []
    if total <= limit:
        return removed
    kept = {Path(path) for path in keep}
    for _, size, path in sorted(entries, key=lambda entry: entry[0]):
        if total <= 0.75 * limit:
            break
        if path in kept:
            continue
        path.unlink(missing_ok=True)
        total -= size
        removed.append(path)
    return removed


def _release(claims: list) -> None:
    """Remove and close (so unlock) the lock files of :func:`_claim`; empties ``claims``.

    Removed while still held: a builder that opened the old file meanwhile gets its
    lock at once and finds the library in place (or builds it, if this build
    failed); at worst two builders compile the same library, which the atomic
    rename keeps correct."""
    for claim in claims:
        if claim is not None:
            Path(claim.name).unlink(missing_ok=True)
            claim.close()
    claims.clear()


def _claim(path: Path, wait: bool):
    """An exclusive lock on ``.<name>.lock`` beside ``path`` (an open file; closing it
    releases the lock), or None when another builder holds it and ``wait`` is false,
    or when the system has no ``flock`` (then every builder compiles; the rename
    keeps that correct)."""
    if not _CAN_LOCK:
        return None
    handle = open(path.with_name(f".{path.name}.lock"), "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        handle.close()
        return None
    except BaseException:
        handle.close()
        raise
    return handle


def _first_error(stderr: str) -> str:
    """The compiler's first line that reports an error, else its first line that is not
    context (``x.c: In function 'f':``), else its first line."""
    lines = [line.strip() for line in stderr.strip().splitlines() if line.strip()]
    errors = [line for line in lines
              if _ERROR.search(line) and not line.startswith("collect2")]
    facts = [line for line in lines if not line.endswith(":")]
    return (errors or facts or lines or ["(no message)"])[0]


def libm_prelude() -> str:
    """The header every JIT compilation includes first: ``<math.h>`` and :data:`LIBM_GAPS`.

    Written once per process into the JIT directory (by rename, so that concurrent
    processes never read half of it), not read from the installed package, so that
    its path has no spaces and exists on disk however the package is installed.

    Returns
    -------
    str
        The header's path.
    """
    global _PRELUDE
    if _PRELUDE is None:
        text = ("/* sma_casadi JIT prelude: C functions CasADi's code calls that the C library\n"
                " * lacks (sma_casadi.compile.LIBM_GAPS). */\n"
                "#ifndef SMA_CASADI_LIBM_PRELUDE_H\n#define SMA_CASADI_LIBM_PRELUDE_H\n"
                "#include <math.h>\n\n"
                + "\n".join(libm_gap_source(name) for name in LIBM_GAPS) + "#endif\n")
        path = Path(jit_directory()) / "sma_casadi_libm_prelude.h"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            scratch = path.with_name(f".{path.name}.{os.getpid()}_{threading.get_ident()}.tmp")
            scratch.write_text(text, encoding="utf-8")
            os.replace(scratch, path)
        _PRELUDE = str(path)
    return _PRELUDE


def jit_options(flags: tuple[str, ...] = ("-O2",)) -> dict | None:
    """CasADi options that JIT-compile a Function, or None without a C compiler.

    Parameters
    ----------
    flags : tuple of str
        Compiler flags.

    Returns
    -------
    dict or None
        ``{"jit": True, "compiler": "shell", "jit_options": ...}``: CasADi's shell
        compiler calls :func:`find_c_compiler`'s compiler (to compile and link), and
        the objects land in one private temporary directory per user, and every
        source includes :func:`libm_prelude` first (``erfinv`` links). None when
        :func:`find_c_compiler` finds none.
    """
    compiler = find_c_compiler()
    if compiler is None:
        return None
    return {"jit": True, "compiler": "shell",
            "jit_options": {"flags": [*flags, "-include", libm_prelude()],
                            "directory": jit_directory(), "verbose": False,
                            "compiler": compiler, "linker": compiler}}


def _prepared(function: ca.Function, cse: bool) -> ca.Function:
    """``function`` rebuilt with common-subexpression elimination (what is compiled)."""
    if not cse:
        return function
    inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(function.name(), inputs, function.call(inputs), function.name_in(),
                       function.name_out(), {"cse": True})


def compiled_many(functions: Sequence[ca.Function], flags: tuple[str, ...] = ("-O2",),
                  cse: bool = True) -> list[ca.Function]:
    """Compiled copies of several Functions, built in parallel and cached on disk.

    Each Function's C (CasADi's code generator, with :func:`libm_prelude` included
    first) becomes a shared library through :func:`build_libraries` — compiled once
    per machine, loaded in every later process — and is loaded with
    ``casadi.external`` (a cached library that does not load is built again); the
    copies are also cached per process by the Functions' serialisation.

    Parameters
    ----------
    functions : sequence of casadi.Function
        SX or MX Functions whose operations can be code-generated, with distinct names.
    flags : tuple of str
        Compiler flags.
    cse : bool
        Compile the Function after common-subexpression elimination.

    Returns
    -------
    list of casadi.Function
        The compiled Functions, with the same names, inputs and outputs (numerically
        the same as CasADi's own JIT of the same Function); ``functions`` themselves
        when no C compiler is found.

    Raises
    ------
    CompileError
        The compiler failed or was killed (see :func:`build_libraries`).
    """
    if find_c_compiler() is None:
        return list(functions)
    keys = [(function.serialize(), tuple(flags), cse) for function in functions]
    todo = [i for i, key in enumerate(keys) if key not in _COMPILED]
    if todo:
        prelude = Path(libm_prelude()).read_text(encoding="utf-8")
        sources = []
        for i in todo:
            function = _prepared(functions[i], cse)
            generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
            generator.add(function)
            # the prelude's text leads the source (what ``-include`` does), so that the
            # cache key covers it
            sources.append((f"sma_{function.name()}", prelude + generator.dump()))
        built = build_libraries(sources, flags)
        for i, source, library in zip(todo, sources, built, strict=True):
            name = functions[i].name()
            _COMPILED[keys[i]] = load_library(
                library, lambda path, name=name: ca.external(name, str(path)), source, flags)
    return [_COMPILED[key] for key in keys]


def load_library(library: Path, load, source: tuple[str, str], flags: Sequence[str],
                 libraries: Sequence[str] = ("-lm",)):
    """``load(library)`` of a library :func:`build_libraries` returned; one that does not
    load (damaged in the cache: a crash before its data reached the disk) is removed
    and built again, once.

    Parameters
    ----------
    library : pathlib.Path
        The built library.
    load : callable
        ``load(path)`` returns what the caller needs (``casadi.external``, a ctypes
        library); raises ``RuntimeError`` or ``OSError`` when the file does not load.
    source : (str, str)
        The ``(stem, C source)`` it was built from.
    flags, libraries : sequence of str
        As given to :func:`build_libraries`.

    Returns
    -------
    object
        What ``load`` returns.
    """
    try:
        return load(library)
    except (RuntimeError, OSError):
        library.unlink(missing_ok=True)
        [library] = build_libraries([source], flags, libraries)
        return load(library)


def compiled(function: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """A compiled copy of ``function`` (cached per process and on disk).

    Parameters
    ----------
    function : casadi.Function
        An SX or MX Function whose operations can be code-generated.
    flags : tuple of str
        Compiler flags.

    Returns
    -------
    casadi.Function
        The compiled Function (:func:`compiled_many`), with the same inputs and
        outputs; ``function`` itself when no C compiler is found.
    """
    return compiled_many([function], flags)[0]

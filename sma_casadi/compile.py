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
"""

from __future__ import annotations

import os
import shutil
import tempfile
from importlib.resources import files
from pathlib import Path

import casadi as ca

__all__ = ["find_c_compiler", "jit_options", "compiled", "LIBM_GAPS", "libm_gap_source",
           "libm_prelude"]

#: Functions CasADi's generated C may call that the C library lacks, each with a C
#: implementation in ``sma_casadi/csrc/<name>.c`` that reproduces CasADi's numerics (so C
#: and Python agree). ``erfinv``: casadi/core/calculus.hpp, a rational first guess,
#: polished by two Newton steps except in the lower tail (as CasADi does: its erfinv is
#: not odd there). Each file defines ``sma_casadi_<name>`` and
#: maps the bare name to it with ``#define``.
LIBM_GAPS = ("erfinv",)

_JIT_DIR: str | None = None
_PRELUDE: str | None = None
_COMPILED: dict = {}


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


def _jit_directory() -> str:
    global _JIT_DIR
    if _JIT_DIR is None:
        path = Path(tempfile.gettempdir()) / f"sma_casadi_jit_{os.getuid()}"
        path.mkdir(mode=0o700, exist_ok=True)
        _JIT_DIR = str(path)
    return _JIT_DIR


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
        path = Path(_jit_directory()) / "sma_casadi_libm_prelude.h"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            scratch = path.with_name(f".{path.name}.{os.getpid()}.tmp")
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
                            "directory": _jit_directory(), "verbose": False,
                            "compiler": compiler, "linker": compiler}}


def compiled(function: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """A compiled copy of ``function`` (cached per process by its serialisation).

    Parameters
    ----------
    function : casadi.Function
        An SX or MX Function whose operations can be code-generated.
    flags : tuple of str
        Compiler flags.

    Returns
    -------
    casadi.Function
        The compiled Function, with the same inputs and outputs; ``function`` itself
        when no C compiler is found.
    """
    options = jit_options(flags)
    if options is None:
        return function
    key = (function.serialize(), flags)
    if key not in _COMPILED:
        inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
        _COMPILED[key] = ca.Function(function.name(), inputs, function.call(inputs),
                                     function.name_in(), function.name_out(),
                                     {**options, "cse": True})
    return _COMPILED[key]

"""Just-in-time compilation of CasADi Functions with the system C compiler.

One place decides whether a compiler is there and where its files go, so that
every package (identification, closed loop, NMPC) compiles the same way.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["find_c_compiler", "jit_options", "compiled"]

_JIT_DIR: str | None = None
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
        the objects land in one private temporary directory per user. None when
        :func:`find_c_compiler` finds none.
    """
    global _JIT_DIR
    compiler = find_c_compiler()
    if compiler is None:
        return None
    if _JIT_DIR is None:
        path = Path(tempfile.gettempdir()) / f"sma_casadi_jit_{os.getuid()}"
        path.mkdir(mode=0o700, exist_ok=True)
        _JIT_DIR = str(path)
    return {"jit": True, "compiler": "shell",
            "jit_options": {"flags": list(flags), "directory": _JIT_DIR, "verbose": False,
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

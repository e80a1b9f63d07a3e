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

__all__ = ["jit_options", "compiled"]

_JIT_DIR: str | None = None
_COMPILED: dict = {}


def jit_options(flags: tuple[str, ...] = ("-O2",)) -> dict | None:
    """CasADi options that JIT-compile a Function, or None without a C compiler (gcc).

    Parameters
    ----------
    flags : tuple of str
        Compiler flags.

    Returns
    -------
    dict or None
        ``{"jit": True, "compiler": "shell", "jit_options": ...}`` (the objects land in
        one private temporary directory per user), None when ``gcc`` is not found.
    """
    global _JIT_DIR
    if shutil.which("gcc") is None:
        return None
    if _JIT_DIR is None:
        path = Path(tempfile.gettempdir()) / f"sma_casadi_jit_{os.getuid()}"
        path.mkdir(mode=0o700, exist_ok=True)
        _JIT_DIR = str(path)
    return {"jit": True, "compiler": "shell",
            "jit_options": {"flags": list(flags), "directory": _JIT_DIR, "verbose": False}}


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

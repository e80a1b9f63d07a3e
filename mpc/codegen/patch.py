"""CasADi's generated C for a spec, and the few text patches it needs.

:func:`casadi_sources` runs CasADi's ``CodeGenerator`` on the spec's ``step`` and
``init`` (renamed ``P_casadi_step``/``P_casadi_init``) and then

- drops the early error return after the calls of :attr:`CControllerSpec.nonfatal_calls`
  (:func:`nonfatal`), because the Python controller carries on after a failed QP and
  the C must do the same arithmetic;
- when CasADi's code calls a function the C library lacks (:data:`~mpc.codegen.ctext.LIBM_GAPS`,
  e.g. ``erfinv``), generates again with an include of ``P_casadi_libm_extra.h``, which
  supplies it as CasADi computes it (CasADi emits the bare call and expects libm to
  have it);
- refuses code with dynamic allocation (firmware must not allocate).

Each patch checks that CasADi's text looks as expected and raises ``RuntimeError``
otherwise (a CasADi version whose output changed), rather than write C that
differs from Python.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import casadi as ca

from .ctext import LIBM_GAPS, libm_extra_text
from .spec import CControllerSpec

__all__ = ["casadi_sources", "nonfatal"]


def _renamed(function: ca.Function, name: str) -> ca.Function:
    """The same function under the exported C name (SX stays SX, so it is inlined)."""
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols), function.name_in(),
                       function.name_out())


def casadi_sources(spec: CControllerSpec, prefix: str, real_type: str) -> dict[str, str]:
    """CasADi's C of the spec's ``step`` and ``init``, patched, by file name.

    Parameters
    ----------
    spec : CControllerSpec
    prefix : str
        The C prefix ``P``: the files are ``P_casadi.c``, ``P_casadi.h`` and, if
        needed, ``P_casadi_libm_extra.h``.
    real_type : {"double", "float"}
        CasADi's ``casadi_real``.

    Returns
    -------
    dict of str to str

    Raises
    ------
    RuntimeError
        CasADi's output does not look as the patches expect, or it allocates.
    """
    name = f"{prefix}_casadi"

    def generate(include=None):
        generator = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": real_type,
                                                   "casadi_int": "int"})
        if include:
            generator.add_include(include, True)
        generator.add(_renamed(spec.step, f"{name}_step"))
        generator.add(_renamed(spec.init, f"{name}_init"))
        with tempfile.TemporaryDirectory() as scratch:
            generator.generate(scratch + os.sep)
            source = Path(scratch, f"{name}.c").read_text()
            for call in spec.nonfatal_calls:
                source = nonfatal(source, call)
            return {f"{name}.c": source, f"{name}.h": Path(scratch, f"{name}.h").read_text()}

    texts = generate()
    # CasADi writes e.g. erfinv(x) as a plain call: supply what libm lacks.
    missing = [f for f in LIBM_GAPS if re.search(rf"\b{f}\(", texts[f"{name}.c"])]
    if missing:
        texts = generate(f"{name}_libm_extra.h")
        texts[f"{name}_libm_extra.h"] = libm_extra_text(name, missing)
    if re.search(r"\b(malloc|calloc|realloc)\(", texts[f"{name}.c"]):
        raise RuntimeError("CasADi generated dynamic allocation: refusing")
    return texts


def nonfatal(source: str, function_name: str) -> str:
    """``source`` with the failure flag of the calls to ``function_name`` ignored.

    CasADi generates ``flag = f(...); f_release(mid); if (flag) return 1;`` for
    every call, also of a QP solver built with ``error_on_fail=False``, whose Python
    call returns the solver's output regardless (the RTI step then checks the QP
    residual and falls back). The solver has written its outputs before it returns
    the flag, so dropping the early return is that Python behaviour. Refuses (rather
    than generate code that differs from Python) if CasADi's pattern is not found.

    Parameters
    ----------
    source : str
        CasADi-generated C.
    function_name : str
        Name of the CasADi Function whose calls must not be fatal (``rti_qp``).

    Returns
    -------
    str
        The patched source.

    Raises
    ------
    RuntimeError
        The function or its calls are not found.
    """
    found = re.findall(rf"/\* {re.escape(function_name)}:[^\n]*\*/\nstatic int (casadi_f\d+)\(",
                       source)
    if len(found) != 1:
        raise RuntimeError(f"generated C: cannot find the function {function_name!r}")
    symbol = found[0]
    call = re.compile(rf"(flag = {symbol}\([^;]*\);\s*{symbol}_release\(mid\);\s*)"
                      r"if \(flag\) return 1;")
    patched, calls = call.subn(
        rf"\1(void)flag; /* sma-casadi: {function_name} failures are not fatal, as in Python */",
        source)
    if calls == 0:
        raise RuntimeError(f"generated C: no call of {function_name!r} ({symbol}) found")
    return patched

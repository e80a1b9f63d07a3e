"""CasADi's generated C for a spec, and the few text patches it needs.

:func:`casadi_sources` runs CasADi's ``CodeGenerator`` on the spec's ``step`` and
``init`` (renamed ``P_casadi_step``/``P_casadi_init``) and then

- drops the early error return after the calls of :attr:`CControllerSpec.nonfatal_calls`
  (:func:`nonfatal`), because the Python controller carries on after a failed QP and
  the C must do the same arithmetic;
- gives daqp (the NMPC's QP solver) a static workspace (:func:`static_daqp_workspace`):
  CasADi's QP call mallocs and frees daqp's workspace in every step;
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

from .ctext import LIBM_GAPS, daqp_static_text, libm_extra_text
from .spec import CControllerSpec

__all__ = ["casadi_sources", "nonfatal", "static_daqp_workspace"]


def _renamed(function: ca.Function, name: str) -> ca.Function:
    """The same function under the exported C name (SX stays SX, so it is inlined)."""
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols), function.name_in(),
                       function.name_out())


def casadi_sources(spec: CControllerSpec, prefix: str, real_type: str,
                   static_qp_workspace: bool = True) -> dict[str, str]:
    """CasADi's C of the spec's ``step`` and ``init``, patched, by file name.

    Parameters
    ----------
    spec : CControllerSpec
    prefix : str
        The C prefix ``P``: the files are ``P_casadi.c``, ``P_casadi.h`` and, if
        needed, ``P_casadi_libm_extra.h``.
    real_type : {"double", "float"}
        CasADi's ``casadi_real``.
    static_qp_workspace : bool
        Patch a daqp QP call to its static workspace (:func:`static_daqp_workspace`);
        False keeps CasADi's malloc/free in every step (for comparison).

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
            if static_qp_workspace and "#include <daqp/api.h>" in source:
                source = static_daqp_workspace(source, name)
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


_DAQP_SETUP = "  flag = setup_daqp(&d->daqp,&d->work,&(d->res.setup_time));\n"
_DAQP_FREE = ("  d->work.settings = 0;\n  free_daqp_workspace(&d->work);\n"
              "  free_daqp_ldp(&d->work);\n")


def static_daqp_workspace(source: str, prefix: str) -> str:
    """``source`` with daqp's workspace in static arrays instead of malloc/free per step.

    CasADi's runtime for daqp (``casadi_daqp_solve``) calls ``setup_daqp`` in every
    solve, which mallocs the workspace (16 arrays: iterates, LDLᵀ factors, working
    set, the LDP's M, d, R⁻¹, v, scaling and constraint states), and
    ``free_daqp_workspace`` / ``free_daqp_ldp`` before it returns. The patch calls
    ``<prefix>_daqp_setup_static`` instead (``templates/daqp_static.c``: the same
    steps of ``setup_daqp`` in the same order, into static arrays sized for this QP)
    and drops the two frees. Every solve still starts from a freshly set-up
    workspace, so the C does the arithmetic CasADi's Python plugin does (the tests
    compare them bit for bit) and allocates nothing.

    Parameters
    ----------
    source : str
        CasADi-generated C with one daqp QP (the RTI's ``rti_qp``).
    prefix : str
        Prefix of the static symbols (``P_casadi``).

    Returns
    -------
    str

    Raises
    ------
    RuntimeError
        CasADi's daqp runtime does not look as expected (another CasADi version), or
        the source has more than one daqp QP (the arrays are sized for one).
    """
    sizes = re.findall(r"/\* \w+:\(h\[(\d+)x(\d+)\],g\[\d+\],a\[(\d+)x(\d+)\],[^\n]*\*/\n"
                       r"static int casadi_f\d+\([^\n]*\n  struct casadi_daqp_data\* d=", source)
    if len(sizes) != 1 or source.count(_DAQP_SETUP) != 1 or source.count(_DAQP_FREE) != 1:
        raise RuntimeError("generated C: CasADi's daqp call is not the one "
                           "static_daqp_workspace knows (one QP, setup_daqp ... free_daqp_ldp)")
    n, n_cols, rows, a_cols = map(int, sizes[0])
    if n != n_cols or (rows and a_cols != n):
        raise RuntimeError(f"generated C: unexpected daqp QP sizes {sizes[0]}")
    definition = re.search(r"^int casadi_daqp_solve\(", source, flags=re.MULTILINE)
    if definition is None:
        raise RuntimeError("generated C: casadi_daqp_solve not found")
    source = (source[:definition.start()] + daqp_static_text(prefix, n, n + rows)
              + source[definition.start():])
    source = source.replace(_DAQP_SETUP, f"  flag = {prefix}_daqp_setup_static("
                            "&d->daqp,&d->work,&(d->res.setup_time)); /* sma-casadi: "
                            "static workspace */\n")
    return source.replace(_DAQP_FREE, "  d->work.settings = 0;\n  /* sma-casadi: the "
                          "workspace is static, nothing to free */\n")

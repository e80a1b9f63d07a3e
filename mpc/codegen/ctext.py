"""The hand-written C around CasADi's: API header and source, harness, Makefiles.

The text lives in ``templates/`` as real C and make files (read with
:mod:`importlib.resources`) with ``string.Template`` placeholders ``${name}``; this
module only computes the values that go into them. In the make templates ``$$``
stands for make's own ``$``.
"""

from __future__ import annotations

from functools import cache
from importlib.resources import files
from string import Template

import casadi as ca
import numpy as np

from sma_casadi.compile import LIBM_GAPS, libm_gap_source

from .build import EXTERNAL_LIBRARIES, casadi_package_dir
from .spec import CControllerSpec

__all__ = ["c_number", "header_text", "source_text", "harness_text", "makefile_rule_text",
           "makefile_text", "libm_extra_text", "daqp_static_text", "LIBM_GAPS"]



@cache
def _template(name: str) -> Template:
    return Template(files(__package__).joinpath("templates", name).read_text(encoding="utf-8"))


def _fill(template: str, /, **values) -> str:
    return _template(template).substitute(values)


def c_number(value) -> str:
    """A C literal for ``value``: integers stay integers, floats always show a ``.`` or ``e``.

    Parameters
    ----------
    value : int or float

    Returns
    -------
    str
        ``repr`` of the value, so that C reads back the same double.
    """
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(int(value))
    text = repr(float(value))
    return text if any(c in text for c in ".en") else text + ".0"


def _allocation_doc(libraries, static_qp_workspace: bool = True) -> str:
    if "daqp" in libraries and static_qp_workspace:
        return ("No dynamic allocation, the daqp QP solver included: its workspace is\n"
                " * in static arrays of P_casadi.c (see docs/codegen.md).")
    if "daqp" in libraries:
        return ("No dynamic allocation in this code, but the daqp QP solver it links\n"
                " * (setup_daqp / free_daqp_workspace) mallocs its workspace in every step and\n"
                " * frees it before the step returns: see docs/codegen.md.")
    return "No dynamic allocation."


def _names(spec: CControllerSpec, prefix: str) -> dict:
    """Placeholders every API template shares."""
    upper = prefix.upper()
    reference_arg = ("double reference" if spec.preview == 1
                     else f"const double reference[{upper}_PREVIEW]")
    # aligns the continuation line of P_step's parameters under the first one
    return {"prefix": prefix, "PREFIX": upper, "reference_arg": reference_arg,
            "indent": " " * (len(prefix) + 13)}


def header_text(spec: CControllerSpec, prefix: str, libraries=(),
                static_qp_workspace: bool = True) -> str:
    """``P.h``: the documented API, the baked-in constants and the memory struct.

    Parameters
    ----------
    spec : CControllerSpec
    prefix : str
        The C prefix ``P``.
    libraries : sequence of str
        External libraries the generated code links (they change the allocation note).
    static_qp_workspace : bool
        Whether daqp's workspace is static (:func:`mpc.codegen.patch.static_daqp_workspace`).

    Returns
    -------
    str
    """
    upper = prefix.upper()
    defines = "\n".join(f"/** {doc} */\n#define {upper}_{name} {c_number(value)}"
                        for name, (value, doc) in spec.constants.items())
    for name, (values, doc) in spec.arrays.items():
        items = ", ".join(c_number(v) for v in values)  # int arrays stay int
        defines += f"\n/** {doc} (an initialiser) */\n#define {upper}_{name} {{{items}}}"
    inner = ("    double inner_reference;      /**< temperature reference of the last step "
             "[°C] */\n" if spec.has_inner_reference else "")
    return _fill("header.h", **_names(spec, prefix), description=spec.description,
                 kind=spec.kind, casadi_version=ca.__version__,
                 measurement_doc=spec.measurement_doc, reference_doc=spec.reference_doc,
                 allocation_doc=_allocation_doc(libraries, static_qp_workspace), defines=defines,
                 n_memory=spec.n_memory, n_measurement=spec.n_measurement,
                 preview=spec.preview, memory_doc=spec.memory_doc, inner_field=inner,
                 init_doc=f": {spec.init_doc}" if spec.init_doc else "")


def source_text(spec: CControllerSpec, prefix: str) -> str:
    """``P.c``: the API implemented on CasADi's ``P_casadi_init`` and ``P_casadi_step``.

    Parameters
    ----------
    spec : CControllerSpec
    prefix : str

    Returns
    -------
    str
    """
    upper = prefix.upper()
    inner = spec.has_inner_reference
    reference_copy = ("    in_reference[0] = reference;" if spec.preview == 1 else
                      f"    for (i = 0; i < {upper}_PREVIEW; ++i) in_reference[i] = reference[i];")
    return _fill("source.c", **_names(spec, prefix), casadi=f"{prefix}_casadi",
                 reference_copy=reference_copy,
                 inner_decl="    casadi_real out_inner = 0;\n" if inner else "",
                 inner_res="    res[2] = &out_inner;\n" if inner else "",
                 inner_store="    memory->inner_reference = out_inner;\n" if inner else "",
                 inner_init="    memory->inner_reference = 0.0;\n" if inner else "")


def harness_text(spec: CControllerSpec, prefix: str) -> str:
    """``P_harness.c``: the example program that replays a trajectory file.

    Parameters
    ----------
    spec : CControllerSpec
    prefix : str

    Returns
    -------
    str
    """
    return _fill("harness.c", prefix=prefix, PREFIX=prefix.upper(),
                 last_measurement=spec.n_measurement - 1, last_reference=spec.preview - 1,
                 reference="row[2]" if spec.preview == 1 else "row + 2")


def makefile_rule_text(prefix: str, libraries=()) -> str:
    """``P.mk``: the make rule of one controller's harness.

    Parameters
    ----------
    prefix : str
    libraries : sequence of str
        Keys of :data:`~mpc.codegen.build.EXTERNAL_LIBRARIES` to compile and link with.

    Returns
    -------
    str
    """
    needs = (f"# needs {', '.join(libraries)} (headers and static library from CASADI_DIR)\n"
             if libraries else "")
    return _fill("rule.mk", prefix=prefix, needs=needs,
                 sources=f"{prefix}_harness.c {prefix}.c {prefix}_casadi.c",
                 includes="".join(f" -I$(CASADI_DIR)/{EXTERNAL_LIBRARIES[n][1]}"
                                  for n in libraries),
                 links="".join(f" $(CASADI_DIR)/{EXTERNAL_LIBRARIES[n][2]}" for n in libraries))


def makefile_text() -> str:
    """``Makefile``: includes every ``*.mk`` of the directory; knows where casadi is.

    Returns
    -------
    str
    """
    return _fill("Makefile", casadi_dir=casadi_package_dir())


def libm_extra_text(name: str, missing) -> str:
    """``<name>_libm_extra.h``: C versions of the ``missing`` functions of
    :data:`sma_casadi.compile.LIBM_GAPS` (the same text the JIT includes).

    Parameters
    ----------
    name : str
        The CasADi file's name (``P_casadi``).
    missing : sequence of str
        Names in :data:`sma_casadi.compile.LIBM_GAPS`.

    Returns
    -------
    str
    """
    return _fill("libm_extra.h", name=name, missing=", ".join(missing),
                 guard=f"{name.upper()}_LIBM_EXTRA_H",
                 body="\n".join(libm_gap_source(f) for f in missing))


def daqp_static_text(prefix: str, n: int, m: int) -> str:
    """The static-workspace replacement of daqp's ``setup_daqp`` for one QP size.

    Parameters
    ----------
    prefix : str
        Prefix of its static symbols (``P_casadi``).
    n, m : int
        QP variables and constraints (simple bounds included: ``m = n + rows of A``).

    Returns
    -------
    str
        C text defining ``<prefix>_daqp_setup_static`` (``templates/daqp_static.c``).
    """
    return _fill("daqp_static.c", prefix=prefix, PREFIX=prefix.upper(), n=int(n), m=int(m),
                 casadi_version=ca.__version__)

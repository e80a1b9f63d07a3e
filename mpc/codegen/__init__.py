"""C code generation of the controllers for embedded targets (``sma-casadi codegen``).

CasADi generates the arithmetic from the very CasADi ``Function`` the Python
controllers run (so the C and the Python controller cannot drift apart); this
package wraps it in a small hand-written, documented C API and an example
harness. For a symbol prefix ``P`` (default ``sma_<controller>``) the output
directory holds:

``P_casadi.c``, ``P_casadi.h``
    CasADi-generated: ``P_casadi_step`` (memory, measurement, reference) ->
    (voltage, memory_next[, inner_reference]) and ``P_casadi_init`` (measurement)
    -> memory, with gains and limits baked in as constants.
``P.h``, ``P.c``
    The API to call from firmware: ``P_memory``, ``P_init(&memory, measurement)``,
    ``P_step(&memory, measurement, reference) -> voltage``. Static work arrays, no
    dynamic allocation; PID and cascade need nothing beyond libm, the NMPC links the
    daqp QP solver (:data:`EXTERNAL_LIBRARIES`), its workspace in static arrays
    (:func:`~mpc.codegen.patch.static_daqp_workspace`): no allocation in the step.
``P_harness.c``, ``P.mk``, ``Makefile``
    An example program (``make`` builds ``P_harness``) that reads a trajectory of
    measurements and references, prints the voltages and optionally times the steps.

The generic entry point is :func:`generate_c_code` on a :class:`CControllerSpec`;
:func:`controller_spec` builds one from a PID or cascade controller,
:func:`nmpc_spec` from an NMPC, and :func:`generate_controller_code` does what the
command line does. :func:`build_harness` and :func:`run_harness` compile and run the
result (tests and ``benchmarks/codegen_speed.py``).

The package, by job:

``spec``
    :class:`CControllerSpec` and :func:`controller_spec` (PID, cascade).
``nmpc_spec``
    :func:`nmpc_spec`: the NMPC's RTI or SQP step, its fallback and node layout.
``ctext``, ``templates/``
    The hand-written C (API header and source, harness, Makefiles) as template files.
``patch``
    CasADi's generated C and the text patches it needs (each explained there).
``build``
    Compiler (:func:`sma_casadi.compile.find_c_compiler`), libraries, harness build and run.
``replay``
    :func:`record_nmpc_run`: a Python NMPC run recorded for a C replay.
``generate``
    :func:`generate_c_code`, :func:`generate_controller_code`: writing the files.
"""

from __future__ import annotations

from .build import (
    EXTERNAL_LIBRARIES,
    HarnessRun,
    build_harness,
    casadi_package_dir,
    find_c_compiler,
    library_flags,
    run_harness,
    write_harness_input,
)
from .errors import CodegenError, CompilerError
from .generate import CodegenSettings, GeneratedCode, generate_c_code, generate_controller_code
from .nmpc_spec import NMPC_VARIANTS, nmpc_spec
from .replay import NMPCReplay, record_nmpc_run
from .spec import CONTROLLER_KINDS, CControllerSpec, controller_spec

__all__ = ["CodegenSettings", "CControllerSpec", "GeneratedCode", "HarnessRun", "CompilerError",
           "CodegenError", "controller_spec", "nmpc_spec", "generate_c_code",
           "generate_controller_code", "find_c_compiler", "build_harness", "run_harness",
           "write_harness_input", "casadi_package_dir", "library_flags", "CONTROLLER_KINDS",
           "NMPC_VARIANTS", "EXTERNAL_LIBRARIES", "NMPCReplay", "record_nmpc_run"]

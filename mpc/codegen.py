"""C code generation of the controllers for embedded targets (``sma-casadi codegen``).

CasADi generates the arithmetic from the very CasADi ``Function`` the Python
controllers run (so the C and the Python controller cannot drift apart); this
module wraps it in a small hand-written, documented C API and an example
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
    daqp QP solver (:data:`EXTERNAL_LIBRARIES`; daqp itself mallocs in each step).
``P_harness.c``, ``P.mk``, ``Makefile``
    An example program (``make`` builds ``P_harness``) that reads a trajectory of
    measurements and references, prints the voltages and optionally times the steps.

The generic entry point is :func:`generate_c_code` on a :class:`CControllerSpec`;
:func:`controller_spec` builds one from a PID or cascade controller,
:func:`nmpc_spec` from an NMPC, and :func:`generate_controller_code` does what the
command line does. :func:`build_harness` and :func:`run_harness` compile and run the
result (tests and ``benchmarks/codegen_speed.py``).
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from sma_casadi.controllers import (
    CascadePIDController,
    ControllerLimits,
    PIDController,
    SymbolicController,
)
from sma_casadi.data import atomic_write_text
from sma_casadi.errors import InputError

__all__ = ["CodegenSettings", "CControllerSpec", "GeneratedCode", "HarnessRun", "CompilerError",
           "controller_spec", "nmpc_spec", "generate_c_code", "generate_controller_code",
           "find_c_compiler", "build_harness", "run_harness", "write_harness_input",
           "casadi_package_dir", "library_flags", "CONTROLLER_KINDS", "NMPC_VARIANTS",
           "EXTERNAL_LIBRARIES", "NMPCReplay", "record_nmpc_run"]

CONTROLLER_KINDS = ("pid", "cascade", "nmpc")
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class CompilerError(RuntimeError):
    """The C compiler or the compiled harness failed; the message holds its output."""


@dataclass(frozen=True)
class CodegenSettings:
    """How the C code is generated.

    Parameters
    ----------
    prefix : str or None
        C symbol and file prefix ``P`` (``P_step``, ``P.h``, …); None: ``sma_<controller>``.
        Must be a C identifier.
    real_type : {"double", "float"}
        Floating-point type of CasADi's internal arithmetic (``casadi_real``); the API
        always takes and returns ``double``. ``float`` suits microcontrollers with a
        single-precision FPU, at the cost of ~1e-7 relative rounding.
    harness : bool
        Also write the example harness, ``P.mk`` and the ``Makefile``.
    """

    prefix: str | None = None
    real_type: str = "double"
    harness: bool = True


@dataclass(frozen=True)
class CControllerSpec:
    """What to generate: the CasADi functions and how the C API describes them.

    Parameters
    ----------
    kind : str
        ``pid``, ``cascade`` or ``nmpc`` (goes into the generated comments).
    step : casadi.Function
        ``(memory[n], measurement[m], reference[preview]) -> (voltage, memory_next[n])``,
        optionally a third output ``inner_reference`` (scalar).
    init : casadi.Function
        ``(measurement[m]) -> memory[n]``: the memory at start-up.
    description : str
        One line: what the controller is.
    measurement_doc : str
        What the measurement vector holds, with units.
    memory_doc : str
        What the memory vector holds.
    reference_doc : str
        What the reference holds, with units.
    constants : dict of str to (float, str)
        Baked-in values, exported as ``#define P_<NAME>`` with their description.
    init_doc : str
        How the start-up memory is chosen (one line).
    arrays : dict of str to (sequence of float, str)
        Baked-in vectors, exported as initialiser macros ``#define P_<NAME> {a, b, …}``.
    nonfatal_calls : tuple of str
        Names of functions called inside ``step`` (QP solvers built with
        ``error_on_fail=False``) whose failure flag must not abort the generated step:
        CasADi's C returns an error at once, where the Python call carries on with
        the solver's output and lets the controller's own check decide.
    """

    kind: str
    step: ca.Function
    init: ca.Function
    description: str
    measurement_doc: str
    memory_doc: str
    reference_doc: str
    constants: dict = field(default_factory=dict)
    init_doc: str = ""
    arrays: dict = field(default_factory=dict)
    nonfatal_calls: tuple = ()

    @property
    def n_memory(self) -> int:
        """Length of the memory vector."""
        return self.step.size1_in(0)

    @property
    def n_measurement(self) -> int:
        """Length of the measurement vector."""
        return self.step.size1_in(1)

    @property
    def preview(self) -> int:
        """Number of reference samples per step (1: a scalar reference)."""
        return self.step.size1_in(2)

    @property
    def has_inner_reference(self) -> bool:
        """Whether the step also returns an inner (temperature) reference."""
        return self.step.n_out() > 2


def _affine_init(initial_memory, n_measurement: int, name: str) -> ca.Function:
    """``initial_memory`` (a numeric Python function) as a CasADi function.

    Start-up rules in this project are affine in the first measurement (constants
    and copies of it); the map is read off at 0 and the unit vectors, checked at
    another point, and rebuilt exactly, so no start-up logic is written twice.
    """
    base = np.asarray(initial_memory(np.zeros(n_measurement)), dtype=float).ravel()
    columns = [np.asarray(initial_memory(e), dtype=float).ravel() - base
               for e in np.eye(n_measurement)]
    matrix = np.column_stack(columns)
    probe = np.linspace(1.3, 47.9, n_measurement)
    expected = np.asarray(initial_memory(probe), dtype=float).ravel()
    if not np.allclose(expected, base + matrix @ probe, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{name}: the initial memory is not affine in the measurement; "
                         "give the spec an explicit init function")
    measurement = ca.SX.sym("measurement", n_measurement)
    memory = ca.DM(base) + ca.mtimes(ca.sparsify(ca.DM(matrix)), measurement)
    return ca.Function(name, [measurement], [memory], ["measurement"], ["memory"])


def controller_spec(controller: SymbolicController) -> CControllerSpec:
    """Spec of a PID or cascade controller, its gains and limits baked in.

    The step is the controller's own ``step_function`` called with the gains as
    constants (CasADi inlines it and folds the constants); nothing is re-derived.

    Parameters
    ----------
    controller : PIDController or CascadePIDController

    Returns
    -------
    CControllerSpec
    """
    if not isinstance(controller, PIDController | CascadePIDController):
        raise TypeError(f"expected a PIDController or CascadePIDController, got "
                        f"{type(controller).__name__}")
    if controller.limits.smoothing != 0:
        raise ValueError("code generation is for the exact controller: limits.smoothing must be 0")
    f = controller.step_function
    memory = ca.SX.sym("memory", f.size1_in(0))
    measurement = ca.SX.sym("measurement", f.size1_in(1))
    reference = ca.SX.sym("reference")
    voltage, memory_next, inner = f(memory, measurement, reference, controller.gain_vector)
    lim = controller.limits
    constants = {"SAMPLE_TIME_S": (lim.sample_time, "controller period [s]"),
                 "VMAX_V": (lim.vmax, "output saturation: voltage in [0, VMAX_V] [V]"),
                 "DERIVATIVE_FILTER_S": (lim.derivative_filter,
                                         "time constant of the derivative filter [s]")}
    if isinstance(controller, CascadePIDController):
        outputs = [voltage, memory_next, inner]
        out_names = ["voltage", "memory_next", "inner_reference"]
        constants["TMAX_C"] = (lim.tmax, "upper limit of the temperature reference [°C]")
        constants["AMBIENT_C"] = (lim.ambient_temperature,
                                  "lower limit of the temperature reference [°C]")
        for loop, gains in (("OUTER", controller.gains.outer), ("INNER", controller.gains.inner)):
            for key, value in gains.to_dict().items():
                constants[f"{loop}_{key.upper()}"] = (value, f"{loop.lower()} loop {key}")
        description = ("cascade PID: position error [mm] -> temperature reference [°C] -> "
                       "voltage [V]")
        memory_doc = ("[outer integral, outer filtered derivative, previous position_mm, "
                      "inner integral, inner filtered derivative, previous temperature_C]")
    else:
        outputs, out_names = [voltage, memory_next], ["voltage", "memory_next"]
        for key, value in controller.gains.to_dict().items():
            constants[key.upper()] = (value, f"gain {key}")
        description = "PID: position error [mm] -> voltage [V]"
        memory_doc = "[integral, filtered derivative, previous position_mm]"
    step = ca.Function("step", [memory, measurement, reference], outputs,
                       ["memory", "measurement", "reference"], out_names)
    init = _affine_init(controller.initial_memory, f.size1_in(1), "init")
    return CControllerSpec(
        kind=controller.name, step=step, init=init, description=description,
        measurement_doc="[position_mm, temperature_C] (the PID ignores the temperature)"
        if controller.name == "pid" else "[position_mm, temperature_C]",
        memory_doc=memory_doc, reference_doc="position reference [mm] for this sample",
        constants=constants,
        init_doc="integral 0, previous position = this one (no derivative kick)"
        if controller.name == "pid" else "outer integral at ambient (no heating), inner at 0, "
        "previous measurements = this one (no derivative kick)")


NMPC_VARIANTS = ("rti", "sqp")


def nmpc_spec(nmpc, variant: str = "rti") -> CControllerSpec:
    """Spec of an NMPC from :mod:`mpc.nmpc`, its solver generated as C by CasADi.

    ``variant="rti"`` (the default, what ``NMPCSettings(solver="rti")`` runs in Python):
    the step is ``nmpc.step_function`` (:func:`mpc.rti.rti_step_function`: simulate,
    linearise, condense, one ``daqp`` QP, line search, shift) followed by the
    fallback of :class:`mpc.nmpc.NMPCController` (a QP whose residual exceeds
    :data:`mpc.rti.QP_RESIDUAL_TOLERANCE`, or a non-finite solution, applies the
    shifted previous plan), so the C is the Python default controller's arithmetic.
    ``variant="sqp"``: the older ``nmpc.codegen_function()`` (``sqpmethod`` + ``qrqp``,
    ``settings.max_iter`` iterations, no fallback), self-contained C.

    Either is fed with the state the NMPC derives from the sensors (T measured,
    ξ = 1 − position / stroke, clipped inside the function), so that the C API takes
    the same ``[position_mm, temperature_C]`` as the PIDs. The memory is the solver's
    warm start.

    Parameters
    ----------
    nmpc : mpc.nmpc.NMPC
        Provides ``step_function`` (rti; build it with ``compile_stages=False``: the
        compiled stages are external binaries CasADi cannot generate as C) or
        ``codegen_function()`` (sqp), ``initial_warm_start(state)``, ``shift_matrices``
        and ``params.stroke``.
    variant : {"rti", "sqp"}

    Returns
    -------
    CControllerSpec
    """
    if variant not in NMPC_VARIANTS:
        raise InputError(f"nmpc variant {variant!r}: expected one of {', '.join(NMPC_VARIANTS)}")
    stroke_mm = 1e3 * nmpc.params.stroke
    if variant == "rti":
        step, nonfatal = _rti_step(nmpc, stroke_mm), ("rti_qp",)
        description = "NMPC real-time iteration (CasADi, daqp QP), generated as C"
        memory_doc = "warm start [w, lam_x, lam_g, u_previous] of the next sample"
    else:
        step, nonfatal = _sqp_step(nmpc, stroke_mm), ()
        description = "NMPC (CasADi sqpmethod + qrqp, generated as C)"
        memory_doc = "solver warm start [w, lam_x, lam_g, u_previous], shifted"
    horizon = step.size1_in(2)
    warm_of_state = _affine_init(nmpc.initial_warm_start, 2, "warm_of_state")
    sensors = ca.SX.sym("measurement", 2)
    clipped = ca.vertcat(sensors[1], ca.fmin(ca.fmax(1.0 - sensors[0] / stroke_mm, 0), 1))
    init = ca.Function("init", [sensors], [warm_of_state(clipped)], ["measurement"], ["memory"])
    node_times = np.asarray(getattr(nmpc, "node_times", nmpc.interval * np.arange(horizon)),
                            dtype=float)
    constants = {"HORIZON_NODES": (int(horizon), "reference values per step (N + 1 nodes)"),
                 "STROKE_MM": (stroke_mm, "stroke: xi = 1 - position / stroke")}
    arrays = {"NODE_TIMES_S": (node_times, "times of the reference nodes after now [s]")}
    if hasattr(nmpc, "node_samples") and hasattr(nmpc, "preview_length"):
        # NMPC.node_reference: node j gets the mean of the per-sample reference over
        # samples node_samples[j] ± half_width[j] (clipped to the preview).
        steps = np.diff(nmpc.node_samples)
        arrays["NODE_SAMPLES"] = (np.asarray(nmpc.node_samples, dtype=int),
                                  "sample index of each node in the per-sample preview")
        arrays["NODE_HALF_WIDTHS"] = (np.concatenate([[0], steps // 2]).astype(int),
                                      "node j's reference is the mean of the preview over "
                                      "samples NODE_SAMPLES[j] +- NODE_HALF_WIDTHS[j]")
        constants["PREVIEW_SAMPLES"] = (int(nmpc.preview_length),
                                        "per-sample preview the node means are taken from")
    for name, value, doc in _nmpc_constants(nmpc):
        constants[name] = (value, doc)
    node_doc = ("the mean of the position reference [mm] around each of the "
                f"{horizon} node times t + NODE_TIMES_S (as NMPC.node_reference)"
                if "NODE_SAMPLES" in arrays else
                f"position reference [mm] at the {horizon} node times t + NODE_TIMES_S")
    return CControllerSpec(
        kind="nmpc", step=step, init=init, description=description,
        measurement_doc="[position_mm, temperature_C]", memory_doc=memory_doc,
        reference_doc=node_doc, constants=constants, arrays=arrays,
        init_doc="the state held over the horizon at zero power, zero multipliers",
        nonfatal_calls=nonfatal)


def _measured_state(measurement, stroke_mm):
    # As NMPC.model_state: the position sensor is a direct measurement of ξ (the
    # step functions clip ξ to [0, 1] themselves).
    return ca.vertcat(measurement[1], 1.0 - measurement[0] / stroke_mm)


def _rti_step(nmpc, stroke_mm) -> ca.Function:
    """``nmpc.step_function`` and NMPCController's fallback, in the wrapper's layout."""
    from mpc.rti import QP_RESIDUAL_TOLERANCE

    if getattr(nmpc.settings, "compile_stages", False):
        # Compiled stages are calls into a shared library: CasADi would generate C that
        # declares them extern, and no firmware could link it.
        raise ValueError("nmpc code generation: build the NMPC with "
                         "NMPCSettings(compile_stages=False)")
    f = nmpc.step_function
    measurement = ca.MX.sym("measurement", 2)
    reference = ca.MX.sym("reference", f.size1_in(1))
    warm = ca.MX.sym("warm", f.size1_in(2))
    voltage, warm_next, solution, qp_residual, _ = f(_measured_state(measurement, stroke_mm),
                                                     reference, warm)
    # NMPC._solve_rti: success = a finite solution and a small QP residual (NaN fails).
    total = ca.sum1(solution)
    success = ca.logic_and(total - total == 0, qp_residual <= QP_RESIDUAL_TOLERANCE)
    # NMPCController.step on a failure: apply the shifted previous plan's first input.
    vmax = nmpc.limits.vmax
    n_w, n_g = nmpc.n_w, nmpc.n_g
    u_kept = ca.fmin(ca.fmax(warm[int(nmpc._iu[0])], 0), 1)
    voltage_kept = vmax * ca.sqrt(u_kept)
    mw, mg = (ca.sparsify(ca.DM(m)) for m in nmpc.shift_matrices)
    warm_kept = ca.vertcat(ca.mtimes(mw, warm[:n_w]), ca.mtimes(mw, warm[n_w:2 * n_w]),
                           ca.mtimes(mg, warm[2 * n_w:2 * n_w + n_g]),
                           (voltage_kept / vmax) ** 2)
    return ca.Function("step", [warm, measurement, reference], [
        ca.if_else(success, voltage, voltage_kept),
        ca.if_else(success, ca.densify(warm_next), ca.densify(warm_kept))],
        ["memory", "measurement", "reference"], ["voltage", "memory_next"])


def _sqp_step(nmpc, stroke_mm) -> ca.Function:
    """``nmpc.codegen_function()`` (sqpmethod + qrqp) in the wrapper's layout."""
    f = nmpc.codegen_function()
    measurement = ca.MX.sym("measurement", 2)
    reference = ca.MX.sym("reference", f.size1_in(1))
    warm = ca.MX.sym("warm", f.size1_in(2))
    voltage, warm_next = f(_measured_state(measurement, stroke_mm), reference, warm)[:2]
    # Reordered to the uniform (memory, measurement, reference) layout of the C wrapper.
    return ca.Function("step", [warm, measurement, reference], [voltage, warm_next],
                       ["memory", "measurement", "reference"], ["voltage", "memory_next"])


def _nmpc_constants(nmpc):
    limits = getattr(nmpc, "limits", None)
    if isinstance(limits, ControllerLimits):
        yield "SAMPLE_TIME_S", limits.sample_time, "controller period [s]"
        yield "VMAX_V", limits.vmax, "voltage limit [V]"
        yield "TMAX_C", limits.tmax, "temperature limit [°C]"


# --------------------------------------------------------------------------- C text


def _c_number(value) -> str:
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return str(int(value))
    text = repr(float(value))
    return text if any(c in text for c in ".en") else text + ".0"


def _allocation_doc(libraries) -> str:
    if "daqp" in libraries:
        return ("No dynamic allocation in this code, but the daqp QP solver it links\n"
                " * (setup_daqp / free_daqp_workspace) mallocs its workspace in every step and\n"
                " * frees it before the step returns: see docs/codegen.md.")
    return "No dynamic allocation."


def _header(spec: CControllerSpec, prefix: str, libraries=()) -> str:
    p, P = prefix, prefix.upper()
    reference_arg = ("double reference" if spec.preview == 1
                     else f"const double reference[{P}_PREVIEW]")
    defines = "\n".join(f"/** {doc} */\n#define {P}_{name} {_c_number(value)}"
                        for name, (value, doc) in spec.constants.items())
    for name, (values, doc) in spec.arrays.items():
        items = ", ".join(_c_number(v) for v in values)  # int arrays stay int
        defines += f"\n/** {doc} (an initialiser) */\n#define {P}_{name} {{{items}}}"
    init_doc = f": {spec.init_doc}" if spec.init_doc else ""
    inner = ("    double inner_reference;      /**< temperature reference of the last step "
             "[°C] */\n" if spec.has_inner_reference else "")
    return f"""/* {p}.h: {spec.description}.
 *
 * Generated by `sma-casadi codegen --controller {spec.kind}` (CasADi {ca.__version__}); the
 * arithmetic is in {p}_casadi.c, generated by CasADi from the same Function the
 * Python controller runs. Gains and limits are baked in (see the defines below).
 *
 * Use:
 *     {p}_memory memory;
 *     {p}_init(&memory, first_measurement);   once, with the first sample
 *     every sample:  voltage = {p}_step(&memory, measurement, reference);
 *
 * measurement: {spec.measurement_doc}
 * reference:   {spec.reference_doc}
 * returns:     the voltage [V] to hold until the next sample.
 *
 * {_allocation_doc(libraries)} {p}.c keeps CasADi's scratch arrays as static storage, so
 * {p}_step and {p}_init are not reentrant: call them from one context only (one
 * interrupt level or thread). Several controllers may share it one after the other:
 * all the state is in the {p}_memory you pass.
 */
#ifndef {P}_H
#define {P}_H

#ifdef __cplusplus
extern "C" {{
#endif

{defines}
/** Length of the controller memory */
#define {P}_N_MEMORY {spec.n_memory}
/** Length of the measurement vector */
#define {P}_N_MEASUREMENT {spec.n_measurement}
/** Reference samples per step */
#define {P}_PREVIEW {spec.preview}

/** Everything the controller carries from one sample to the next. */
typedef struct {{
    double memory[{P}_N_MEMORY];  /**< {spec.memory_doc} */
{inner}    int status;                  /**< 0: last call fine; else CasADi's error code */
}} {p}_memory;

/** Initialise the memory from the first measurement{init_doc}. */
void {p}_init({p}_memory *memory, const double measurement[{P}_N_MEASUREMENT]);

/** One controller step: the voltage [V] to apply until the next sample.
 *
 * On an error of the generated code (status != 0) it returns 0 V, the unpowered
 * and therefore safe output of a heated actuator, and leaves the memory as it was.
 */
double {p}_step({p}_memory *memory, const double measurement[{P}_N_MEASUREMENT],
{" " * (len(p) + 13)}{reference_arg});

#ifdef __cplusplus
}} /* extern "C" */
#endif

#endif /* {P}_H */
"""


def _source(spec: CControllerSpec, prefix: str) -> str:
    p, P = prefix, prefix.upper()
    c = f"{p}_casadi"
    reference_arg = ("double reference" if spec.preview == 1
                     else f"const double reference[{P}_PREVIEW]")
    reference_copy = ("    in_reference[0] = reference;" if spec.preview == 1 else
                      f"    for (i = 0; i < {P}_PREVIEW; ++i) in_reference[i] = reference[i];")
    inner_decl = "    casadi_real out_inner = 0;\n" if spec.has_inner_reference else ""
    inner_res = "    res[2] = &out_inner;\n" if spec.has_inner_reference else ""
    inner_store = ("    memory->inner_reference = out_inner;\n"
                   if spec.has_inner_reference else "")
    inner_init = ("    memory->inner_reference = 0.0;\n" if spec.has_inner_reference else "")
    return f"""/* {p}.c: the C API of {p}.h around the CasADi-generated {c}.c. */
#include "{p}.h"
#include "{c}.h"

#define {P}_MAX(a, b) ((a) > (b) ? (a) : (b))
/* +1: C has no zero-length arrays. */
#define {P}_SZ_ARG ({P}_MAX({c}_step_SZ_ARG, {c}_init_SZ_ARG) + 1)
#define {P}_SZ_RES ({P}_MAX({c}_step_SZ_RES, {c}_init_SZ_RES) + 1)
#define {P}_SZ_IW ({P}_MAX({c}_step_SZ_IW, {c}_init_SZ_IW) + 1)
#define {P}_SZ_W ({P}_MAX({c}_step_SZ_W, {c}_init_SZ_W) + 1)

/* CasADi's scratch space: static, so no allocation and no stack surprise on a
   microcontroller (and therefore not reentrant, see {p}.h). */
static const casadi_real *arg[{P}_SZ_ARG];
static casadi_real *res[{P}_SZ_RES];
static casadi_int iw[{P}_SZ_IW];
static casadi_real w[{P}_SZ_W];

void {p}_init({p}_memory *memory, const double measurement[{P}_N_MEASUREMENT]) {{
    casadi_real in_measurement[{P}_N_MEASUREMENT], out_memory[{P}_N_MEMORY];
    int i;
    for (i = 0; i < {P}_N_MEASUREMENT; ++i) in_measurement[i] = measurement[i];
    arg[0] = in_measurement;
    res[0] = out_memory;
    memory->status = {c}_init(arg, res, iw, w, 0);
    for (i = 0; i < {P}_N_MEMORY; ++i) memory->memory[i] = out_memory[i];
{inner_init}}}

double {p}_step({p}_memory *memory, const double measurement[{P}_N_MEASUREMENT],
{" " * (len(p) + 13)}{reference_arg}) {{
    casadi_real in_memory[{P}_N_MEMORY], in_measurement[{P}_N_MEASUREMENT];
    casadi_real in_reference[{P}_PREVIEW], out_memory[{P}_N_MEMORY];
    casadi_real out_voltage = 0;
{inner_decl}    int i;
    for (i = 0; i < {P}_N_MEMORY; ++i) in_memory[i] = memory->memory[i];
    for (i = 0; i < {P}_N_MEASUREMENT; ++i) in_measurement[i] = measurement[i];
{reference_copy}
    arg[0] = in_memory;
    arg[1] = in_measurement;
    arg[2] = in_reference;
    res[0] = &out_voltage;
    res[1] = out_memory;
{inner_res}    memory->status = {c}_step(arg, res, iw, w, 0);
    if (memory->status != 0) return 0.0;
    for (i = 0; i < {P}_N_MEMORY; ++i) memory->memory[i] = out_memory[i];
{inner_store}    return out_voltage;
}}
"""


def _harness(spec: CControllerSpec, prefix: str) -> str:
    p, P = prefix, prefix.upper()
    reference = "row[2]" if spec.preview == 1 else "row + 2"
    return f"""/* {p}_harness.c: example use of {p}.h, and the test/benchmark driver.
 *
 * usage: {p}_harness TRAJECTORY.txt [REPEATS]
 *
 * TRAJECTORY.txt: one sample per line, whitespace-separated:
 *     measurement[0..{spec.n_measurement - 1}]  reference[0..{spec.preview - 1}]
 * Initialises the controller with the first measurement, steps through the file and
 * prints one voltage per line (%.17g). With REPEATS > 1 it then replays the whole
 * trajectory REPEATS times and prints "time_per_step_ns <t> steps <n>" to stderr.
 * (The harness reads the file with malloc; the controller itself never allocates.)
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "{p}.h"

#define COLUMNS ({P}_N_MEASUREMENT + {P}_PREVIEW)

static double seconds(void) {{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}

int main(int argc, char **argv) {{
    FILE *file;
    double *rows = NULL, *grown, checksum = 0.0, start;
    size_t n = 0, capacity = 0, k;
    long repeats = argc > 2 ? atol(argv[2]) : 1, r;
    int column;
    {p}_memory memory;

    if (argc < 2) {{
        fprintf(stderr, "usage: %s TRAJECTORY.txt [REPEATS]\\n", argv[0]);
        return 2;
    }}
    file = fopen(argv[1], "r");
    if (!file) {{
        perror(argv[1]);
        return 2;
    }}
    for (;;) {{
        if (n == capacity) {{
            capacity = capacity ? 2 * capacity : 1024;
            grown = realloc(rows, capacity * COLUMNS * sizeof *rows);
            if (!grown) {{
                fprintf(stderr, "out of memory\\n");
                return 2;
            }}
            rows = grown;
        }}
        for (column = 0; column < COLUMNS; ++column)
            if (fscanf(file, "%lf", &rows[n * COLUMNS + column]) != 1) break;
        if (column == 0) break;
        if (column < COLUMNS) {{
            fprintf(stderr, "%s: line %lu: expected %d numbers\\n", argv[1],
                    (unsigned long)(n + 1), COLUMNS);
            return 2;
        }}
        ++n;
    }}
    fclose(file);
    if (n == 0) {{
        fprintf(stderr, "%s: no samples\\n", argv[1]);
        return 2;
    }}

    {p}_init(&memory, rows);
    for (k = 0; k < n; ++k) {{
        const double *row = rows + k * COLUMNS;
        printf("%.17g\\n", {p}_step(&memory, row, {reference}));
        if (memory.status != 0) {{
            fprintf(stderr, "step %lu: status %d\\n", (unsigned long)k, memory.status);
            return 1;
        }}
    }}

    if (repeats > 1) {{
        start = seconds();
        for (r = 0; r < repeats; ++r) {{
            {p}_init(&memory, rows);
            for (k = 0; k < n; ++k) {{
                const double *row = rows + k * COLUMNS;
                checksum += {p}_step(&memory, row, {reference});
            }}
        }}
        fprintf(stderr, "time_per_step_ns %.3f steps %lu checksum %.6g\\n",
                1e9 * (seconds() - start) / ((double)repeats * (double)n),
                (unsigned long)(repeats * n), checksum);
    }}
    free(rows);
    return 0;
}}
"""


def _makefile_rule(prefix: str, libraries=()) -> str:
    p = prefix
    sources = f"{p}_harness.c {p}.c {p}_casadi.c"
    includes = "".join(f" -I$(CASADI_DIR)/{EXTERNAL_LIBRARIES[n][1]}" for n in libraries)
    links = "".join(f" $(CASADI_DIR)/{EXTERNAL_LIBRARIES[n][2]}" for n in libraries)
    needs = (f"# needs {', '.join(libraries)} (headers and static library from CASADI_DIR)\n"
             if libraries else "")
    return (f"# {p}: example harness (see {p}_harness.c)\n{needs}"
            f"all: {p}_harness\n"
            f"{p}_harness: {sources} {p}.h {p}_casadi.h\n"
            f"\t$(CC) $(CFLAGS){includes} -o $@ {sources}{links} -lm\n")


def _makefile() -> str:
    return f"""# Builds the example harness of every controller generated in this directory:
#     make            (or: make CC=arm-none-eabi-gcc CFLAGS=... for the controller sources)
# Each controller P adds its rule in P.mk; the firmware needs P.c, P_casadi.c, -lm and,
# for the NMPC, daqp (its headers and libdaqpstat.a ship in the casadi Python package,
# CASADI_DIR below, written by the generator; override: make CASADI_DIR=...).
CC ?= cc
CFLAGS ?= -O2 -std=c99
CASADI_DIR ?= {casadi_package_dir()}
.PHONY: all
all:
include $(wildcard *.mk)
"""


# --------------------------------------------------------------------------- generation


@dataclass(frozen=True)
class GeneratedCode:
    """Files written by :func:`generate_c_code`.

    Attributes
    ----------
    kind : str
        ``pid``, ``cascade`` or ``nmpc``.
    prefix : str
        The C prefix ``P``.
    directory : Path
    files : dict of str to Path
        By role: ``header``, ``source``, ``casadi_source``, ``casadi_header`` and, with
        the harness, ``harness``, ``makefile_rule``, ``makefile``.
    n_memory, n_measurement, preview : int
        Sizes of the API's vectors.
    constants : dict of str to float
        The baked-in values.
    libraries : tuple of str
        External libraries the generated code calls (keys of :data:`EXTERNAL_LIBRARIES`,
        e.g. ``daqp`` for the NMPC's QP); empty for pid and cascade (libm only).
    """

    kind: str
    prefix: str
    directory: Path
    files: dict
    n_memory: int
    n_measurement: int
    preview: int
    constants: dict
    libraries: tuple = ()

    @property
    def controller_sources(self) -> list[Path]:
        """The C files firmware compiles (``P.c`` and ``P_casadi.c``)."""
        return [self.files["source"], self.files["casadi_source"]]

    @property
    def source_bytes(self) -> int:
        """Size of the controller's C sources and headers [bytes]."""
        return sum(self.files[k].stat().st_size for k in
                   ("header", "source", "casadi_source", "casadi_header", "libm_extra")
                   if k in self.files)

    def summary(self) -> str:
        """One line per file, with sizes."""
        lines = [f"{self.kind}: {self.prefix}_step in {self.directory}"]
        lines += [f"  {path.name:<28} {path.stat().st_size:>9} bytes  ({role})"
                  for role, path in self.files.items()]
        return "\n".join(lines)


def _check_settings(settings: CodegenSettings, kind: str) -> str:
    prefix = settings.prefix or f"sma_{kind}"
    if not _IDENTIFIER.match(prefix):
        raise InputError(f"prefix {prefix!r}: must be a C identifier")
    if settings.real_type not in ("double", "float"):
        raise InputError(f"real type {settings.real_type!r}: expected double or float")
    return prefix


def _renamed(function: ca.Function, name: str) -> ca.Function:
    """The same function under the exported C name (SX stays SX, so it is inlined)."""
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols), function.name_in(),
                       function.name_out())


#: Functions CasADi's generated code may call that the C library lacks, with C
#: implementations that reproduce CasADi's own numerics (so C and Python agree).
_LIBM_GAPS = {
    # casadi/core/calculus.hpp: a rational first guess, polished by two Newton steps
    # except in the lower tail (as CasADi does: its erfinv is not odd there).
    "erfinv": """static double sma_casadi_erfinv(double x) {
    double y, z;
    if (x >= 1) return x == 1 ? INFINITY : NAN;
    if (x <= -1) return x == -1 ? -INFINITY : NAN;
    if (x < -0.7) {
        z = sqrt(-log((1.0 + x) / 2.0));
        return -(((1.641345311 * z + 3.429567803) * z - 1.624906493) * z - 1.970840454)
            / ((1.637067800 * z + 3.543889200) * z + 1.0);
    }
    if (x < 0.7) {
        z = x * x;
        y = x * (((-0.140543331 * z + 0.914624893) * z - 1.645349621) * z + 0.886226899)
            / ((((-0.329097515 * z + 0.012229801) * z + 1.442710462) * z - 2.118377725) * z
               + 1.0);
    } else {
        z = sqrt(-log((1.0 - x) / 2.0));
        y = (((1.641345311 * z + 3.429567803) * z - 1.624906493) * z - 1.970840454)
            / ((1.637067800 * z + 3.543889200) * z + 1.0);
    }
    y = y - (erf(y) - x) / (2.0 / sqrt(3.14159265358979323846) * exp(-y * y));
    y = y - (erf(y) - x) / (2.0 / sqrt(3.14159265358979323846) * exp(-y * y));
    return y;
}
#define erfinv sma_casadi_erfinv
""",
}


def _libm_extra(name: str, missing: list[str]) -> str:
    guard = f"{name.upper()}_LIBM_EXTRA_H"
    body = "\n".join(_LIBM_GAPS[f] for f in missing)
    return (f"/* {name}_libm_extra.h: functions CasADi's code calls that are not in the C\n"
            f" * library ({', '.join(missing)}), as CasADi computes them. */\n"
            f"#ifndef {guard}\n#define {guard}\n#include <math.h>\n\n{body}\n#endif\n")


def _casadi_sources(spec: CControllerSpec, prefix: str, real_type: str) -> dict[str, str]:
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
                source = _nonfatal(source, call)
            return {f"{name}.c": source, f"{name}.h": Path(scratch, f"{name}.h").read_text()}

    texts = generate()
    missing = [f for f in _LIBM_GAPS if re.search(rf"\b{f}\(", texts[f"{name}.c"])]
    if missing:
        texts = generate(f"{name}_libm_extra.h")
        texts[f"{name}_libm_extra.h"] = _libm_extra(name, missing)
    if re.search(r"\b(malloc|calloc|realloc)\(", texts[f"{name}.c"]):
        raise RuntimeError("CasADi generated dynamic allocation: refusing")
    return texts


def _nonfatal(source: str, function_name: str) -> str:
    """``source`` with the failure flag of the calls to ``function_name`` ignored.

    CasADi generates ``flag = f(...); f_release(mid); if (flag) return 1;`` for
    every call, also of a QP solver built with ``error_on_fail=False``, whose Python
    call returns the solver's output regardless (the RTI step then checks the QP
    residual and falls back). The solver has written its outputs before it returns
    the flag, so dropping the early return is that Python behaviour. Refuses (rather
    than generate code that differs from Python) if CasADi's pattern is not found.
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


#: Libraries the CasADi-generated code may call, by name: (the include that reveals
#: it, include directory and static library inside the casadi package, shared fallback).
EXTERNAL_LIBRARIES = {"daqp": ("daqp/api.h", "include", "libdaqpstat.a", "daqp")}


def casadi_package_dir() -> Path:
    """Directory of the installed casadi package (it ships daqp's headers and library)."""
    return Path(ca.__file__).resolve().parent


def _libraries(source: str) -> tuple:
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


def generate_c_code(spec: CControllerSpec, directory, settings: CodegenSettings | None = None
                    ) -> GeneratedCode:
    """Write the C sources, header and (optionally) the harness of a controller.

    Every file is first generated in memory, then written atomically; an existing
    directory keeps its other files (several controllers can share one).

    Parameters
    ----------
    spec : CControllerSpec
        From :func:`controller_spec` or :func:`nmpc_spec`.
    directory : str or Path
        Created if needed.
    settings : CodegenSettings, optional

    Returns
    -------
    GeneratedCode
    """
    settings = settings or CodegenSettings()
    prefix = _check_settings(settings, spec.kind)
    directory = Path(directory)
    texts = _casadi_sources(spec, prefix, settings.real_type)
    libraries = _libraries(texts[f"{prefix}_casadi.c"])
    if "daqp" in libraries and settings.real_type != "double":
        # CasADi hands its casadi_real buffers to daqp as c_float*: with float they
        # are reinterpreted (the step returned 0 V), not converted.
        raise InputError(f"{spec.kind}: real type {settings.real_type!r} needs a daqp built "
                         "with DAQP_SINGLE_PRECISION; the casadi wheel's daqp is double")
    roles = {"casadi_source": f"{prefix}_casadi.c", "casadi_header": f"{prefix}_casadi.h"}
    if f"{prefix}_casadi_libm_extra.h" in texts:
        roles["libm_extra"] = f"{prefix}_casadi_libm_extra.h"
    texts[f"{prefix}.h"] = _header(spec, prefix, libraries)
    texts[f"{prefix}.c"] = _source(spec, prefix)
    roles.update(header=f"{prefix}.h", source=f"{prefix}.c")
    if settings.harness:
        texts[f"{prefix}_harness.c"] = _harness(spec, prefix)
        texts[f"{prefix}.mk"] = _makefile_rule(prefix, libraries)
        texts["Makefile"] = _makefile()
        roles.update(harness=f"{prefix}_harness.c", makefile_rule=f"{prefix}.mk",
                     makefile="Makefile")
    if directory.exists() and not directory.is_dir():
        raise InputError(f"{directory}: exists and is not a directory")
    for filename, text in texts.items():
        atomic_write_text(directory / filename, text)
    return GeneratedCode(kind=spec.kind, prefix=prefix, directory=directory,
                         files={role: directory / name for role, name in roles.items()},
                         n_memory=spec.n_memory, n_measurement=spec.n_measurement,
                         preview=spec.preview,
                         constants={k: v for k, (v, _) in spec.constants.items()},
                         libraries=libraries)


def generate_controller_code(kind: str, directory, model_params=None,
                             limits: ControllerLimits | None = None, gains=None,
                             settings: CodegenSettings | None = None, nmpc_settings=None,
                             nmpc_variant: str = "rti") -> GeneratedCode:
    """What ``sma-casadi codegen`` does: build the controller, then :func:`generate_c_code`.

    Parameters
    ----------
    kind : {"pid", "cascade", "nmpc"}
    directory : str or Path
    model_params : Parameters, optional
        The model the default gains (pid, cascade without ``gains``) or the NMPC are
        designed on.
    limits : ControllerLimits, optional
        Sample time, voltage and temperature limits, baked in.
    gains : PIDGains or CascadeGains, optional
        None: :func:`sma_casadi.tuning_rules.default_gains` on ``model_params``.
    settings : CodegenSettings, optional
    nmpc_settings : mpc.nmpc.NMPCSettings, optional
        For ``nmpc`` only; ``compile_stages`` is turned off (the generated C is the
        same arithmetic as the plain CasADi functions).
    nmpc_variant : {"rti", "sqp"}
        For ``nmpc`` only: see :func:`nmpc_spec`.

    Returns
    -------
    GeneratedCode
    """
    if kind not in CONTROLLER_KINDS:
        raise InputError(f"unknown controller {kind!r}: expected one of "
                         f"{', '.join(CONTROLLER_KINDS)}")
    if kind == "nmpc":
        spec = nmpc_spec(_build_nmpc(model_params, limits, nmpc_settings), nmpc_variant)
        return generate_c_code(spec, directory, settings)
    if gains is None:
        if model_params is None:
            raise InputError(f"{kind}: give gains or the model parameters for the default rule")
        from sma_casadi.tuning_rules import default_gains

        limits = limits or ControllerLimits(ambient_temperature=model_params.ambient_temperature)
        gains = default_gains(kind, model_params, limits)
    controller = (PIDController if kind == "pid" else CascadePIDController)(gains, limits)
    return generate_c_code(controller_spec(controller), directory, settings)


def _build_nmpc(model_params, limits, nmpc_settings):
    try:
        from mpc import nmpc as nmpc_module
    except ModuleNotFoundError as err:
        if err.name not in ("mpc.nmpc", "mpc"):
            raise
        raise InputError("nmpc code generation needs mpc.nmpc, which is not available") from None
    if not hasattr(nmpc_module, "NMPC"):
        raise InputError("nmpc code generation needs mpc.nmpc.NMPC")
    if model_params is None:
        raise InputError("nmpc: the model parameters are needed")
    limits = limits or ControllerLimits(ambient_temperature=model_params.ambient_temperature)
    settings = nmpc_settings if nmpc_settings is not None else nmpc_module.NMPCSettings()
    settings = dataclasses.replace(settings, compile_stages=False)
    try:
        return nmpc_module.NMPC(model_params, limits, settings)
    except ValueError as err:
        raise InputError(f"nmpc: {err}") from None


# --------------------------------------------------------------------------- build and run


def find_c_compiler() -> str | None:
    """The system C compiler: ``$CC`` if set and found, else ``cc``, ``gcc`` or ``clang``."""
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate):
            return shutil.which(candidate)
    return None


def build_harness(code: GeneratedCode, compiler: str | None = None,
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
    CompilerError
        No compiler, or it failed (its output in the message).
    """
    if "harness" not in code.files:
        raise ValueError("generated without the harness")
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
    """

    voltage: np.ndarray
    time_per_step_s: float | None = None
    steps_timed: int = 0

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
        > 1: also time ``repeats`` replays of the trajectory inside the C program.
    timeout : float
        [s].

    Returns
    -------
    HarnessRun
    """
    with tempfile.TemporaryDirectory() as scratch:
        path = write_harness_input(Path(scratch, "trajectory.txt"), measurements, references)
        done = subprocess.run([str(executable), str(path), str(int(repeats))],
                              capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise CompilerError(f"{executable} exited with {done.returncode}: {done.stderr.strip()}")
    voltage = np.array([float(line) for line in done.stdout.split()])
    timed = re.search(r"time_per_step_ns (\S+) steps (\d+)", done.stderr)
    if timed:
        return HarnessRun(voltage, float(timed.group(1)) * 1e-9, int(timed.group(2)))
    return HarnessRun(voltage)


@dataclass
class NMPCReplay:
    """What a Python NMPC controller saw and did in a closed loop, for a C replay.

    Attributes
    ----------
    samples : list of dict
        The measurement dicts given to ``step``.
    previews : list of ndarray
        The per-sample reference previews given to ``step``.
    measurements : ndarray, shape (n, 2)
        ``[position_mm, temperature_C]`` per sample (the C harness's input).
    nodes : ndarray, shape (n, N + 1)
        The node references the controller derived (``NMPC.node_reference``).
    voltages : ndarray
        The controller's voltages.
    failures : int
        Its fallbacks.
    """

    samples: list
    previews: list
    measurements: np.ndarray
    nodes: np.ndarray
    voltages: np.ndarray
    failures: int


def record_nmpc_run(controller, params, reference, duration: float) -> NMPCReplay:
    """Run an ``NMPCController`` on the plant (:func:`~sma_casadi.closedloop.run_closed_loop`)
    and record its inputs and voltages.

    Parameters
    ----------
    controller : mpc.nmpc.NMPCController
    params : Parameters
        The plant.
    reference : callable
        E.g. :class:`~sma_casadi.reference.Sine`.
    duration : float
        [s].

    Returns
    -------
    NMPCReplay
    """
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop

    samples, previews, nodes, voltages = [], [], [], []

    class _Recording:
        name = controller.name
        preview_length = controller.preview_length

        @property
        def failures(self):
            return controller.failures

        def reset(self, sample, time=0.0):
            controller.reset(sample, time)

        def step(self, time, sample, preview):
            voltage = controller.step(time, sample, preview)
            samples.append(dict(sample))
            previews.append(np.array(preview, dtype=float))
            nodes.append(controller.problem.node_reference(preview))
            voltages.append(voltage)
            return voltage

    run_closed_loop(_Recording(), params, reference, ClosedLoopSettings(
        sample_time=controller.problem.limits.sample_time, duration=duration))
    measurements = np.array([[s["position_mm"], s["temperature_C"]] for s in samples])
    return NMPCReplay(samples, previews, measurements, np.array(nodes), np.array(voltages),
                      controller.failures)

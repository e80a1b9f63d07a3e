"""What an NMPC exports to C: its solver step (RTI or SQP), fallback, start-up and node layout.

It reads the NMPC through its public interface only: ``step_function``,
``fallback_step`` (the shifted previous plan after a failed QP, the same CasADi
Function the Python controller applies), ``layout`` and ``settings``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError

from .errors import CodegenError
from .spec import CControllerSpec, affine_init

__all__ = ["NMPC_VARIANTS", "nmpc_spec"]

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

    Raises
    ------
    InputError
        An unknown variant.
    CodegenError
        An NMPC built with compiled stages (rti), the offset-free NMPC, or the
        branch-constrained step.
    """
    if variant not in NMPC_VARIANTS:
        raise InputError(f"nmpc variant {variant!r}: expected one of {', '.join(NMPC_VARIANTS)}")
    if getattr(nmpc.settings, "offset_free", False):
        # Its disturbance estimator runs in Python (mpc.nmpc.disturbance), not in the step.
        raise CodegenError("nmpc code generation: the offset-free NMPC (NMPCSettings("
                           "offset_free=True)) cannot be generated as C yet; use "
                           "offset_free=False")
    if getattr(nmpc.settings, "branch_constraints", "off") != "off":
        # Its second QP (rti_qp_branch) is neither patched to a static workspace nor
        # made non-fatal in the generated step.
        raise CodegenError("nmpc code generation: the branch-constrained step (NMPCSettings("
                           f"branch_constraints={nmpc.settings.branch_constraints!r})) cannot "
                           "be generated as C yet; use branch_constraints='off'")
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
    warm_of_state = affine_init(nmpc.initial_warm_start, 2, "warm_of_state")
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
        raise CodegenError("nmpc code generation: build the NMPC with "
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
    # NMPCController's fallback (the shifted previous plan), the same Function, inlined.
    voltage_kept, warm_kept = nmpc.fallback_step.call([warm], True, False)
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

"""What a PID or cascade controller exports to C: its step, start-up and documentation.

A :class:`CControllerSpec` is the generic description the generator works from; this
module builds it for the PID and cascade controllers of :mod:`sma_casadi.controllers`
(:mod:`mpc.codegen.nmpc_spec` does the NMPC).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from sma_casadi.controllers import CascadePIDController, PIDController, SymbolicController

from .errors import CodegenError

__all__ = ["CONTROLLER_KINDS", "CControllerSpec", "affine_init", "controller_spec"]

CONTROLLER_KINDS = ("pid", "cascade", "nmpc")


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


def affine_init(initial_memory, n_measurement: int, name: str) -> ca.Function:
    """``initial_memory`` (a numeric Python function) as a CasADi function.

    Start-up rules in this project are affine in the first measurement (constants
    and copies of it); the map is read off at 0 and the unit vectors, checked at
    another point, and rebuilt exactly, so no start-up logic is written twice.

    Parameters
    ----------
    initial_memory : callable
        ``measurement (ndarray, n_measurement) -> memory (array_like)``.
    n_measurement : int
        Length of the measurement vector.
    name : str
        Name of the CasADi function (and of the rule in the error message).

    Returns
    -------
    casadi.Function
        ``(measurement) -> memory``.

    Raises
    ------
    CodegenError
        The rule is not affine in the measurement.
    """
    base = np.asarray(initial_memory(np.zeros(n_measurement)), dtype=float).ravel()
    columns = [np.asarray(initial_memory(e), dtype=float).ravel() - base
               for e in np.eye(n_measurement)]
    matrix = np.column_stack(columns)
    probe = np.linspace(1.3, 47.9, n_measurement)
    expected = np.asarray(initial_memory(probe), dtype=float).ravel()
    if not np.allclose(expected, base + matrix @ probe, rtol=1e-12, atol=1e-12):
        raise CodegenError(f"{name}: the initial memory is not affine in the measurement; "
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

    Raises
    ------
    TypeError
        Another kind of controller.
    CodegenError
        Smoothed limits (``limits.smoothing != 0``): the C is the exact controller.
    """
    if not isinstance(controller, PIDController | CascadePIDController):
        raise TypeError(f"expected a PIDController or CascadePIDController, got "
                        f"{type(controller).__name__}")
    if controller.limits.smoothing != 0:
        raise CodegenError("code generation is for the exact controller: "
                           "limits.smoothing must be 0")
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
    init = affine_init(controller.initial_memory, f.size1_in(1), "init")
    return CControllerSpec(
        kind=controller.name, step=step, init=init, description=description,
        measurement_doc="[position_mm, temperature_C] (the PID ignores the temperature)"
        if controller.name == "pid" else "[position_mm, temperature_C]",
        memory_doc=memory_doc, reference_doc="position reference [mm] for this sample",
        constants=constants,
        init_doc="integral 0, previous position = this one (no derivative kick)"
        if controller.name == "pid" else "outer integral at ambient (no heating), inner at 0, "
        "previous measurements = this one (no derivative kick)")

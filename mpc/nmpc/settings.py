"""Settings of the NMPC (formulation, horizon, grid, solver) and their checks."""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field, fields

from sma_casadi.model import ModelSettings

from .errors import NMPCError
from .transcription import MultipleShooting, Transcription

__all__ = ["NMPCSettings", "DisturbanceSettings", "SOLVERS", "BRANCH_CONSTRAINTS", "check_settings",
           "parse_overrides", "OVERRIDE_ALIASES"]

#: Solver presets (``settings.solver`` picks one).
SOLVERS = ("rti", "sqp-qrqp", "sqp-osqp", "ipopt", "fatrop")

#: ``NMPCSettings.branch_constraints`` values.
BRANCH_CONSTRAINTS = ("fallback", "compete", "off")


def _prediction_model() -> ModelSettings:
    return ModelSettings(switch_smoothing=0.2)


@dataclass(frozen=True)
class DisturbanceSettings:
    """Noise model of the offset-free NMPC's disturbance estimator (:mod:`mpc.nmpc.disturbance`).

    The estimator is a Kalman filter on (T, d_a, d_y): T the temperature, d_a an
    integrating offset of the ambient temperature in the heat balance (a heat
    disturbance d_q = h(T) A_s d_a [W]), d_y an integrating offset of the position
    output [mm]; ξ is propagated by the prediction model from the estimated
    temperature history, without process noise (docs/nmpc.md, "Offset-free NMPC").

    Parameters
    ----------
    temperature_noise : float
        Standard deviation of a temperature reading [°C].
    position_noise : float
        Standard deviation of a position reading [mm].
    temperature_process_noise : float
        Intensity of the white noise on Ṫ [°C/√s] (model error of one sample).
    ambient_process_noise : float
        Intensity of the random walk of d_a [°C/√s]: how fast the heat-balance
        disturbance may change.
    output_process_noise : float
        Intensity of the random walk of d_y [mm/√s]: how fast the position
        disturbance may change (the speed of the position's integral action).
    initial_ambient_std, initial_output_std : float
        Prior standard deviations of d_a [°C] and d_y [mm] (prior means 0).
    output_disturbance : bool
        True: the position-output disturbance d_y, ξ propagated by the model
        (n_d = 2). False (the default, by measurement: docs/nmpc.md): ξ from the
        position sensor every sample (ξ = 1 − position / stroke, as without
        ``offset_free``), the heat-balance disturbance d_a alone (n_d = 1).
    measurement_delay : int
        Samples by which the readings lag the plant (a sensor or bus delay the rig
        knows). The filter then compares each reading with its estimate of that
        many samples ago, and the NMPC starts from that estimate predicted forward
        through the voltages applied since (0: no delay).

    Raises
    ------
    NMPCError
        For a negative or non-finite setting, a ``measurement_delay`` that is not an
        integer ≥ 0, or a temperature or position noise that is not positive.
    """

    temperature_noise: float = 0.1
    position_noise: float = 0.01
    temperature_process_noise: float = 0.5
    ambient_process_noise: float = 2.0
    output_process_noise: float = 0.2
    initial_ambient_std: float = 5.0
    initial_output_std: float = 0.5
    output_disturbance: bool = False
    measurement_delay: int = 0

    def __post_init__(self):
        for name in ("temperature_noise", "position_noise", "temperature_process_noise",
                     "ambient_process_noise", "output_process_noise", "initial_ambient_std",
                     "initial_output_std"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise NMPCError(f"disturbance setting {name} must be finite and >= 0, "
                                f"not {value!r}")
        if not (isinstance(self.measurement_delay, int) and self.measurement_delay >= 0):
            raise NMPCError(f"disturbance setting measurement_delay must be an integer >= 0, "
                            f"not {self.measurement_delay!r}")
        if self.temperature_noise == 0 or self.position_noise == 0:
            raise NMPCError("disturbance settings: temperature_noise and position_noise "
                            "must be > 0")


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the NMPC (formulation, horizon, solver).

    Parameters
    ----------
    horizon : int
        Number of control intervals N.
    interval : float or None
        Length [s] of the control intervals after the first one (the prediction's
        sample time), an integer multiple of the controller's sample time Ts; the
        first interval is always Ts, so the input applied now is held exactly as
        the model assumes. None: chosen from the model so that the horizon spans
        ``preview_time_constants`` cooling time constants
        (:func:`~mpc.nmpc.guides.cooling_time_constant`). A reversal of the
        hysteresis needs a cooling of ~26 °C (``paper``) before the wire moves; a
        horizon shorter than that cannot see it coming.
    preview_time_constants : float
        Horizon length in cooling time constants when ``interval`` is None.
    grid : {"graded", "uniform"}
        ``uniform``: Ts, then N − 1 intervals of ``interval``. ``graded``: the same
        horizon length, the intervals growing geometrically from Ts
        (:func:`~mpc.nmpc.grid.graded_multiples`): fine where the input applied soon
        is decided, coarse at the end, which only needs to see the slow cooling.
    transcription : Transcription
        A transcription (:class:`~mpc.nmpc.transcription.MultipleShooting`,
        :class:`~mpc.nmpc.transcription.DirectCollocation`) with ``discretise(...)``.
    solver : str
        One of :data:`SOLVERS`: ``rti`` (the default: one Gauss–Newton step per
        sample with the ``qp_solver`` QP and a line search, all in one CasADi
        Function, :mod:`mpc.nmpc.rti`; code-generated by ``sma-casadi codegen``),
        ``sqp-qrqp`` (CasADi ``sqpmethod`` with ``qrqp``, Gauss–Newton Hessian, full
        steps, ``max_iter`` iterations), ``sqp-osqp``, ``ipopt`` (exact Hessian, the
        reference) or ``fatrop`` (:mod:`mpc.nmpc.nlpsol`). ``rti`` needs a shooting
        transcription.
    qp_solver : str
        The QP solver of ``rti`` (a CasADi conic plugin, see
        :data:`mpc.nmpc.rti.QP_OPTIONS`); ``daqp`` by measurement (docs/nmpc.md).
    max_iter : int
        Iteration limit per sample of the ``sqp-*`` solvers (1: the same QP as
        ``rti``; also what :func:`~mpc.nmpc.nlpsol.codegen_function` uses); Ipopt and
        fatrop get at least 50.
    dual_warm_start : bool
        Pass the shifted multipliers to the solver (``qrqp`` takes its initial active
        set from them). False: zero multipliers every sample.
    tolerance : float
        Primal/dual stopping tolerance of the solver.
    position_weight : float
        w_p [1/mm²] on the predicted position error.
    rate_weight : float
        w_Δ on the change of normalised power u between intervals (and from the
        previously applied input).
    guide_weight : float
        w_g [1/°C²] on the one-sided distance to the heating (cooling) curve
        temperature of the reference; breaks the flat dead zones of the hysteresis.
    guide_deadband : float
        The guides are on only where the reference differs from the measured
        position by more than this [mm] (``direction``: at node 1, whose switches
        later nodes inherit while the reference holds; ``measured``: every node).
    guide_rule : {"direction", "measured"}
        Which guide is on at each node (:func:`~mpc.nmpc.guides.guide_switches`):
        ``direction`` of the reference (the default), or the side of the measured
        position (the first version, for comparison).
    step_lengths : tuple of float
        ``rti``: the steps along the Gauss–Newton direction tried together by the
        line search (then 0: keep the start). Far from the linearisation point (a
        reversal late in the horizon) the full step can raise the cost where a
        short one lowers it.
    temperature_penalty : float
        ρ [1/°C], the exact L1 penalty on the temperature slack.
    slack_weight : float
        w_s [1/°C²], a small quadratic term on the slack (unique minimiser).
    temperature_margin : float
        The prediction keeps T ≤ tmax − margin [°C], for the discretisation error
        of the prediction and for temperatures between nodes.
    model : ModelSettings
        The prediction model's numerical settings; its ``switch_smoothing`` ε
        [°C/s] (0.2 here, the plant's is 0.01) is the width of the
        heating/cooling switch both in the prediction and in the real-time
        iteration's choice of branch (|ΔT| > 2εh). A wide switch mixes the flat
        heating branch into the predicted cooling of slow references (docs/nmpc.md);
        the real-time iteration's Jacobians are one-sided (``branch_jacobians``), so
        a sharp switch does not make its QPs harder.
    regularisation : float
        Added to the diagonal of the Gauss–Newton Hessian (a Levenberg–Marquardt
        damping of the step); keeps the QP strictly convex in every variable.
    fallback_infeasibility : float
        A solve whose result violates the constraints by more than this [°C or
        fraction] is a failure (then the shifted previous plan is applied). A
        real-time iteration is not converged at every sample (the iterate is
        refined over the next samples), so this only catches broken solves.
    jit : bool
        Compile the whole NLP functions of the ``nlpsol`` solvers (``sqp-*``,
        ``ipopt``, ``fatrop``) with the system C compiler
        (:func:`sma_casadi.compile.jit_options`): faster steps, but a build of tens of
        seconds. ``rti`` compiles only its stage functions (``compile_stages``).
    compile_stages : bool
        ``rti``: compile the stage integrators, their Jacobians, the residuals and the
        merit with the system C compiler (a few seconds once per process and model;
        interpreted when no compiler is found).
    branch_jacobians : bool
        ``rti``: linearise each interval on the hysteresis branch it moves along
        (:func:`mpc.nmpc.rti.stage_functions`); False: the smoothed switch's
        Jacobian, which at a hold averages the branches (kept for comparison).
    branch_constraints : {"fallback", "compete", "off"}
        ``rti`` with the line search: a second QP, the same one with each
        interval's temperature change kept on the hysteresis branch its Jacobians
        were taken on (ΔT ≤ max(ΔT̄, 0) on the cooling branch, ≥ min(ΔT̄, 0) on the
        heating one; :mod:`mpc.nmpc.rti`), where the one-sided linearisation is
        valid. Across a branch switch it promises the wrong motion: on the
        cooling branch it moves the wire back up when the plan warms again, which
        the hysteresis does not do; on slow references (ΔT̄ of hundredths of a °C
        per interval) every free step switches branches, the line search rejects
        it and the wire sticks and slips (docs/nmpc.md, "Slow references").
        ``fallback``: the branch QP's steps are tried where no free step lowers
        the cost (else the start would be kept); ``compete``: both sets of steps
        compete every sample; either only on a slow reference (``branch_span``).
        ``off`` (the default): the free QP alone. Not the default by measurement:
        ``fallback`` tracks slow sines much better on the nominal plant and helps
        the offset-free NMPC under mismatch, but makes the plain NMPC worse on a
        mismatched plant (docs/nmpc.md, "Slow references").
    branch_span : float
        [mm] The branch QP's steps are tried only when the node reference spans
        at most this over the horizon (max − min): a reference that moves slowly
        for the horizon, where the plan moves along one branch. Where it travels
        more (a quarter of the 8 mm stroke by default, chosen by measurement,
        docs/nmpc.md), the plan crosses reversals and the free step, which may move a branch
        switch, is taken alone. ``inf``: always.
    line_search : bool
        ``rti``: backtrack along the Gauss–Newton direction on the nonlinear cost
        (``step_lengths``); False takes the full step.
    coast_fractions : tuple of float
        ``rti`` with the line search: the shifted plan competes (on the nonlinear
        cost) with copies of it whose power is off over these fractions of the
        horizon, and the best is linearised. Holding at the top of a reversal is
        a local minimum (the wire moves only after ~26 °C of cooling), which no
        small step leaves.
    feedforward_start : bool
        ``rti`` with the line search: the quasi-static feedforward
        (:func:`~mpc.nmpc.guides.feedforward_function`) and its coasted copies also
        compete as starts.
    offset_free : bool
        Offset-free NMPC (docs/nmpc.md): integrating disturbances on the heat
        balance (an ambient-temperature offset d_a) and on the position output
        (d_y), estimated every sample by :class:`mpc.nmpc.disturbance.DisturbanceEstimator`;
        the prediction starts from the estimator's (T, ξ) with d_a in its heat
        balance and tracks r − d_y. False: the state from the sensors (T measured,
        ξ = 1 − position / stroke), no integral action.
    disturbance : DisturbanceSettings
        The estimator's noise model (``offset_free`` only).
    """

    horizon: int = 20
    interval: float | None = None
    preview_time_constants: float = 2.5
    grid: str = "uniform"
    transcription: Transcription = field(default_factory=MultipleShooting)
    solver: str = "rti"
    qp_solver: str = "daqp"
    max_iter: int = 1
    dual_warm_start: bool = True
    tolerance: float = 1e-6
    position_weight: float = 1.0
    rate_weight: float = 1e-3
    guide_weight: float = 1e-4
    guide_deadband: float = 0.05
    guide_rule: str = "direction"
    step_lengths: tuple = (1.0, 0.5, 0.25, 0.1)
    temperature_penalty: float = 1e3
    slack_weight: float = 1.0
    temperature_margin: float = 0.5
    model: ModelSettings = field(default_factory=_prediction_model)
    regularisation: float = 1e-8
    fallback_infeasibility: float = 50.0
    jit: bool = False
    compile_stages: bool = True
    branch_jacobians: bool = True
    branch_constraints: str = "off"
    branch_span: float = 2.0
    line_search: bool = True
    coast_fractions: tuple = (0.25,)
    feedforward_start: bool = True
    offset_free: bool = False
    disturbance: DisturbanceSettings = field(default_factory=DisturbanceSettings)


def check_settings(settings: NMPCSettings) -> None:
    """Refuse settings no formulation or solver can take.

    Parameters
    ----------
    settings : NMPCSettings

    Raises
    ------
    NMPCError
        An unknown solver, grid or ``branch_constraints``, or (``rti`` with the
        line search) step lengths that are empty or outside (0, 1].
    """
    s = settings
    if s.solver not in SOLVERS:
        raise NMPCError(f"unknown NMPC solver {s.solver!r}; available: {', '.join(SOLVERS)}")
    if s.line_search and s.solver == "rti" and not (
            s.step_lengths and all(0 < a <= 1 for a in s.step_lengths)):
        raise NMPCError(f"step_lengths must be a non-empty tuple of steps in (0, 1], "
                        f"not {s.step_lengths!r}")
    if s.branch_constraints not in BRANCH_CONSTRAINTS:
        raise NMPCError(f"branch_constraints must be one of {', '.join(BRANCH_CONSTRAINTS)}, "
                        f"not {s.branch_constraints!r}")
    if not (isinstance(s.branch_span, int | float) and s.branch_span >= 0):
        raise NMPCError(f"branch_span must be a number >= 0 [mm], not {s.branch_span!r}")
    if s.grid not in ("uniform", "graded"):
        raise NMPCError(f"grid must be 'uniform' or 'graded', not {s.grid!r}")


#: ``--set`` names that are not fields themselves: name -> (field, builder).
OVERRIDE_ALIASES = {
    "max_substeps": ("transcription", lambda v: MultipleShooting(max_substeps=v)),
    "switch_smoothing": ("model", lambda v: ModelSettings(switch_smoothing=v)),
}


def parse_overrides(items) -> dict:
    """NMPCSettings fields from ``NAME=VALUE`` strings (the scripts' ``--set``), checked.

    VALUE is a Python literal (``0.5``, ``True``, ``"fallback"``, ``(0.5, 0.25)``);
    ``max_substeps`` and ``switch_smoothing`` set the transcription's and the
    prediction model's (:data:`OVERRIDE_ALIASES`). The result is checked by
    building the settings (:func:`check_settings`), so a bad value is refused
    before any run starts.

    Parameters
    ----------
    items : iterable of str

    Returns
    -------
    dict
        ``{field: value}`` for ``NMPCSettings(**...)``.

    Raises
    ------
    NMPCError
        One line naming the item: an unknown name, a value that is no literal, or
        settings :func:`check_settings` refuses.

    Examples
    --------
    >>> parse_overrides(['branch_constraints="fallback"', "switch_smoothing=0.05"])["model"]
    ModelSettings(switch_smoothing=0.05, max_step=0.001, project_to_band=True, wire_terms=True)
    """
    known = {f.name for f in fields(NMPCSettings)}
    overrides = {}
    for item in items:
        name, _, text = item.partition("=")
        if name not in known and name not in OVERRIDE_ALIASES:
            raise NMPCError(f"--set {item!r}: {name!r} is not an NMPCSettings field (nor "
                            f"{', '.join(OVERRIDE_ALIASES)})")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise NMPCError(f"--set {item!r}: the value must be a Python literal "
                            "(strings in quotes)") from None
        if name in OVERRIDE_ALIASES:
            name, build = OVERRIDE_ALIASES[name]
            value = build(value)
        overrides[name] = value
    try:
        check_settings(NMPCSettings(**overrides))
    except (NMPCError, TypeError, ValueError) as err:
        raise NMPCError(f"--set {' '.join(items)}: {err}") from None
    return overrides

"""Real-time iteration (RTI) of the NMPC: one Gauss–Newton step per sample, one CasADi call.

The NLP of :mod:`mpc.nmpc.formulation` is ``min φ(w) = ‖r(w, p)‖² + cᵀw`` subject to
the shooting defects, ``T_j − s_j ≤ tmax − margin`` and the bounds on the power u and
the slacks s. Every sample:

0. **Start** from the shifted previous inputs ū, from a copy of them with the
   power off over the first part of the horizon (``coast_fractions``), or from
   the quasi-static feedforward along the reference
   (:func:`~mpc.nmpc.guides.feedforward_function`, also coasted), whichever has the
   lowest nonlinear cost: holding at the top of a reversal is a local minimum of
   the plan that no small step leaves.
1. **Simulate** the start from the measured state through the shooting
   integrators: the linearisation point ``w̄`` satisfies the dynamics exactly
   (slacks ``s̄ = max(T̄ − tlimit, 0)``). A linearisation at the shifted
   multiple-shooting nodes is inconsistent after a poor step, and on this wire
   such steps feed on each other (docs/nmpc.md).
2. **Linearise and condense**: the stage Jacobians ``A_k = ∂Φ/∂x``, ``B_k = ∂Φ/∂u``
   (one-sided: of the hysteresis branch each interval moves along, see
   :func:`stage_functions`) give the state sensitivities ``G`` by the forward
   recursion ``G_{k+1} = A_k G_k + B_k e_kᵀ``, so the QP is dense in (u, s) only
   (2N + 1 variables): ``min ½ dᵀ(2(JZ)ᵀ(JZ) + δI)d + (2(JZ)ᵀr + Zᵀc)ᵀd`` under the
   linearised temperature limit and the bounds, solved by ``daqp``.
3. **Line search** on the nonlinear merit φ along the QP direction: the steps
   ``settings.step_lengths`` are simulated together (each integrator mapped over
   them) and the one with the lowest φ is taken if it is below the start's, else
   the start is kept. The applied plan's predicted cost never rises. With
   ``branch_constraints="fallback"`` (an option, off by default) a second QP, the same one with
   each interval's temperature change kept on the branch its Jacobians were
   taken on (:func:`stage_functions`), gives a second set of steps, tried on a
   slow reference where no free step lowers the cost: across a branch switch the
   one-sided linearisation promises a motion the hysteresis does not make, and on
   slow references every free step switches branches (docs/nmpc.md, "Slow
   references"). (Backtracking
   one step at a time through short-circuiting ``if_else`` costs more than
   simulating all of them: CasADi evaluates the branches as nested Function calls.)
4. **Shift** the accepted solution (primal and dual) by one sample.

The stage integrators and their Jacobians (one interval, a few hundred operations)
are compiled with the system C compiler when there is one (a few seconds, cached
per process); everything else is a small MX graph. The whole step is one CasADi
``Function``: one Python call per sample, and it can be code-generated.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from sma_casadi.compile import compiled

from .errors import NMPCError
from .formulation import Formulation
from .guides import feedforward_function

__all__ = ["RTISolver", "RTIStepBuffer", "build_rti", "rti_step_function", "stage_functions",
           "linearisation_functions", "step_succeeded", "QP_RESIDUAL_TOLERANCE", "QP_OPTIONS"]

#: A step whose QP optimality residual (relative to the gradient) exceeds this is a
#: failed solve (the QP solver hit its iteration limit or a singular KKT system).
QP_RESIDUAL_TOLERANCE = 1e-5

#: Options per QP plugin (silent, no exceptions: failures are detected by the residual).
QP_OPTIONS = {
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "qpoases": {"printLevel": "none", "sparse": False},
    "daqp": {},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000,
                      "polish": True}, "warm_start_primal": True, "warm_start_dual": True},
    "hpipm": {},
    "proxqp": {},
}


@dataclass(frozen=True)
class RTISolver:
    """What :func:`build_rti` builds.

    Attributes
    ----------
    step : casadi.Function
        ``rti_step(state, reference, warm) -> (voltage, warm_next, solution,
        qp_residual, step_length)``: ``state`` is (T, ξ), or (T, ξ, d_a) for the
        offset-free NMPC (``settings.offset_free``); ``solution`` is the unshifted
        ``[w, λ_x, λ_g, u_0]`` (for plans and the fallback); ``qp_residual`` the
        relative KKT residual of the QP solution (NaN or large: failed, compare with
        :data:`QP_RESIDUAL_TOLERANCE`); the multipliers and the residual are those of
        the applied QP (the branch-constrained one's where its step was taken);
        ``step_length`` the accepted step (0: the start was kept); ``warm_next`` the
        accepted solution shifted by one sample.
    direction : casadi.Function
        ``rti_direction(state, reference, warm) -> (w_bar, dw)``: the linearisation
        point (a simulation of the chosen start) and the full QP step in w.
    qp : casadi.Function
        The QP solver the step calls (``ca.conic``, ``settings.qp_solver``).
    qp_inputs : casadi.Function
        ``rti_qp_inputs(state, reference, warm) -> (h, g, a, lba, uba, lbx, ubx, x0,
        lam_x0, lam_a0)``: the condensed QP the step hands to :attr:`qp` (for
        profiling the QP alone, ``benchmarks/nmpc_step_profile.py``).
    evaluate : RTIStepBuffer
        :attr:`step` evaluated on preallocated buffers: what
        :meth:`mpc.nmpc.NMPC.solve` calls every sample.
    """

    step: ca.Function
    direction: ca.Function
    qp: ca.Function
    qp_inputs: ca.Function
    evaluate: RTIStepBuffer


class RTIStepBuffer:
    """The RTI step evaluated on preallocated numpy buffers (CasADi's ``FunctionBuffer``).

    ``step(state, reference, warm)`` through the ordinary call converts every
    numpy argument to a ``DM``, allocates the outputs and converts the sparse
    ``warm_next`` and ``solution`` back to numpy (docs/nmpc.md, "Where a step's
    time goes"). Here one flat Function (the step
    inlined, its outputs densified and stacked: the same arithmetic) is bound once
    to numpy arrays, and each call copies the inputs in and evaluates in place.

    One buffer per step Function, guarded by a lock: two threads sharing one NMPC
    (e.g. a Dask worker with several threads and the executor's worker cache) take
    turns instead of mixing their inputs. The buffer is rebuilt after unpickling.

    Parameters
    ----------
    step : casadi.Function
        :attr:`RTISolver.step`.
    """

    def __init__(self, step: ca.Function):
        self.step = step
        self._flat = None
        self._buffers = None
        self._lock = threading.Lock()

    def __getstate__(self):
        return {"step": self.step, "_flat": None, "_buffers": None}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _bind(self):
        step = self.step
        symbols = step.mx_in()
        voltage, warm_next, solution, residual, length = step.call(symbols, True, False)
        flat = ca.Function("rti_step_flat", symbols, [ca.vertcat(
            voltage, ca.densify(warm_next), ca.densify(solution), residual, length)])
        inputs = [np.zeros(step.nnz_in(i)) for i in range(step.n_in())]
        output = np.zeros(flat.nnz_out(0))
        buffer, evaluate = flat.buffer()
        for i, array in enumerate(inputs):
            buffer.set_arg(i, memoryview(array))
        buffer.set_res(0, memoryview(output))
        n = step.size1_out(1)
        views = (output[1:1 + n], output[1 + n:1 + 2 * n])
        # the FunctionBuffer must outlive ``evaluate`` (which holds a raw pointer to it)
        self._flat = flat
        self._buffers = (buffer, evaluate, inputs, output, views)
        return self._buffers

    def __call__(self, state, reference, warm):
        """One step: the outputs of :attr:`RTISolver.step`, as numpy.

        Parameters
        ----------
        state, reference, warm : array_like
            As :attr:`RTISolver.step` takes them.

        Returns
        -------
        voltage : float
        warm_next, solution : ndarray
            Fresh copies (dense, length ``n_warm``).
        qp_residual, step_length : float
        """
        with self._lock:
            buffer, evaluate, inputs, output, (warm_next, solution) = (
                self._buffers or self._bind())
            # any shape (column vectors, DM) of the right size, as the Function takes it
            inputs[0][:] = np.ravel(np.asarray(state, dtype=float))
            inputs[1][:] = np.ravel(np.asarray(reference, dtype=float))
            inputs[2][:] = np.ravel(np.asarray(warm, dtype=float))
            evaluate()
            if buffer.ret() != 0:  # not seen: the QP's failures are not errors; be safe
                out = self.step(*inputs)
                return (float(out[0]), np.asarray(ca.densify(out[1])).ravel(),
                        np.asarray(ca.densify(out[2])).ravel(), float(out[3]),
                        float(out[4]))
            return (float(output[0]), warm_next.copy(), solution.copy(), float(output[-2]),
                    float(output[-1]))


def step_succeeded(solution, qp_residual: float) -> bool:
    """Whether an RTI step is used: a finite solution and a QP residual within
    :data:`QP_RESIDUAL_TOLERANCE` (read at call time; NaN fails).

    Parameters
    ----------
    solution : ndarray
        The step's ``solution`` output.
    qp_residual : float
        The step's ``qp_residual`` output.

    Returns
    -------
    bool
    """
    return bool(np.all(np.isfinite(solution)) and qp_residual <= QP_RESIDUAL_TOLERANCE)


def _selection(rows: int, placement) -> ca.DM:
    """A 0/1 matrix (rows × len(placement)) with a one at (placement[j], j)."""
    placement = [int(i) for i in placement]
    return ca.DM(ca.Sparsity.triplet(rows, len(placement), placement,
                                     list(range(len(placement)))), 1.0)


def stage_functions(formulation: Formulation, with_jacobians: bool = True):
    """Per interval: ``(flow, h)`` and ``(stage, h)``, ``flow(x, u, h) -> x⁺`` and
    ``stage(x, u, h, r⁺) -> (x⁺, A, B[, heating])``.

    With ``settings.offset_free`` both take the heat-balance disturbance d_a as a
    last argument, ``flow(x, u, h, d)`` and ``stage(x, u, h, r⁺, d)``.

    ``x⁺`` is the smoothed model's; ``A``, ``B`` are the one-sided Jacobians of the
    branch the wire moves along over the interval: the sign of its temperature
    change where that is clear (|ΔT| > 2εh, ε the prediction model's switch width),
    else the branch that brings the position towards the reference r⁺ at the
    interval's end. At a hold the smoothed switch averages the branches, and its
    Jacobian promises motion either way, which the hysteresis does not deliver.
    ``heating`` is that choice (1: the heating branch, 0: cooling), an output
    only for the branch-constrained QP (``settings.branch_constraints`` not "off").

    Parameters
    ----------
    formulation : Formulation
        Provides the shooting flows, the branch flows, the stroke and the settings
        (``branch_jacobians``, ``compile_stages``, ``model.switch_smoothing``).
    with_jacobians : bool
        False: build (and compile) the flows only; the returned ``with_jacobian`` is
        None.

    Returns
    -------
    plain, with_jacobian : list of (casadi.Function, float)
        Per interval, the flow and the stage Function with the interval length.
    """
    s = formulation.settings
    flows = formulation.symbols.discretisation.flows
    branch = formulation.symbols.branch_flows
    switch_width = 2 * formulation.model.settings.switch_smoothing
    stroke_mm = 1e3 * formulation.params.stroke
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    h = ca.SX.sym("h")
    r_next = ca.SX.sym("r_next")
    # Offset-free: the heat-balance disturbance is the integrators' second input.
    d = ca.SX.sym("ambient_offset", 1 if s.offset_free else 0)
    inputs = ca.vertcat(u, d)
    made = {}
    for k, (integrator, _) in enumerate(flows):
        if integrator.name() in made:
            continue
        x_next = integrator(x, inputs, h)
        extra = [d] if s.offset_free else []
        value = ca.Function(f"rti_flow_{k}", [x, u, h, *extra], [x_next], {"cse": True})
        stage = None
        if with_jacobians:
            a_k, b_k, heating = _jacobians(s, branch[k][0], integrator, x, x_next, u, d, h,
                                           r_next, switch_width, stroke_mm)
            # The branch choice is an output only for the branch-constrained QP
            # (without it the stage Function, and its generated C, are as before).
            branch_out = [heating] if s.branch_constraints != "off" else []
            stage = ca.Function(f"rti_stage_{k}", [x, u, h, r_next, *extra],
                                [x_next, a_k, b_k, *branch_out], {"cse": True})
        if s.compile_stages:
            value = compiled(value)
            stage = compiled(stage) if stage is not None else None
        made[integrator.name()] = (value, stage)
    plain = [(made[integrator.name()][0], length) for integrator, length in flows]
    with_jacobian = ([(made[integrator.name()][1], length) for integrator, length in flows]
                     if with_jacobians else None)
    return plain, with_jacobian


def _jacobians(s, branch_flow, integrator, x, x_next, u, d, h, r_next, switch_width,
               stroke_mm):
    """(A, B, heating) of one interval (:func:`stage_functions`); ``x_next`` (the
    smoothed model's end state, an expression or a symbol) only chooses the branch,
    ``heating`` (1: heating, 0: cooling)."""
    inputs = ca.vertcat(u, d)
    warming = x_next[0] - x[0]
    towards = ca.if_else(r_next > stroke_mm * (1 - x[1]), 1.0, 0.0)
    heating = ca.if_else(ca.fabs(warming) > switch_width * h,
                         ca.if_else(warming > 0, 1.0, 0.0), towards)
    if s.branch_jacobians:
        # One integration on the chosen branch (the weight a constant of it).
        weight = ca.SX.sym("weight")
        end = branch_flow(x, ca.vertcat(inputs, weight), h)
        jacobians = ca.Function("branch_jacobians", [x, u, h, weight, d],
                                [ca.jacobian(end, x), ca.jacobian(end, u)])
        return (*jacobians(x, u, h, heating, d), heating)
    # the smoothed switch's own Jacobian (for comparison)
    smoothed = integrator(x, inputs, h)
    return ca.jacobian(smoothed, x), ca.jacobian(smoothed, u), heating


def linearisation_functions(formulation: Formulation):
    """Per interval ``(jacobian, h)``, ``jacobian(x, x⁺, u, h, r⁺) -> (A, B[, heating])``: the
    one-sided Jacobians of :func:`stage_functions` with the end state ``x⁺`` given
    (the step has simulated it already), so the smoothed flow is not integrated again.

    With ``settings.offset_free`` the disturbance d_a is a last argument; with
    ``settings.branch_constraints`` the branch choice (1: heating) a last output.

    Parameters
    ----------
    formulation : Formulation
        Provides the branch flows, the stroke and the settings (as
        :func:`stage_functions`).

    Returns
    -------
    list of (casadi.Function, float)
    """
    s = formulation.settings
    flows = formulation.symbols.discretisation.flows
    branch = formulation.symbols.branch_flows
    switch_width = 2 * formulation.model.settings.switch_smoothing
    stroke_mm = 1e3 * formulation.params.stroke
    x, x_next = ca.SX.sym("x", 2), ca.SX.sym("x_next", 2)
    u, h, r_next = ca.SX.sym("u"), ca.SX.sym("h"), ca.SX.sym("r_next")
    d = ca.SX.sym("ambient_offset", 1 if s.offset_free else 0)
    made = {}
    for k, (integrator, _) in enumerate(flows):
        if integrator.name() in made:
            continue
        a_k, b_k, heating = _jacobians(s, branch[k][0], integrator, x, x_next, u, d, h,
                                       r_next, switch_width, stroke_mm)
        extra = [d] if s.offset_free else []
        branch_out = [heating] if s.branch_constraints != "off" else []
        jacobian = ca.Function(f"rti_linearise_{k}", [x, x_next, u, h, r_next, *extra],
                               [a_k, b_k, *branch_out], {"cse": True})
        made[integrator.name()] = compiled(jacobian) if s.compile_stages else jacobian
    return [(made[integrator.name()], length) for integrator, length in flows]


def _branch_rows(temperatures, rows, heating, to_free):
    """Rows (a, lba, uba) of the branch constraints on the QP step (free order).

    Interval k keeps the sign of its temperature change on the branch its
    Jacobians were taken on (``heating[k]``): ΔT_k = ΔT̄_k + δΔT_k ≥ min(ΔT̄_k, 0)
    on the heating branch, ≤ max(ΔT̄_k, 0) on the cooling one, δΔT_k linear in the
    step. Only there is a one-sided linearisation valid: on the cooling branch it
    moves the wire back up when the plan warms again, which the hysteresis (the
    heating branch flat there) does not do (docs/nmpc.md, "Slow references").
    ``temperatures``: the N + 1 node temperatures T̄_k; ``rows``: the temperature
    rows G_k[0, :] of the N + 1 sensitivities (δT_k = G_k[0, :] δu).
    """
    n = len(heating)
    # δT_k = G_k[0, :] δu; the slacks do not enter.
    rows = [ca.horzcat(g, ca.MX.zeros(1, n + 1)) for g in rows]
    delta = ca.vertcat(*[rows[k + 1] - rows[k] for k in range(n)])
    change = ca.vertcat(*[temperatures[k + 1] - temperatures[k] for k in range(n)])
    heats = ca.vertcat(*heating) > 0.5
    return (ca.mtimes(delta, to_free), ca.if_else(heats, -ca.fmax(change, 0), -ca.inf),
            ca.if_else(heats, ca.inf, -ca.fmin(change, 0)))


def _switch(name, condition, when_true, when_false):
    """``when_true`` where ``condition`` is nonzero, else ``when_false`` (lists of MX of
    the same shapes), as a Switch: only the chosen values are read, and they are
    passed through unchanged (``if_else`` adds the two sides, turning −0 into +0)."""
    inputs = [ca.MX.sym(f"{name}_{i}", x.sparsity()) for i, x in enumerate(when_true)]
    others = [ca.MX.sym(f"{name}_{i}_else", x.sparsity()) for i, x in enumerate(when_false)]
    pick_true = ca.Function(f"{name}_true", inputs + others, inputs)
    pick_false = ca.Function(f"{name}_false", inputs + others, others)
    return ca.Function.if_else(name, pick_true, pick_false)(condition, *when_true, *when_false)


def _qp_residual(hessian, gradient, a, lba, uba, d, lam_x, lam_a):
    """Relative KKT residual of a QP solution (stationarity + violation)."""
    stationarity = ca.mmax(ca.fabs(ca.mtimes(hessian, d) + gradient
                                   + ca.mtimes(a.T, lam_a) + lam_x))
    ad = ca.mtimes(a, d)
    violation = ca.mmax(ca.vertcat(ca.fmax(lba - ad, 0), ca.fmax(ad - uba, 0)))
    return (stationarity + violation) / (1 + ca.mmax(ca.fabs(gradient)))


def rti_step_function(formulation: Formulation, shift) -> ca.Function:
    """The RTI step alone: ``build_rti(formulation, shift).step``.

    Parameters
    ----------
    formulation : Formulation
        The problem.
    shift : (ndarray, ndarray)
        The shift matrices (:func:`mpc.nmpc.warmstart.shift_matrices`).

    Returns
    -------
    casadi.Function
        See :attr:`RTISolver.step`.
    """
    return build_rti(formulation, shift).step


def build_rti(formulation: Formulation, shift) -> RTISolver:
    """Build the real-time-iteration step of ``formulation`` (module docstring).

    Parameters
    ----------
    formulation : Formulation
        The NLP symbols, layout and bounds, the shooting integrators and the settings
        (``compile_stages``, ``qp_solver``, ``line_search``, ``step_lengths``,
        ``coast_fractions``, ``feedforward_start``, ``branch_jacobians``,
        ``dual_warm_start``, ``regularisation``).
    shift : (ndarray, ndarray)
        The shift matrices (:func:`mpc.nmpc.warmstart.shift_matrices`) applied to the
        accepted solution.

    Returns
    -------
    RTISolver

    Raises
    ------
    NMPCError
        When the transcription has no explicit integrators (collocation: use a
        ``sqp-*``, ``ipopt`` or ``fatrop`` solver with it) or has helper variables,
        or when the temperature limit is not linear in w.
    """
    s, layout, symbols = formulation.settings, formulation.layout, formulation.symbols
    flows = symbols.discretisation.flows
    if flows is None:
        raise NMPCError("the rti solver needs a shooting transcription (MultipleShooting); "
                        "use solver='ipopt' (or sqp-*, fatrop) with collocation")
    n, n_w, n_g = s.horizon, layout.n_w, layout.n_g
    w_sym, p_sym, g_sym = symbols.w, symbols.p, symbols.g
    r_sym = symbols.residuals
    residuals = ca.Function("rti_residuals", [w_sym, p_sym],
                            [r_sym, ca.jacobian(r_sym, w_sym)], {"cse": True})
    merit = ca.Function("rti_merit", [w_sym, p_sym],
                        [ca.sumsqr(r_sym) + symbols.linear_cost], {"cse": True})
    linear_gradient = ca.Function("c", [w_sym], [ca.gradient(symbols.linear_cost, w_sym)])
    c = ca.DM(linear_gradient(np.zeros(n_w)))
    inequality = layout.inequality
    path = ca.Function("rti_path", [w_sym, p_sym], [g_sym[inequality.tolist()]])
    path_jacobian = ca.Function("rti_path_jac", [w_sym, p_sym],
                                [ca.jacobian(g_sym[inequality.tolist()], w_sym)])
    a_path = ca.DM(path_jacobian(np.zeros(n_w), np.zeros(p_sym.numel())))
    if ca.norm_inf(path_jacobian(np.ones(n_w), np.ones(p_sym.numel())) - a_path) > 0:
        raise NMPCError("rti: the temperature limit must be linear in the NLP variables")
    if s.compile_stages:
        residuals, merit = compiled(residuals), compiled(merit)
    # With competing starts the chosen one is simulated already: its linearisation
    # takes the simulated end states (linearisation_functions), else the stages
    # integrate and linearise together.
    starts_compete = bool(s.line_search and (s.coast_fractions or s.feedforward_start))
    flow, flow_jac = stage_functions(formulation, with_jacobians=not starts_compete)
    linearise = linearisation_functions(formulation) if starts_compete else None

    # Layout: w = P_x X + P_u u + P_s s, X the stacked node states (2(N + 1)).
    node_rows = np.ravel(np.column_stack([layout.temperature, layout.martensite]))
    if node_rows.size + layout.power.size + layout.slack.size != n_w:
        raise NMPCError("rti: the transcription has helper variables; it needs pure shooting")
    place_x = _selection(n_w, node_rows)
    place_u = _selection(n_w, layout.power)
    place_s = _selection(n_w, layout.slack)
    # The QP's variables in the order of w (free = sorted indices of u and s), which
    # is also the order of the multipliers in the warm start.
    us_index = np.concatenate([layout.power, layout.slack])
    free = np.sort(us_index)
    to_free = _selection(free.size, np.searchsorted(free, us_index)).T  # [u; s] → free
    n_f = free.size
    tlimit = float(layout.ubg[inequality[0]])
    qp = ca.conic("rti_qp", s.qp_solver, {"h": ca.Sparsity.dense(n_f, n_f),
                                          "a": ca.Sparsity.dense(inequality.size, n_f)},
                  {**QP_OPTIONS.get(s.qp_solver, {}), "error_on_fail": False})
    if s.branch_constraints != "off" and s.line_search:
        qp_branch = ca.conic("rti_qp_branch", s.qp_solver, {
            "h": ca.Sparsity.dense(n_f, n_f), "a": ca.Sparsity.dense(inequality.size + n, n_f)},
            {**QP_OPTIONS.get(s.qp_solver, {}), "error_on_fail": False})

    offset_free = s.offset_free
    state = ca.MX.sym("state", 3 if offset_free else 2)
    reference = ca.MX.sym("reference", n + 1)
    warm = ca.MX.sym("warm", layout.n_warm)
    x0 = ca.vertcat(state[0], ca.fmin(ca.fmax(state[1], 0), 1))
    disturbance = [state[2]] if offset_free else []
    parameters = ca.vertcat(reference, warm[-1], 1e3 * formulation.params.stroke * (1 - x0[1]),
                            *disturbance)

    def nlp_vector(nodes, u):
        """NLP vectors (n_w × m) of node states (N + 1 of 2 × m) and inputs u (N × m);
        the slacks are the least that satisfy the temperature limit."""
        temperatures = ca.vertcat(*[x[0, :] for x in nodes])
        return (ca.mtimes(place_x, ca.vertcat(*nodes)) + ca.mtimes(place_u, u)
                + ca.mtimes(place_s, ca.fmax(temperatures - tlimit, 0)))

    def simulate(u, mapped=False, start=x0, held=disturbance):
        """The NLP vectors of inputs u (N × m, m trials at once), simulated from
        ``start`` (x_0) with the disturbance ``held``."""
        trials = u.shape[1]
        nodes = [ca.repmat(start, 1, trials)]
        for k in range(n):
            stage, length = flow[k]
            stage = stage.map(trials) if mapped else stage
            extra = [ca.repmat(d, 1, trials) for d in held]
            nodes.append(stage(nodes[-1], u[k, :], length, *extra))
        return nlp_vector(nodes, u)

    def best_of(candidates, values, first, first_value, labels=None, first_label=None):
        """The column of ``candidates`` with the lowest value if below ``first_value``
        (else ``first``), its label (``first_label``, default 0, for ``first``; None
        without labels) and the lowest value. Continuing a search over more
        candidates from its result is the same search over all of them."""
        chosen, best = first, first_value
        label = (ca.MX(0.0) if first_label is None else first_label) if labels else None
        for i in range(candidates.shape[1]):
            better = values[i] < best
            chosen = ca.if_else(better, candidates[:, i], chosen)
            if labels:
                label = ca.if_else(better, labels[i], label)
            best = ca.fmin(best, values[i])
        return chosen, label, best

    # ---- start, simulate, linearise, condense.
    u_bar = ca.fmin(ca.fmax(warm[layout.power.tolist()], 0), 1)
    if starts_compete:
        # Also start with the power cut over the first part of the horizon: holding
        # at the top of a reversal is a local minimum of the plan (the wire moves
        # only after ~26 °C of cooling, which no small step shows). And from the
        # quasi-static inverse of the model along the reference: it knows where the
        # wire must be cooled or heated to, which the shifted plan, refined one step
        # per sample, learns too late at fast reversals.
        bases = [u_bar]
        if s.feedforward_start:
            feedforward = feedforward_function(formulation.model, formulation.params,
                                               formulation.limits.vmax,
                                               formulation.temperature_limit, n)
            bases.append(feedforward(reference[:-1].T, reference[1:].T).T)
        cut = [max(1, round(f * n)) for f in s.coast_fractions]
        candidates = ([ca.vertcat(ca.DM.zeros(m), u_bar[m:]) for m in cut] + bases[1:]
                      + [ca.vertcat(ca.DM.zeros(m), b[m:]) for b in bases[1:] for m in cut])
        starts = ca.horzcat(u_bar, *candidates)
        start_w = simulate(starts, mapped=True)
        start_merit = merit.map(starts.shape[1])(start_w, parameters)
        # The chosen start and its simulation (the linearisation point's node states:
        # the linearisation below need not integrate the smoothed flow again).
        chosen, _, _ = best_of(ca.vertcat(starts[:, 1:], start_w[:, 1:]), start_merit[1:],
                            ca.vertcat(u_bar, start_w[:, 0]), start_merit[0])
        u_bar, w_start = chosen[:n], chosen[n:]
        simulated = [x0] + [w_start[node_rows[2 * k:2 * k + 2].tolist()]
                            for k in range(1, n + 1)]
    else:
        simulated = None
    nodes, sensitivity = [x0], ca.MX(2, n)
    sensitivities, heating = [sensitivity], []
    for k in range(n):
        if simulated is not None:
            jacobian, length = linearise[k]
            x_next = simulated[k + 1]
            a_k, b_k, *heats = jacobian(nodes[-1], x_next, u_bar[k], length,
                                        reference[k + 1], *disturbance)
        else:
            stage, length = flow_jac[k]
            x_next, a_k, b_k, *heats = stage(nodes[-1], u_bar[k], length, reference[k + 1],
                                             *disturbance)
        nodes.append(x_next)
        heating += heats
        # structurally sparse: x_{k+1} depends on u_0..u_k only, so the products of
        # the condensing skip the zeros above the diagonal
        unit = ca.DM(ca.Sparsity.triplet(1, n, [0], [k]), 1.0)
        sensitivity = ca.mtimes(a_k, sensitivity) + ca.mtimes(b_k, unit)
        sensitivities.append(sensitivity)
    w_bar = nlp_vector(nodes, u_bar)
    # dw = Z d, d in free order; the slacks' own sensitivity is the identity.
    z = ca.mtimes(ca.horzcat(ca.mtimes(place_x, ca.vertcat(*sensitivities)) + place_u,
                             place_s), to_free)
    r_bar, jac_r = residuals(w_bar, parameters)
    jz = ca.mtimes(jac_r, z)
    g_in = path(w_bar, parameters)
    w_bar_free = w_bar[free.tolist()]
    warm_lam_x, warm_lam_g = warm[n_w:2 * n_w], warm[2 * n_w:2 * n_w + n_g]
    hessian = 2 * ca.mtimes(jz.T, jz) + s.regularisation * ca.DM.eye(n_f)
    gradient = 2 * ca.mtimes(jz.T, r_bar) + ca.mtimes(z.T, c)
    a_in = ca.mtimes(a_path, z)
    lb_in = ca.DM(layout.lbg[inequality]) - g_in
    ub_in = ca.DM(layout.ubg[inequality]) - g_in
    box = {"lbx": ca.DM(layout.lbx[free]) - w_bar_free,
           "ubx": ca.DM(layout.ubx[free]) - w_bar_free, "x0": ca.DM.zeros(n_f),
           "lam_x0": warm_lam_x[free.tolist()] if s.dual_warm_start else ca.DM.zeros(n_f)}
    lam_a0 = (warm_lam_g[inequality.tolist()] if s.dual_warm_start
              else ca.DM.zeros(inequality.size))
    qp_arguments = dict(h=hessian, g=gradient, a=a_in, lba=lb_in, uba=ub_in,
                        lbx=box["lbx"], ubx=box["ubx"], x0=box["x0"],
                        lam_x0=box["lam_x0"], lam_a0=lam_a0)
    result = qp(**qp_arguments)
    d_free, lam_free, lam_in = result["x"], result["lam_x"], result["lam_a"]

    # ---- check the QP, line search, shift.
    qp_residual = _qp_residual(hessian, gradient, a_in, lb_in, ub_in, d_free, lam_free, lam_in)
    du = ca.mtimes(place_u.T, ca.mtimes(z, d_free))
    if s.line_search:
        steps = tuple(s.step_lengths)
        lengths = ca.DM(steps).T

        def trials(direction, start=u_bar):
            """The inputs of the trial steps from ``start`` along ``direction`` (N × steps)."""
            return ca.fmin(ca.fmax(ca.repmat(start, 1, lengths.numel())
                                   + ca.mtimes(direction, lengths), 0), 1)

        trial_w = simulate(trials(du), mapped=True)
        trial_merit = merit.map(len(steps))(trial_w, parameters)
        start_merit = merit(w_bar, parameters)
        w_new, step_length, best = best_of(trial_w, trial_merit, w_bar, start_merit, steps)
        if s.branch_constraints != "off":
            # The branch step only on a slow reference: one that spans at most
            # ``branch_span`` over the horizon (docs/nmpc.md, "Slow references"); with
            # "fallback" only where the free step keeps the start. Elsewhere its QP and
            # trials are not evaluated (a Switch: an if_else evaluates both sides).
            slow = ca.mmax(reference) - ca.mmin(reference) <= s.branch_span
            if s.branch_constraints == "compete":
                needed, first_value = slow, best
            else:  # "fallback": the branch step only where the free one keeps the start
                needed, first_value = ca.logic_and(ca.logic_not(step_length > 0), slow), \
                    start_merit
            outer = {
                "h": hessian, "g": gradient, "a": a_in, "lba": lb_in, "uba": ub_in,
                "lbx": box["lbx"], "ubx": box["ubx"], "lam_x0": box["lam_x0"],
                "lam_a0": lam_a0, "z": z, "u_bar": u_bar, "x0": x0,
                "parameters": parameters,
                "temperatures": ca.vertcat(*[node[0] for node in nodes]),
                "rows": ca.vertcat(*[g[0, :] for g in sensitivities]),
                "heating": ca.vertcat(*heating), "first": w_new, "first_value": first_value,
                "first_label": step_length, "free_residual": qp_residual,
                "free_lam_x": lam_free, "free_lam_a": lam_in,
                **{f"d{i}": d for i, d in enumerate(disturbance)}}
            inner = {key: ca.MX.sym(key, value.sparsity()) for key, value in outer.items()}
            held = [inner[f"d{i}"] for i in range(len(disturbance))]
            rows = [inner["rows"][k, :] for k in range(n + 1)]
            temperatures = [inner["temperatures"][k] for k in range(n + 1)]
            # The same QP with each interval kept on the branch its Jacobians were
            # taken on (valid there), its steps simulated; used only if that QP solved.
            a_b, lb_b, ub_b = _branch_rows(temperatures, rows,
                                           [inner["heating"][k] for k in range(n)], to_free)
            a_b, lb_b, ub_b = (ca.vertcat(inner["a"], a_b), ca.vertcat(inner["lba"], lb_b),
                               ca.vertcat(inner["uba"], ub_b))
            result_b = qp_branch(h=inner["h"], g=inner["g"], a=a_b, lba=lb_b, uba=ub_b,
                                 lam_a0=ca.vertcat(inner["lam_a0"], ca.DM.zeros(n)),
                                 lbx=inner["lbx"], ubx=inner["ubx"], x0=box["x0"],
                                 lam_x0=inner["lam_x0"])
            residual_b = _qp_residual(inner["h"], inner["g"], a_b, lb_b, ub_b, result_b["x"],
                                      result_b["lam_x"], result_b["lam_a"])
            solved_b = residual_b <= QP_RESIDUAL_TOLERANCE
            du_b = ca.mtimes(place_u.T, ca.mtimes(inner["z"], result_b["x"]))
            trial_b = simulate(trials(du_b, inner["u_bar"]), mapped=True, start=inner["x0"],
                               held=held)
            merit_b = ca.if_else(solved_b, merit.map(len(steps))(trial_b, inner["parameters"]),
                                 ca.DM.inf(1, len(steps)))
            w_b, step_b, _ = best_of(trial_b, merit_b, inner["first"], inner["first_value"],
                                     steps, inner["first_label"])
            # 1 where a branch step won (the same comparisons): then the step reports
            # that QP's residual and multipliers (the branch rows' own dropped), else
            # the free QP's, passed through unchanged.
            _, applied, _ = best_of(trial_b, merit_b, inner["first"], inner["first_value"],
                                    (1.0,) * len(steps), ca.MX(0.0))
            free_report = [inner["free_residual"], inner["free_lam_x"], inner["free_lam_a"]]
            report = _switch("rti_branch_report", applied, [
                residual_b, result_b["lam_x"], result_b["lam_a"][:inequality.size]],
                free_report)
            outputs = ["w", "step_length", "qp_residual", "lam_x", "lam_a"]
            names = list(inner)
            branch_case = ca.Function("rti_branch_step", list(inner.values()),
                                      [w_b, step_b, *report], names, outputs)
            keep_case = ca.Function("rti_branch_skipped", list(inner.values()),
                                    [inner["first"], inner["first_label"], *free_report],
                                    names, outputs)
            w_new, step_length, qp_residual, lam_free, lam_in = ca.Function.if_else(
                "rti_branch", branch_case, keep_case)(needed, *outer.values())
    else:
        w_new = simulate(ca.fmin(ca.fmax(u_bar + du, 0), 1))
        step_length = ca.MX(1.0)
    u0 = w_new[int(layout.power[0])]
    lam_x = ca.mtimes(_selection(n_w, free), lam_free)
    lam_g = ca.mtimes(_selection(n_g, inequality), lam_in)  # defect duals unused here
    mw, mg = (ca.sparsify(ca.DM(mat)) for mat in shift)
    direction = ca.Function(
        "rti_direction", [state, reference, warm], [w_bar, ca.mtimes(z, d_free)],
        ["state", "reference", "warm"], ["w_bar", "dw"])
    qp_inputs = ca.Function(
        "rti_qp_inputs", [state, reference, warm], list(qp_arguments.values()),
        ["state", "reference", "warm"], list(qp_arguments))
    step = ca.Function("rti_step", [state, reference, warm], [
        formulation.limits.vmax * ca.sqrt(u0),
        ca.vertcat(ca.mtimes(mw, w_new), ca.mtimes(mw, lam_x), ca.mtimes(mg, lam_g), u0),
        ca.vertcat(w_new, lam_x, lam_g, u0), qp_residual, step_length],
        ["state", "reference", "warm"],
        ["voltage", "warm_next", "solution", "qp_residual", "step_length"])
    return RTISolver(step=step, direction=direction, qp=qp, qp_inputs=qp_inputs,
                     evaluate=RTIStepBuffer(step))

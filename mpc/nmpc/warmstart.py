"""Warm starts of the NMPC: the first guess, the shift by one sample and the fallback.

A warm start is ``[w (n_w), λ_x (n_w), λ_g (n_g), u_previous]``
(:attr:`~mpc.nmpc.formulation.NMPCLayout.n_warm` long). Every solver returns the
next one shifted by :func:`shift_matrices`; when a solve fails, the controller (and
the generated C) applies :func:`fallback_function`: the previous plan, shifted.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .formulation import Formulation, NMPCLayout

__all__ = ["T_WARM_BOX", "initial_warm_start", "shift_matrices", "shift", "warm_primal",
           "warm_primal_expression", "fallback_function"]

#: Sane box for the warm-start states [°C]: a wild QP step must not poison the next
#: linearisation (exp/erf overflow); the measured x_0 is never clipped in T.
T_WARM_BOX = (-50.0, 300.0)


def initial_warm_start(formulation: Formulation, state) -> np.ndarray:
    """A warm-start vector for the first solve from ``state = (T, ξ)``.

    The primal guess holds the state with u = 0 (a consistent, feasible plan);
    the duals are zero. The dead zone is handled by the formulation (power
    input and temperature guide), not by this guess.

    Parameters
    ----------
    formulation : Formulation
        The problem.
    state : array_like
        (T [°C], ξ) (further entries, the offset-free NMPC's disturbance, are ignored).

    Returns
    -------
    ndarray
        ``[w (n_w), λ_x (n_w), λ_g (n_g), u_previous]``.
    """
    layout = formulation.layout
    state = np.asarray(state, dtype=float).ravel()[:2]
    w = np.zeros(layout.n_w)
    n, sw = layout.horizon, layout.stage_w
    helper = np.asarray(formulation.symbols.discretisation.helper_guess(state, 0.0),
                        dtype=float)
    for k in range(n):
        base = k * sw
        w[base:base + 2] = state
        w[base + 4:base + sw] = helper
    w[n * sw:n * sw + 2] = state
    return np.concatenate([w, np.zeros(layout.n_w + layout.n_g), [0.0]])


def shift_matrices(layout: NMPCLayout, node_times, sample_time: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Linear maps (M_w, M_g) moving a solution one sample Ts later in time.

    New node j sits at old time ``node_times[j] + Ts``: states, slacks and their
    multipliers are interpolated between the old nodes around it; inputs,
    helpers and defect multipliers come from the old interval containing it.
    On a uniform grid this is the classic block shift (last block repeated).

    Parameters
    ----------
    layout : NMPCLayout
        The stage layout.
    node_times : array_like
        The N + 1 node times from now [s].
    sample_time : float
        Ts [s].

    Returns
    -------
    (ndarray, ndarray)
        M_w (n_w × n_w) and M_g (n_g × n_g).
    """
    n, sw, sg = layout.horizon, layout.stage_w, layout.stage_g
    old = np.asarray(node_times, dtype=float)
    new = np.minimum(old + sample_time, old[-1])
    mw = np.zeros((layout.n_w, layout.n_w))
    mg = np.zeros((layout.n_g, layout.n_g))

    def node_weights(t):
        i = min(int(np.searchsorted(old, t, side="right")) - 1, n - 1)
        a = (t - old[i]) / (old[i + 1] - old[i])
        return [(i, 1.0 - a), (i + 1, a)]

    for j in range(n + 1):
        for i, weight in node_weights(new[j]):
            for r in (0, 1):  # T, ξ
                mw[j * sw + r, i * sw + r] += weight
            slack_new = j * sw + 3 if j < n else n * sw + 2
            slack_old = i * sw + 3 if i < n else n * sw + 2
            mw[slack_new, slack_old] += weight
            mg[j * sg, i * sg] += weight  # path constraint of the node
        if j < n:
            source = min(int(np.searchsorted(old, new[j], side="right")) - 1, n - 1)
            mw[j * sw + 2, source * sw + 2] = 1.0  # input
            for r in range(4, sw):  # helpers
                mw[j * sw + r, source * sw + r] = 1.0
            for r in range(1, sg):  # defects
                mg[j * sg + r, source * sg + r] = 1.0
    return mw, mg


def shift(layout: NMPCLayout, matrices, warm) -> np.ndarray:
    """Shift a warm-start vector by one sample (primal and dual).

    Parameters
    ----------
    layout : NMPCLayout
        Sizes of the blocks.
    matrices : (ndarray, ndarray)
        :func:`shift_matrices`.
    warm : array_like
        ``[w, λ_x, λ_g, u_previous]``.

    Returns
    -------
    ndarray
    """
    warm = np.asarray(warm, dtype=float)
    mw, mg = matrices
    w, lam_x, lam_g = np.split(warm[:-1], [layout.n_w, 2 * layout.n_w])
    return np.concatenate([mw @ w, mw @ lam_x, mg @ lam_g, warm[-1:]])


def warm_primal(layout: NMPCLayout, state, warm) -> np.ndarray:
    """The primal warm start with x_0 = state and the node states kept sane.

    Parameters
    ----------
    layout : NMPCLayout
        Indices of the node states.
    state : array_like
        (T, ξ), replaces x_0.
    warm : array_like
        A warm start (its first n_w entries are used).

    Returns
    -------
    ndarray
        n_w.
    """
    w0 = np.array(warm[:layout.n_w], dtype=float)
    w0[layout.temperature] = np.clip(w0[layout.temperature], *T_WARM_BOX)
    w0[layout.martensite] = np.clip(w0[layout.martensite], 0.0, 1.0)
    w0[:2] = state
    return w0


def warm_primal_expression(layout: NMPCLayout, state, primal):
    """:func:`warm_primal` on CasADi symbols (``state`` already clipped).

    Parameters
    ----------
    layout : NMPCLayout
        Indices of the node states.
    state : casadi.MX
        (T, ξ), replaces x_0.
    primal : casadi.MX
        The primal part of a warm start (n_w).

    Returns
    -------
    casadi.MX
    """
    low = np.full(layout.n_w, -1e300)
    high = np.full(layout.n_w, 1e300)
    low[layout.temperature], high[layout.temperature] = T_WARM_BOX
    low[layout.martensite], high[layout.martensite] = 0.0, 1.0
    w0 = ca.fmin(ca.fmax(primal, ca.DM(low)), ca.DM(high))
    return ca.vertcat(state, w0[2:])


def fallback_function(layout: NMPCLayout, matrices, vmax: float) -> ca.Function:
    """``nmpc_fallback(warm) -> (voltage, warm_next)``: the step after a failed solve.

    The previous plan, shifted, is still a good open-loop guess: apply its first
    input (clipped to [0, 1]) and shift it by one sample, with ``u_previous`` the
    input applied. The Python controller calls this Function on a failure; the
    generated C can call the same one.

    Parameters
    ----------
    layout : NMPCLayout
        Sizes and the index of u_0.
    matrices : (ndarray, ndarray)
        :func:`shift_matrices`.
    vmax : float
        [V].

    Returns
    -------
    casadi.Function
        MX, input ``warm`` (n_warm), outputs ``voltage`` [V] and ``warm_next``.
    """
    n_w, n_g = layout.n_w, layout.n_g
    warm = ca.MX.sym("warm", layout.n_warm)
    u_kept = ca.fmin(ca.fmax(warm[int(layout.power[0])], 0), 1)
    voltage = vmax * ca.sqrt(u_kept)
    mw, mg = (ca.sparsify(ca.DM(m)) for m in matrices)
    warm_next = ca.vertcat(ca.mtimes(mw, warm[:n_w]), ca.mtimes(mw, warm[n_w:2 * n_w]),
                           ca.mtimes(mg, warm[2 * n_w:2 * n_w + n_g]), (voltage / vmax) ** 2)
    return ca.Function("nmpc_fallback", [warm], [voltage, warm_next], ["warm"],
                       ["voltage", "warm_next"])

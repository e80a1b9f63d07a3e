"""Channel noise σ and the weighted residuals ``r / σ`` of a fit.

The weights start from a model-free estimate of each channel's noise
(:func:`data_noise`, or the user's ``FitSettings.sigma``); after a first
solve, the channels without a given σ are re-estimated from the residuals
(:func:`estimated_sigma`) and the fit is re-weighted.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["data_noise", "initial_sigma", "estimated_sigma", "weighted_residuals"]


def data_noise(experiments, channels) -> dict:
    """Noise of each channel estimated from the data alone (robust, from differences).

    σ ≈ 1.4826 · MAD(Δy) / √2 over consecutive measured samples, pooled over
    experiments: a model-free start for the weights before residuals exist.

    Parameters
    ----------
    experiments : list of ExperimentData
        The prepared logs.
    channels : list of str
        Fitted channels.

    Returns
    -------
    dict of str to float
    """
    out = {}
    for c in channels:
        diffs = []
        scale = 0.0
        for e in experiments:
            if c in e.measured:
                idx, values = e.measured[c]
                consecutive = np.diff(idx) == 1
                diffs.append(np.diff(values)[consecutive])
                scale = max(scale, float(np.ptp(values)) if len(values) else 0.0)
        d = np.concatenate(diffs) if diffs else np.zeros(0)
        sigma = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2) if len(
            d) else 0.0
        out[c] = max(sigma, 1e-6 * scale, 1e-12)
    return out


def initial_sigma(problem, given: dict) -> dict:
    """Noise per channel before any solve: ``given`` where set, else :func:`data_noise`.

    Parameters
    ----------
    problem : FitProblem
        The problem (its channels and data).
    given : dict of str to float
        User noise per channel (``FitSettings.sigma``).

    Returns
    -------
    dict of str to float
    """
    return {c: float(given.get(c, s)) for c, s in problem.data_noise().items()}


def estimated_sigma(problem, u, given: dict) -> dict:
    """Noise per channel re-estimated from the residuals at ``u`` (``given`` kept).

    σ_c = √(Σ r² / dof_c), where the channel's degrees of freedom are its sample
    count less its share of the unknowns, floored at 10⁻⁹ of the channel's range.

    Parameters
    ----------
    problem : FitProblem
        The problem.
    u : ndarray
        Unknowns (an optimum).
    given : dict of str to float
        User noise per channel, returned unchanged.

    Returns
    -------
    dict of str to float
    """
    r = problem.raw_residuals(u)
    counts = problem.channel_counts()
    total = sum(counts.values())
    sigma = {}
    for c in problem.channels:
        if c in given:
            sigma[c] = float(given[c])
            continue
        res = np.concatenate([r[sl] for _, ch, sl in problem.layout if ch == c])
        dof = max(counts[c] - problem.n_unknowns * counts[c] / total, 1.0)
        scale = max((float(np.ptp(v)) for e in problem.experiments
                     for ch, (_, v) in e.measured.items() if ch == c), default=1.0)
        sigma[c] = max(math.sqrt(float(res @ res) / dof), 1e-9 * max(scale, 1e-3))
    return sigma


def weighted_residuals(problem, sigma: dict):
    """The residual function of the weighted least squares, ``r / σ`` and its Jacobian.

    Parameters
    ----------
    problem : FitProblem
        The problem.
    sigma : dict of str to float
        Noise per fitted channel.

    Returns
    -------
    callable
        ``fun(u, jacobian)``: ``r_w`` (``jacobian=False``) or ``(r_w, J_w)``.
    """
    weights = problem.weights(sigma)

    def fun(u, jacobian):
        if jacobian:
            r, jac = problem.raw_residuals(u, jacobian=True)
            return r * weights, jac * weights[:, None]
        return problem.raw_residuals(u) * weights

    return fun

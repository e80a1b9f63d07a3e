"""Deterministic multi-start points spread inside the bounds."""

from __future__ import annotations

import numpy as np

from .inputs import FitInputError

__all__ = ["start_points"]


def start_points(problem, n_starts: int, seed: int = 0, max_tries: int = 200) -> list[np.ndarray]:
    """Start vectors for a multi-start fit.

    The first start is the given parameter set. The others are drawn with
    ``numpy.random.default_rng(seed)`` in a Latin hypercube over the bounds:
    log-uniform for a positive interval spanning a factor 10 or more, uniform
    otherwise. Draws that give an invalid parameter set (e.g. μ+ ≤ μ−) are
    redrawn. Offsets start at their least-squares value for each start.

    Parameters
    ----------
    problem : FitProblem
        The problem (bounds, start vector, validity, offsets).
    n_starts : int
        Number of starts (≥ 1).
    seed : int
        Seed; the same seed gives the same starts.
    max_tries : int
        Redraws allowed per start before giving up on it.

    Returns
    -------
    list of ndarray
        Unknown vectors ``u`` (at most ``n_starts``).

    Raises
    ------
    FitInputError
        If ``n_starts`` < 1.
    """
    if n_starts < 1:
        raise FitInputError(f"--starts must be at least 1, got {n_starts}")
    starts = [problem.start_vector()]
    if n_starts == 1:
        return starts
    rng = np.random.default_rng(seed)
    n_z = problem.n_z
    lo, hi = problem.lower[:n_z], problem.upper[:n_z]
    log_scale = (lo > 0) & (hi / np.where(lo > 0, lo, 1.0) >= 10.0)
    m = n_starts - 1
    # Latin hypercube: one stratum per start and dimension, strata permuted per dimension
    strata = np.stack([rng.permutation(m) for _ in range(n_z)], axis=1)
    for k in range(m):
        for _ in range(max_tries):
            q = (strata[k] + rng.random(n_z)) / m
            z = np.where(log_scale, np.exp(np.log(np.where(lo > 0, lo, 1.0)) + q * np.log(
                np.where(lo > 0, hi / np.where(lo > 0, lo, 1.0), 1.0))), lo + q * (hi - lo))
            u = starts[0].copy()
            u[:n_z] = z
            if problem.is_valid(u):
                starts.append(problem.best_offsets(u) if problem.offset_keys else u)
                break
            strata[k] = rng.integers(0, m, n_z)
    return starts

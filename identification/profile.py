"""Profile likelihood of one estimated parameter."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sma_casadi.data import finite_or_none

from .inputs import FitInputError
from .single_shooting import solve

__all__ = ["ProfileResult", "profile_likelihood"]

#: 95 % quantile of χ² with one degree of freedom.
CHI2_95 = 3.841458820694124


@dataclass
class ProfileResult:
    """Profile of Δχ² = 2 (cost − cost_min) along one parameter, the others re-fitted.

    Attributes
    ----------
    name : str
        The profiled parameter.
    values : ndarray
        Grid of the profiled parameter.
    delta_chi2 : ndarray
        2 × cost increase over the optimum at each grid value.
    optimum, std : float
        Estimate and its Fisher-information std.
    threshold : float
        χ²₁ 95 % quantile (3.84).
    ci95 : (float or None, float or None)
        Where the profile crosses the threshold (None if it does not on that side).
    """

    name: str
    values: np.ndarray
    delta_chi2: np.ndarray
    optimum: float
    std: float
    threshold: float = CHI2_95
    ci95: tuple = (None, None)

    def to_dict(self) -> dict:
        """JSON-ready dictionary.

        Returns
        -------
        dict
            ``values``, ``delta_chi2``, ``optimum``, ``std``, ``threshold``, ``ci95``;
            non-finite numbers as ``None``.
        """
        num = finite_or_none
        return {"values": [float(v) for v in self.values],
                "delta_chi2": [num(d) for d in self.delta_chi2],
                "optimum": num(self.optimum), "std": num(self.std),
                "threshold": self.threshold, "ci95": [num(self.ci95[0]), num(self.ci95[1])]}

    def plot(self, path=None):
        """Plot Δχ² against the parameter.

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there (atomically).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plots import plot_profile

        return plot_profile(self, path)


def _crossing(x, y, threshold, side):
    order = range(len(x) - 1) if side > 0 else range(len(x) - 2, -1, -1)
    for i in order:
        a, b = (i, i + 1) if side > 0 else (i + 1, i)
        if y[a] < threshold <= y[b] and np.isfinite(y[b]):
            return float(x[a] + (threshold - y[a]) * (x[b] - x[a]) / (y[b] - y[a]))
    return None


def profile_likelihood(result, name: str, points: int = 13, span: float = 3.0) -> ProfileResult:
    """Re-fit all other unknowns with ``name`` held on a grid around its estimate.

    Parameters
    ----------
    result : FitResult
        A successful fit (its noise weights are kept).
    name : str
        An estimated parameter.
    points : int
        Grid points (odd numbers include the optimum).
    span : float
        Half-width of the grid in Fisher stds (±20 % of the value when the std
        is undefined), clipped to the bounds.

    Returns
    -------
    ProfileResult

    Raises
    ------
    FitInputError
        If ``name`` is not estimated, or the fit failed.
    """
    problem = result.problem
    if name not in problem.estimate:
        raise FitInputError(f"--profile: {name} is not estimated (estimated: "
                            f"{', '.join(problem.estimate)})")
    if not result.ok:
        raise FitInputError("--profile: the fit failed, nothing to profile")
    j = problem.estimate.index(name)
    value, std = result.values[name], result.std[name]
    half = span * std if math.isfinite(std) and std > 0 else 0.2 * max(abs(value), 1e-12)
    lo_b, hi_b = problem.bounds[name]
    grid = np.linspace(max(value - half, lo_b), min(value + half, hi_b), points)
    fixed = np.zeros(problem.n_unknowns, bool)
    fixed[j] = True
    costs = np.full(points, np.nan)
    centre = int(np.argmin(np.abs(grid - value)))
    settings = result.problem.settings
    # walk outwards from the optimum, warm-starting from the neighbour
    for direction in (range(centre, points), range(centre - 1, -1, -1)):
        u = result.u.copy()
        for k in direction:
            u[j] = grid[k] / problem.scale[j]
            settings.report(f"profile {name} = {grid[k]:.6g}")
            run = solve(problem, u, result.sigma, settings, fixed=fixed)
            if run.status != "failed":
                costs[k] = run.cost
                u = run.u.copy()
    delta = 2.0 * (costs - result.cost)
    delta = np.where(np.isfinite(delta), np.maximum(delta, 0.0), np.nan)
    i0 = int(np.nanargmin(delta)) if np.isfinite(delta).any() else centre
    lower = _crossing(grid[: i0 + 1], delta[: i0 + 1], CHI2_95, -1)
    upper = _crossing(grid[i0:], delta[i0:], CHI2_95, +1)
    return ProfileResult(name=name, values=grid, delta_chi2=delta, optimum=value, std=std,
                         ci95=(lower, upper))

"""What a fit's residuals say: whiteness, a robust covariance, RMSE per log, information criteria.

The Fisher std of :mod:`identification.uncertainty` assumes white residuals of the
estimated noise σ. A model that misses a term leaves structured residuals (lobes
seconds long), and then the Fisher std is over-confident by about √τ, τ the
integrated autocorrelation time of the residuals in samples. This module

* diagnoses every residual series (one log, one channel) with
  :func:`~identification.diagnostics.residual_diagnostics`;
* computes the block-sandwich covariance
  (:func:`~identification.diagnostics.block_sandwich_covariance`) on the weighted
  residuals and Jacobian of the fit, the rows of each log in time order (the
  channels of one sample next to each other), blocks ≥ 5τ long: it equals the
  Fisher covariance for white residuals and widens with their structure;
* fits a Gaussian-process model discrepancy per channel
  (:func:`~identification.discrepancy.discrepancy_covariance`, REML at the optimum) and
  gives the covariance of the estimate under it — the interval that can widen for a
  bias, not only for correlated noise;
* reports the train RMSE per log and channel and the Gaussian information criteria.

The information criteria use the Gaussian log-likelihood with the reported σ per
channel, ``log L = −Σ_c [n_c/2 · log(2π σ_c²)] − ½ Σ (r/σ)²``, ``k`` the unknowns
(parameters, offsets, initial temperatures) plus one per estimated σ:
``AIC = 2k − 2 log L``, ``BIC = k log n − 2 log L``. They are comparable only between
variants fitted to the same data (same logs, channels and samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .diagnostics import SeriesDiagnostic, block_sandwich_covariance, residual_diagnostics
from .discrepancy import DiscrepancyResult, DiscrepancySettings, discrepancy_covariance
from .state_discrepancy import (
    StateDiscrepancyResult,
    StateDiscrepancySettings,
    state_discrepancy_covariance,
)

__all__ = ["ResidualReport", "residual_report", "discrepancy_report",
           "state_discrepancy_report", "STATE_COORDINATES", "information_criteria",
           "experiment_rmse", "structured_warnings"]

#: The model states the state-coordinate discrepancy is a function of (OUTPUT_NAMES rows).
STATE_COORDINATES = ("temperature_C", "martensite_fraction")


@dataclass
class ResidualReport:
    """Residual diagnostics, robust uncertainty and model-comparison figures of a fit.

    Attributes
    ----------
    diagnostics : list of SeriesDiagnostic
        One per log and fitted channel measured in it.
    robust_std : ndarray
        Block-sandwich std of each estimated parameter (physical units, NaN where
        the Fisher information is singular).
    robust_nuisance_std : ndarray
        The same for the offsets, then the initial temperatures.
    experiment_rmse : list of dict
        Per experiment, ``{channel: rmse}`` of the train residuals (CSV units).
    information_criteria : dict
        ``{"n", "k", "log_likelihood", "aic", "bic"}``.
    warnings : list of str
        Structured-residual warnings (one line each).
    residuals : ndarray or None
        The unweighted residuals at the optimum these figures come from
        (:meth:`FitProblem.raw_residuals`), kept so that nothing simulates the logs again.
    discrepancy_source : tuple or None
        ``(problem, u, sigma, jacobian)`` of the fit: the Gaussian-process discrepancy
        (:attr:`discrepancy`) is computed from them on first use, so that a fit whose
        caller never asks for it does not pay for it.
    """

    diagnostics: list[SeriesDiagnostic]
    robust_std: np.ndarray
    robust_nuisance_std: np.ndarray
    experiment_rmse: list
    information_criteria: dict
    warnings: list = field(default_factory=list)
    residuals: np.ndarray | None = None
    discrepancy_source: tuple | None = None
    _discrepancy: DiscrepancyResult | None = field(default=None, init=False, repr=False)
    _state_discrepancy: StateDiscrepancyResult | None = field(default=None, init=False,
                                                              repr=False)

    @property
    def discrepancy(self) -> DiscrepancyResult | None:
        """The fitted discrepancy (s, ℓ, σ per channel, covariances of the unknowns ``u``).

        Computed on first use (:func:`discrepancy_report`), then kept; ``None`` without
        ``discrepancy_source``.
        """
        if self._discrepancy is None and self.discrepancy_source is not None:
            problem, u, sigma, jacobian = self.discrepancy_source
            with np.errstate(all="ignore"):
                self._discrepancy = discrepancy_report(problem, u, sigma, jacobian,
                                                       self.residuals)
        return self._discrepancy

    @property
    def state_discrepancy(self) -> StateDiscrepancyResult | None:
        """The discrepancy as a function of the model's state (temperature, martensite fraction).

        Exploratory, not in FIT.json or the summary: on the coverage cases and the rig
        logs of ``docs/identification.md`` ("Coverage under model error") it widened
        the intervals 7–1700× Fisher (δ(ξ) on position is confounded with the stroke
        and the transformation curves). Computed on first use
        (:func:`state_discrepancy_report`), then kept; ``None`` without
        ``discrepancy_source``.
        """
        if self._state_discrepancy is None and self.discrepancy_source is not None:
            problem, u, sigma, jacobian = self.discrepancy_source
            with np.errstate(all="ignore"):
                self._state_discrepancy = state_discrepancy_report(problem, u, sigma, jacobian,
                                                                   self.residuals)
        return self._state_discrepancy

    def _discrepancy_std(self, gls: bool, state: bool = False) -> np.ndarray | None:
        """Std of each estimated parameter (physical units) under the discrepancy."""
        disc = self.state_discrepancy if state else self.discrepancy
        if disc is None:
            return None
        problem = self.discrepancy_source[0]
        cov = disc.covariance_gls if gls else disc.covariance
        return _std(cov, problem.n_unknowns)[: problem.n_z] * np.asarray(problem.scale)

    @property
    def discrepancy_std(self) -> np.ndarray | None:
        """Std of each estimated parameter under the discrepancy (of the reported estimate)."""
        return self._discrepancy_std(gls=False)

    @property
    def discrepancy_gls_std(self) -> np.ndarray | None:
        """The same for the GLS estimate."""
        return self._discrepancy_std(gls=True)

    @property
    def state_discrepancy_std(self) -> np.ndarray | None:
        """Std of each estimated parameter under the state-coordinate discrepancy (exploratory)."""
        return self._discrepancy_std(gls=False, state=True)

    @property
    def structured(self) -> bool:
        """Whether any residual series is structured."""
        return any(d.structured for d in self.diagnostics)


def experiment_rmse(problem, r) -> list[dict]:
    """Root-mean-square residual per experiment and channel.

    Parameters
    ----------
    problem : FitProblem
        The problem (its residual layout).
    r : ndarray
        Unweighted residuals (:meth:`FitProblem.raw_residuals`).

    Returns
    -------
    list of dict
        One ``{channel: rmse}`` per experiment, in the problem's order.
    """
    out = [{} for _ in problem.experiments]
    for i, channel, sl in problem.layout:
        out[i][channel] = float(np.sqrt(np.mean(r[sl] ** 2)))
    return out


def information_criteria(problem, r, sigma: dict, estimated_sigma: int) -> dict:
    """Gaussian log-likelihood, AIC and BIC of a fit (module docstring).

    Parameters
    ----------
    problem : FitProblem
        The problem (layout, number of unknowns).
    r : ndarray
        Unweighted residuals.
    sigma : dict of str to float
        Noise σ per channel used for the weights.
    estimated_sigma : int
        Number of channels whose σ was estimated (counted in ``k``).

    Returns
    -------
    dict
        ``{"n", "k", "log_likelihood", "aic", "bic"}``.
    """
    n = int(problem.n_residuals)
    k = int(problem.n_unknowns + estimated_sigma)
    log_l = 0.0
    for _, channel, sl in problem.layout:
        s = float(sigma[channel])
        part = r[sl]
        log_l -= 0.5 * len(part) * math.log(2.0 * math.pi * s * s)
        log_l -= 0.5 * float(part @ part) / (s * s)
    return {"n": n, "k": k, "log_likelihood": log_l, "aic": 2.0 * k - 2.0 * log_l,
            "bic": k * math.log(max(n, 1)) - 2.0 * log_l}


def _time_ordered_rows(problem) -> list[np.ndarray]:
    """Per experiment, the residual rows sorted by sample (channels of a sample adjacent)."""
    rows: list[list] = [[] for _ in problem.experiments]
    for i, channel, sl in problem.layout:
        idx = problem.experiments[i].measured[channel][0]
        rows[i].append((idx, np.arange(sl.start, sl.stop)))
    out = []
    for parts in rows:
        if not parts:
            out.append(np.zeros(0, dtype=int))
            continue
        samples = np.concatenate([p[0] for p in parts])
        positions = np.concatenate([p[1] for p in parts])
        out.append(positions[np.argsort(samples, kind="stable")])
    return out


def structured_warnings(diagnostics: list[SeriesDiagnostic], limit: int = 3,
                        remedy: str = "use std_robust / ci95_robust (block sandwich) or a "
                                      "profile") -> list[str]:
    """One warning per structured series (the worst ``limit``), then a count of the others.

    Parameters
    ----------
    diagnostics : list of SeriesDiagnostic
        Residual diagnostics.
    limit : int
        Series named individually.
    remedy : str
        What the warning tells the reader to use instead of the Fisher std.

    Returns
    -------
    list of str
    """
    bad = sorted((d for d in diagnostics if d.structured), key=lambda d: -d.integrated_time)
    out = []
    for d in bad[:limit]:
        out.append(f"residuals of {d.log} {d.channel} are structured (integrated autocorrelation "
                   f"time {d.integrated_time:.3g} samples, lag-1 {d.lag1:+.2f}, "
                   f"{d.effective_samples:.0f} effective of {d.samples} samples): the model "
                   "misses something there and the Fisher std, which assumes white residuals, "
                   f"is over-confident by ≈ √τ = {math.sqrt(d.integrated_time):.2g}×; "
                   + remedy)
    if len(bad) > limit:
        out.append(f"{len(bad) - limit} more residual series are structured (see \"residuals\")")
    return out


def _std(cov: np.ndarray, p: int) -> np.ndarray:
    """Square roots of a covariance's diagonal (NaN where negative or malformed)."""
    diag = np.diag(cov) if cov.shape == (p, p) else np.full(p, np.nan)
    return np.sqrt(np.where(diag >= 0, diag, np.nan))


def discrepancy_report(problem, u, sigma: dict, jacobian, r=None,
                       settings: DiscrepancySettings | None = None) -> DiscrepancyResult:
    """The Gaussian-process discrepancy covariance of a fit (all unknowns, weighted units).

    Parameters
    ----------
    problem : FitProblem
        The problem solved.
    u : ndarray
        Unknowns at the optimum.
    sigma : dict of str to float
        Noise σ per channel of the weights.
    jacobian : ndarray
        Weighted residual Jacobian at ``u`` with ``sigma``.
    r : ndarray, optional
        Unweighted residuals at ``u`` (default: computed).
    settings : DiscrepancySettings, optional
        Kernel and approximation (default Matérn-3/2).

    Returns
    -------
    DiscrepancyResult
        Covariances of the scaled unknowns ``u``; s and σ in channel units.
    """
    series = _series(problem, u, sigma, jacobian, r,
                     lambda i, samples: problem.experiments[i].time[samples])
    return discrepancy_covariance(series, settings,
                                  scales={c: float(sigma[c]) for c in problem.channels})


def _series(problem, u, sigma: dict, jacobian, r, coordinate) -> list:
    """``(channel, coordinate, weighted residuals, Jacobian rows)`` per log and channel,
    ``coordinate(log index, its measured sample indices)`` the discrepancy's argument."""
    r = problem.raw_residuals(u) if r is None else r
    rw = r * problem.weights(sigma)
    return [(channel, coordinate(i, problem.experiments[i].measured[channel][0]), rw[sl],
             jacobian[sl]) for i, channel, sl in problem.layout]


def state_discrepancy_report(problem, u, sigma: dict, jacobian, r=None,
                             settings: StateDiscrepancySettings | None = None,
                             coordinates=STATE_COORDINATES) -> StateDiscrepancyResult:
    """The discrepancy δ(state) of a fit: one function of the model's state per channel.

    The coordinates are the fitted model's own states at each measured sample
    (:meth:`FitProblem.outputs`, one simulation per log), pooled over the logs; see
    :func:`~identification.state_discrepancy.state_discrepancy_covariance`.

    Parameters
    ----------
    problem : FitProblem
        The problem solved.
    u : ndarray
        Unknowns at the optimum.
    sigma : dict of str to float
        Noise σ per channel of the weights.
    jacobian : ndarray
        Weighted residual Jacobian at ``u`` with ``sigma``.
    r : ndarray, optional
        Unweighted residuals at ``u`` (default: computed).
    settings : StateDiscrepancySettings, optional
        Kernel, basis, grid.
    coordinates : sequence of str
        Rows of :data:`sma_casadi.model.OUTPUT_NAMES` used as coordinates (default
        temperature and martensite fraction, the model's state).

    Returns
    -------
    StateDiscrepancyResult
        Covariances of the scaled unknowns ``u``; s and σ in channel units.
    """
    from sma_casadi.model import OUTPUT_NAMES

    rows = [OUTPUT_NAMES.index(c) for c in coordinates]
    states = [np.asarray(problem.outputs(u, i))[rows] for i in range(len(problem.experiments))]
    series = _series(problem, u, sigma, jacobian, r,
                     lambda i, samples: states[i][:, samples].T)
    return state_discrepancy_covariance(series, coordinates, settings,
                                        scales={c: float(sigma[c]) for c in problem.channels})


def residual_report(problem, u, sigma: dict, jacobian, estimated_sigma: int) -> ResidualReport:
    """Diagnose the residuals of a fit and compute its block-sandwich uncertainty.

    Parameters
    ----------
    problem : FitProblem
        The problem solved.
    u : ndarray
        Unknowns at the optimum.
    sigma : dict of str to float
        Noise σ per channel of the weights.
    jacobian : ndarray
        Weighted residual Jacobian at ``u`` with ``sigma`` (:class:`FitSolution`).
    estimated_sigma : int
        Number of channels whose σ was estimated.

    Returns
    -------
    ResidualReport
    """
    r = problem.raw_residuals(u)
    series = {(problem.experiments[i].name, c): r[sl] for i, c, sl in problem.layout}
    diagnostics = residual_diagnostics(series)
    weights = problem.weights(sigma)
    rw = r * weights
    order = _time_ordered_rows(problem)
    keep = [rows for rows in order if len(rows)]
    n_z = problem.n_z
    p = problem.n_unknowns
    with np.errstate(all="ignore"):
        cov = block_sandwich_covariance([jacobian[rows] for rows in keep],
                                        [rw[rows] for rows in keep])
    std_u = _std(cov, p)
    robust = std_u[:n_z] * np.asarray(problem.scale)
    return ResidualReport(residuals=r, diagnostics=diagnostics, robust_std=robust,
                          discrepancy_source=(problem, u, dict(sigma), jacobian),
                          robust_nuisance_std=std_u[n_z:],
                          experiment_rmse=experiment_rmse(problem, r),
                          information_criteria=information_criteria(problem, r, sigma,
                                                                    estimated_sigma),
                          warnings=structured_warnings(diagnostics))

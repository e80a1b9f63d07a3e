"""Residual diagnostics and an uncertainty that stays honest when the model is wrong.

The Fisher standard deviations σ²(JᵀJ)⁻¹ assume white residuals. On a real wire the
residuals of a fit are structured (lobes that last seconds where the model lacks a
term), so they are strongly autocorrelated: 3000 samples may carry the information of
thirty. Two tools here:

* :func:`integrated_time` and :func:`effective_sample_size` per residual series (one
  log, one channel): the integrated autocorrelation time τ by Sokal's automatic window,
  n_eff = n / τ. :func:`residual_diagnostics` names the series whose residuals are
  structured.
* :func:`block_sandwich_covariance`: the cluster-robust (sandwich) covariance with
  contiguous time blocks of each log as clusters, blocks several τ long — the
  batch-means estimate of the long-run variance of the score. Blocks from different
  logs are independent; the usual small-sample factor G/(G − 1) for G blocks. It
  equals the Fisher covariance for white residuals of the assumed σ, and widens with
  the residuals' structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["autocorrelation", "integrated_time", "effective_sample_size", "SeriesDiagnostic",
           "residual_diagnostics", "time_blocks", "block_sandwich_covariance",
           "STRUCTURED_TIME"]

#: Integrated autocorrelation time [samples] above which residuals are called structured.
STRUCTURED_TIME = 4.0


def autocorrelation(x, max_lag: int | None = None) -> np.ndarray:
    """Normalised autocorrelation ρ_0..ρ_L of a series (FFT, mean removed).

    Parameters
    ----------
    x : array_like
        The series (NaN samples dropped).
    max_lag : int, optional
        Largest lag; default n − 1.

    Returns
    -------
    ndarray
        ρ_k, ρ_0 = 1 (all zeros for a constant series).

    Examples
    --------
    >>> rho = autocorrelation([1.0, -1.0] * 50, 2)
    >>> [round(float(r), 2) for r in rho]
    [1.0, -0.99, 0.98]
    """
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)] - np.mean(x[np.isfinite(x)]) if np.any(np.isfinite(x)) else x[:0]
    n = len(x)
    if n == 0:
        return np.zeros(1)
    size = 1 << (2 * n - 1).bit_length()
    spectrum = np.fft.rfft(x, size)
    acov = np.fft.irfft(spectrum * np.conj(spectrum), size)[:n]
    if acov[0] <= 0:
        return np.zeros(n if max_lag is None else min(max_lag, n - 1) + 1)
    rho = acov / acov[0]
    return rho[: (n if max_lag is None else min(max_lag, n - 1) + 1)]


def integrated_time(x, window_factor: float = 5.0) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ_{k=1}^{M} ρ_k [samples].

    Sokal's automatic window: the smallest M with M ≥ ``window_factor``·τ(M). τ ≥ 1 is
    returned (white noise gives ≈ 1; anticorrelated series are not credited with more
    information than white ones).

    Parameters
    ----------
    x : array_like
        The series.
    window_factor : float
        Sokal's c (5 is usual).

    Returns
    -------
    float
        τ; 1 for fewer than 3 samples.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> e = rng.standard_normal(20000)
    >>> ar = np.zeros_like(e)
    >>> for k in range(1, len(e)): ar[k] = 0.9 * ar[k - 1] + e[k]
    >>> 15 < integrated_time(ar) < 23     # (1 + 0.9) / (1 - 0.9) = 19
    True
    """
    rho = autocorrelation(x)
    if len(rho) < 3:
        return 1.0
    taus = 2.0 * np.cumsum(rho) - 1.0
    lags = np.arange(len(taus))
    ok = lags >= window_factor * taus
    m = int(np.argmax(ok)) if np.any(ok) else len(taus) - 1
    return float(max(taus[m], 1.0))


def effective_sample_size(x) -> float:
    """n / τ: how many independent samples a correlated series is worth.

    Parameters
    ----------
    x : array_like
        The series (NaN samples dropped).

    Returns
    -------
    float
    """
    x = np.asarray(x, dtype=float).ravel()
    n = int(np.sum(np.isfinite(x)))
    return n / integrated_time(x) if n else 0.0


@dataclass(frozen=True)
class SeriesDiagnostic:
    """Whiteness of one residual series (one log, one channel).

    Attributes
    ----------
    log, channel : str
        Which series.
    samples : int
        Finite residuals.
    integrated_time : float
        τ [samples].
    effective_samples : float
        n / τ.
    lag1 : float
        ρ_1.
    structured : bool
        τ > :data:`STRUCTURED_TIME`: the residuals are not white, the Fisher std is
        over-confident by about √τ.
    """

    log: str
    channel: str
    samples: int
    integrated_time: float
    effective_samples: float
    lag1: float
    structured: bool

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"log": self.log, "channel": self.channel, "samples": self.samples,
                "integrated_time": self.integrated_time,
                "effective_samples": self.effective_samples, "lag1": self.lag1,
                "structured": self.structured}


def residual_diagnostics(residuals: dict) -> list[SeriesDiagnostic]:
    """Diagnose every residual series.

    Parameters
    ----------
    residuals : dict
        ``{(log, channel): array}`` of residuals in time order (NaN where not measured).

    Returns
    -------
    list of SeriesDiagnostic
    """
    out = []
    for (log, channel), r in residuals.items():
        r = np.asarray(r, dtype=float).ravel()
        finite = r[np.isfinite(r)]
        tau = integrated_time(finite)
        rho = autocorrelation(finite, 1)
        out.append(SeriesDiagnostic(log=str(log), channel=str(channel), samples=len(finite),
                                    integrated_time=tau,
                                    effective_samples=len(finite) / tau if len(finite) else 0.0,
                                    lag1=float(rho[1]) if len(rho) > 1 else 0.0,
                                    structured=tau > STRUCTURED_TIME))
    return out


def time_blocks(n: int, tau: float, min_blocks: int = 5) -> list[slice]:
    """Contiguous blocks of a series, each at least 5τ long (but at least ``min_blocks``).

    Batch means with blocks b samples long underestimate the long-run variance by
    about τ/b (correlation across block edges): 5τ keeps that near 15 %; a series
    shorter than ``min_blocks``·5τ gets shorter blocks and a larger underestimate.

    Parameters
    ----------
    n : int
        Samples.
    tau : float
        Integrated autocorrelation time [samples].
    min_blocks : int
        Fewest blocks kept while blocks can still be ≥ 2 samples long.

    Returns
    -------
    list of slice
    """
    if n <= 0:
        return []
    length = max(2, int(math.ceil(5.0 * tau)))
    count = max(1, n // length)
    if count < min_blocks:
        count = max(1, min(min_blocks, n // 2))
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def block_sandwich_covariance(jacobians, residuals, taus=None) -> np.ndarray:
    """Cluster-robust covariance of a least-squares estimate with time blocks as clusters.

    Cov = B⁻¹ (Σ_b s_b s_bᵀ) B⁻¹, B = Σ JᵀJ, s_b = Σ_{t∈b} J_tᵀ r_t, over the blocks
    of every log (:func:`time_blocks`, ≥ 5τ samples each), times G/(G − 1) for G
    blocks in all. Residuals and Jacobians are
    the weighted ones of the fit (divided by each channel's σ), so for white residuals
    of that σ this is the Fisher covariance in expectation.

    Parameters
    ----------
    jacobians : list of ndarray
        Per log, (n_k, p): rows in time order (several channels of a sample may share a
        time: order rows by sample, the blocks are cut on rows).
    residuals : list of ndarray
        Per log, (n_k,) weighted residuals in the same row order.
    taus : list of float, optional
        Per log, the integrated time in rows; default estimated from the residuals.

    Returns
    -------
    ndarray
        (p, p); NaN where JᵀJ is singular.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> J = [np.ones((4000, 1))]
    >>> white = [rng.standard_normal(4000)]
    >>> cov = block_sandwich_covariance(J, white)
    >>> bool(0.7 < cov[0, 0] * 4000 < 1.3)          # Fisher: 1/4000
    True
    """
    jacobians = [np.atleast_2d(np.asarray(j, dtype=float)) for j in jacobians]
    residuals = [np.asarray(r, dtype=float).ravel() for r in residuals]
    p = jacobians[0].shape[1]
    bread = np.zeros((p, p))
    meat = np.zeros((p, p))
    count = 0
    for k, (jac, r) in enumerate(zip(jacobians, residuals, strict=True)):
        keep = np.isfinite(r)
        jac, r = jac[keep], r[keep]
        bread += jac.T @ jac
        tau = integrated_time(r) if taus is None else float(taus[k])
        for block in time_blocks(len(r), tau):
            score = jac[block].T @ r[block]
            meat += np.outer(score, score)
            count += 1
    if count > 1:
        meat *= count / (count - 1)
    try:
        inverse = np.linalg.inv(bread)
    except np.linalg.LinAlgError:
        return np.full((p, p), np.nan)
    return inverse @ meat @ inverse

"""Model-discrepancy (Kennedy–O'Hagan style) covariance of a least-squares estimate.

A model that lacks a term leaves a *deterministic* residual — a bias of the estimate,
not noise — and no interval that treats the residuals as (even correlated) noise of
short memory can cover it. The calibration literature's answer is to model each
measured channel's residual of each log as::

    r(t) = δ(t) + ε(t),   δ ~ GP(0, s² k_ℓ),   ε ~ N(0, σ²) white,

δ the model discrepancy, a zero-mean stationary Gaussian process with a kernel
``k_ℓ`` of length ℓ [s]; (s, ℓ, σ) are per channel and shared by the logs, δ of
different logs and of different channels are independent. Then

* the hyperparameters (s, ℓ, σ) of every channel are fitted by **restricted**
  maximum likelihood (REML) of the residuals at the optimum, linearised: the fit has
  absorbed the part of δ that its sensitivities J can reproduce (offsets absorb δ's
  mean, μ+ absorbs whatever looks like a shift of the heating curve), and REML is the
  likelihood of the residual contrasts orthogonal to J, so s² is not underestimated by
  that absorbed part (plain ML on the residuals would be; ``restricted=False``)::

      −2 log L_R = Σ_b [log|K_b| + r_bᵀK_b⁻¹r_b] + log|A| − gᵀA⁻¹g,
      A = Σ_b J_bᵀK_b⁻¹J_b,  g = Σ_b J_bᵀK_b⁻¹r_b,  K_b = s_c² k_ℓc + σ_c² I;

  the channels are coupled through A, g (one joint optimisation, channel by channel);

* two covariances follow. ``covariance`` is that of the **reported** (ordinary,
  weighted) least-squares estimate when δ is such a process: B⁻¹ (Σ_b J_bᵀ K_b J_b)
  B⁻¹, B = Σ_b J_bᵀJ_b; the interval ``ci95_discrepancy`` uses it, since the point
  estimate is left alone. ``covariance_gls`` is the generalised-least-squares one
  (Σ_b J_bᵀK_b⁻¹J_b)⁻¹, the covariance the GLS estimate would have (Gauss–Markov:
  never larger than the one above), reported for comparison, not centred on its own
  estimate. Both equal σ²(JᵀJ)⁻¹ — the Fisher covariance — when s → 0 (white
  residuals), and both grow when J has directions that look like the discrepancy;

* a likelihood-ratio test keeps a channel's δ only when it raises 2 log L by more
  than −2 ln(``test_level``) (5.99, the χ²₂ quantile at 0.05): otherwise s = 0, so a
  chance fluctuation of white residuals does not pass for a discrepancy.

The coordinate of the kernel is whatever ``times`` the caller passes: sample times
(the default use, :func:`identification.report.discrepancy_report`) or, e.g., the
model's temperature of every sample with the logs of a channel concatenated into
one series (δ a function of the state shared by the logs; see
``experiments/coverage.py --temperature-variant``, and
:mod:`identification.state_discrepancy` for the reduced-rank version).

Approximations (documented in docs/identification.md): each series (log, channel) is
cut into contiguous blocks of at most ``max_block`` samples and the correlation across
block edges is ignored (exact for ℓ ≪ block length; a dense eigendecomposition per
block, shared by blocks of equal length and uniform sampling); ℓ is searched on a
log grid from two sample times to twice the block span, then refined once; the
Jacobian is the one at the optimum (a linearisation of a nonlinear model).

It assumes the discrepancy is *stationary* and of one length scale per channel; a
bias that is a systematic function of the input (thermal expansion ∝ temperature) is
only partly such a process, which is why the interval can still be short.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sma_casadi.data import finite_or_none
from sma_casadi.errors import InputError

__all__ = ["KERNELS", "kernel_matrix", "DiscrepancySettings", "ChannelDiscrepancy",
           "DiscrepancyResult", "discrepancy_covariance", "ASSUMPTION", "discrepancy_json",
           "discrepancy_lines"]

#: Kernels of the discrepancy process (unit variance).
KERNELS = ("matern32", "exponential", "se")

#: One line saying what the discrepancy interval assumes (FIT.json and summary).
ASSUMPTION = ("the residual of each channel and log is a zero-mean stationary Gaussian-process "
              "model discrepancy (std s, length ℓ, {kernel} kernel, independent between logs "
              "and channels) plus white noise σ, fitted by {method} at the optimum and kept "
              "where a likelihood-ratio test at level {level} finds it (else s = 0: Fisher); "
              "std_discrepancy is the std of the reported estimate under that model "
              "(std_discrepancy_gls: of the GLS estimate); it covers a bias only as far as "
              "the bias looks like such a process")


def kernel_matrix(t, length: float, kind: str = "matern32") -> np.ndarray:
    """Correlation matrix k_ℓ(t_i, t_j) of a stationary kernel (unit variance).

    Parameters
    ----------
    t : array_like
        Sample times [s].
    length : float
        Length scale ℓ [s] (> 0).
    kind : str
        ``"matern32"``: (1 + √3 d/ℓ) exp(−√3 d/ℓ); ``"exponential"``: exp(−d/ℓ)
        (Matérn-1/2, an AR(1) on a uniform grid); ``"se"``: exp(−d²/2ℓ²).

    Returns
    -------
    ndarray
        (n, n), ones on the diagonal.

    Raises
    ------
    InputError
        An unknown kernel or a length that is not positive.

    Examples
    --------
    >>> k = kernel_matrix([0.0, 1.0], 1.0, "exponential")
    >>> round(float(k[0, 1]), 4)
    0.3679
    """
    t = np.asarray(t, dtype=float).ravel()
    if kind not in KERNELS:
        raise InputError(f"kernel must be one of {', '.join(KERNELS)}, got {kind!r}")
    if not length > 0:
        raise InputError(f"kernel length must be positive, got {length}")
    d = np.abs(t[:, None] - t[None, :]) / length
    if kind == "exponential":
        return np.exp(-d)
    if kind == "se":
        return np.exp(-0.5 * d * d)
    a = math.sqrt(3.0) * d
    return (1.0 + a) * np.exp(-a)


@dataclass(frozen=True)
class DiscrepancySettings:
    """Options of :func:`discrepancy_covariance`.

    Attributes
    ----------
    kernel : str
        One of :data:`KERNELS`. Matérn-3/2 by default: continuous, once
        differentiable paths (a missing physical term is smooth but not analytic),
        better conditioned than the squared exponential.
    max_block : int
        Longest contiguous block of one series [samples] (dense eigendecomposition).
    lengths : int
        Points of the log grid of ℓ.
    restricted : bool
        REML (default) or plain ML of the residuals.
    sweeps : int
        Rounds of the channel-by-channel optimisation.
    test_level : float
        Level of the likelihood-ratio test "this channel has a discrepancy": a
        channel whose fitted discrepancy raises 2 log L by less than the χ²₂ quantile
        −2 ln(level) (5.99 at 0.05; two extra hyperparameters s, ℓ) gets s = 0, so
        that white residuals give back the Fisher covariance instead of a chance
        fluctuation inflating it; 0 keeps every fitted s.

    Raises
    ------
    InputError
        For an unknown ``kernel``, ``max_block`` < 10, ``lengths`` < 3, ``sweeps`` < 1,
        or ``test_level`` outside [0, 1).
    """

    kernel: str = "matern32"
    max_block: int = 1000
    lengths: int = 12
    restricted: bool = True
    sweeps: int = 2
    test_level: float = 0.05

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise InputError(f"kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if int(self.max_block) < 10:
            raise InputError(f"max_block must be at least 10 samples, got {self.max_block}")
        if int(self.lengths) < 3:
            raise InputError(f"lengths must be at least 3, got {self.lengths}")
        if int(self.sweeps) < 1:
            raise InputError(f"sweeps must be at least 1, got {self.sweeps}")
        if not 0.0 <= float(self.test_level) < 1.0:
            raise InputError(f"test_level must be in [0, 1), got {self.test_level}")


@dataclass(frozen=True)
class ChannelDiscrepancy:
    """Fitted discrepancy hyperparameters of one channel.

    Attributes
    ----------
    channel : str
        Channel name.
    kernel : str
        Kernel.
    s : float
        Discrepancy std s [channel units].
    length : float
        Length scale ℓ [s].
    sigma : float
        White-noise std σ [channel units].
    samples, blocks : int
        Residuals and blocks of the channel (all logs).
    lr_statistic : float
        2 Δ log L of the fitted discrepancy against none (s = 0) for this channel.
    significant : bool
        Whether ``lr_statistic`` passed the test (else s = 0 is used).
    """

    channel: str
    kernel: str
    s: float
    length: float
    sigma: float
    samples: int
    blocks: int
    lr_statistic: float = math.nan
    significant: bool = True

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"channel": self.channel, "kernel": self.kernel, "s": self.s,
                "length_s": self.length, "sigma": self.sigma, "samples": self.samples,
                "blocks": self.blocks, "lr_statistic": self.lr_statistic,
                "significant": self.significant}


@dataclass
class DiscrepancyResult:
    """Outcome of :func:`discrepancy_covariance`.

    Attributes
    ----------
    channels : list of ChannelDiscrepancy
        Per channel, in units of the input residuals times the channel's ``scale``.
    covariance : ndarray
        (p, p) of the reported least-squares estimate under the discrepancy model.
    covariance_gls : ndarray
        (p, p) of the GLS estimate.
    neg2_log_likelihood : float
        −2 log L (restricted or not) at the optimum, constants dropped.
    settings : DiscrepancySettings
        What was used.
    """

    channels: list
    covariance: np.ndarray
    covariance_gls: np.ndarray
    neg2_log_likelihood: float
    settings: DiscrepancySettings = field(default_factory=DiscrepancySettings)


def _blocks(n: int, max_block: int) -> list[slice]:
    """Contiguous, nearly equal blocks of at most ``max_block`` samples."""
    count = max(1, math.ceil(n / max_block))
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _eigen(t: np.ndarray, length: float, kind: str, cache: dict):
    """Eigendecomposition of k_ℓ on times ``t`` (shared by equal uniform grids)."""
    dt = np.diff(t)
    uniform = len(dt) == 0 or np.ptp(dt) <= 1e-9 * max(abs(float(np.mean(dt))), 1e-300)
    key = (len(t), round(float(np.mean(dt)) if len(dt) else 0.0, 12), length) if uniform else None
    if key is not None and key in cache:
        return cache[key]
    lam, q = np.linalg.eigh(kernel_matrix(t - t[0], length, kind))
    out = (np.clip(lam, 0.0, None), q)
    if key is not None:
        cache[key] = out
    return out


class _Channel:
    """One channel's blocks, rotated into each candidate ℓ's eigenbasis."""

    def __init__(self, name, pieces, settings, cache: dict):
        self.name = name
        self.settings = settings
        self.pieces = []          # (t, r, J) per block
        for t, r, jac in pieces:
            for b in _blocks(len(r), settings.max_block):
                self.pieces.append((t[b], r[b], jac[b]))
        self.samples = sum(len(p[1]) for p in self.pieces)
        r_all = np.concatenate([p[1] for p in self.pieces])
        self.variance = max(float(np.mean(r_all ** 2)), 1e-300)
        steps = [float(np.median(np.diff(np.unique(p[0])))) for p in self.pieces
                 if len(np.unique(p[0])) > 1]
        step = min(steps) if steps else 1.0
        span = max((float(np.ptp(p[0])) for p in self.pieces), default=step)
        self.grid = np.geomspace(2.0 * step, max(2.0 * span, 4.0 * step), settings.lengths)
        self._rotated: dict = {}
        self._cache = cache        # eigendecompositions, shared by channels on one grid

    def rotated(self, length: float):
        """(λ, r̃, J̃, J) stacked over the blocks for kernel length ``length``."""
        if length not in self._rotated:
            lam, rt, jt = [], [], []
            for t, r, jac in self.pieces:
                ev, q = _eigen(t, length, self.settings.kernel, self._cache)
                lam.append(ev)
                rt.append(q.T @ r)
                jt.append(q.T @ jac)
            self._rotated[length] = (np.concatenate(lam), np.concatenate(rt),
                                     np.vstack(jt))
        return self._rotated[length]

    def terms(self, length: float, s2: float, n2: float):
        """log|K|, rᵀK⁻¹r, g = JᵀK⁻¹r and A = JᵀK⁻¹J of this channel."""
        lam, rt, jt = self.rotated(length)
        d = s2 * lam + n2
        w = 1.0 / d
        jw = jt * w[:, None]
        return (float(np.sum(np.log(d))), float(rt @ (rt * w)), jw.T @ rt, jw.T @ jt)

    def meat(self, length: float, s2: float, n2: float) -> np.ndarray:
        """M = JᵀKJ of this channel (the variance of its score under the model)."""
        lam, _, jt = self.rotated(length)
        return (jt * (s2 * lam + n2)[:, None]).T @ jt

    @property
    def blocks(self) -> int:
        """Number of blocks."""
        return len(self.pieces)

    def gram(self) -> np.ndarray:
        """JᵀJ of this channel."""
        jac = np.vstack([pc[2] for pc in self.pieces])
        return jac.T @ jac.copy()      # two buffers: gemm, as before (not syrk's rounding)

    def neighbourhood(self, length: float) -> np.ndarray:
        """The grid lengths a later sweep tries: the two either side of ``length``."""
        i = int(np.argmin(np.abs(np.log(self.grid / length))))
        return self.grid[max(i - 2, 0): i + 3]


def _logdet_quad(a: np.ndarray, g: np.ndarray) -> tuple[float, float]:
    """log|A| and gᵀA⁻¹g over A's numerically non-zero eigen-directions."""
    vals, vecs = np.linalg.eigh(0.5 * (a + a.T))
    keep = vals > 1e-12 * max(float(vals.max()), 1e-300)
    proj = vecs[:, keep].T @ g
    return float(np.sum(np.log(vals[keep]))), float(np.sum(proj ** 2 / vals[keep]))


def _nelder_mead(f, x0, step: float = 1.0, iterations: int = 120, tol: float = 1e-5):
    """Minimise ``f`` over R² (or Rⁿ) by Nelder–Mead; returns (x, f(x))."""
    x0 = np.asarray(x0, dtype=float)
    simplex = [x0] + [x0 + step * e for e in np.eye(len(x0))]
    values = [f(x) for x in simplex]
    for _ in range(iterations):
        order = np.argsort(values)
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        if abs(values[-1] - values[0]) <= tol * (1.0 + abs(values[0])):
            break
        centroid = np.mean(simplex[:-1], axis=0)
        xr = centroid + (centroid - simplex[-1])
        fr = f(xr)
        if fr < values[0]:
            xe = centroid + 2.0 * (centroid - simplex[-1])
            fe = f(xe)
            simplex[-1], values[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = xr, fr
        else:
            xc = centroid + 0.5 * (simplex[-1] - centroid)
            fc = f(xc)
            if fc < values[-1]:
                simplex[-1], values[-1] = xc, fc
            else:
                for k in range(1, len(simplex)):
                    simplex[k] = simplex[0] + 0.5 * (simplex[k] - simplex[0])
                    values[k] = f(simplex[k])
    best = int(np.argmin(values))
    return simplex[best], values[best]


def _inverse(a: np.ndarray) -> np.ndarray:
    """Inverse, NaN when singular."""
    try:
        inv = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return np.full_like(a, np.nan)
    return inv if np.all(np.isfinite(inv)) else np.full_like(a, np.nan)


def discrepancy_covariance(series, settings: DiscrepancySettings | None = None,
                           scales: dict | None = None) -> DiscrepancyResult:
    """Fit a GP discrepancy per channel by REML and return the parameter covariances.

    Parameters
    ----------
    series : iterable of tuple
        ``(channel, times, residuals, jacobian)`` per log and channel: times the
        kernel's coordinate (sample times [s]; or another, e.g. the model's
        temperature), residuals (n,) and Jacobian rows (n, p) in the same (weighted)
        units the estimate's Fisher covariance uses (residual/σ). Non-finite residuals
        are dropped.
    settings : DiscrepancySettings, optional
        Kernel, block length, grid.
    scales : dict of str to float, optional
        Per channel, the factor that turns the residual units into the channel's
        units (σ of the weights) for the reported s and σ; default 1.

    Returns
    -------
    DiscrepancyResult

    Raises
    ------
    InputError
        No series with two or more finite residuals.

    Examples
    --------
    White residuals give back the Fisher covariance σ²(JᵀJ)⁻¹ = 1/n:

    >>> rng = np.random.default_rng(3)
    >>> t = np.arange(400) * 0.01
    >>> res = discrepancy_covariance([("x", t, rng.standard_normal(400), np.ones((400, 1)))])
    >>> bool(0.9 < res.covariance[0, 0] * 400 < 1.1), res.channels[0].s < 0.1
    (True, True)
    """
    settings = settings or DiscrepancySettings()
    scales = dict(scales or {})
    grouped: dict = {}
    p = None
    for channel, t, r, jac in series:
        t = np.asarray(t, dtype=float).ravel()
        r = np.asarray(r, dtype=float).ravel()
        jac = np.atleast_2d(np.asarray(jac, dtype=float))
        keep = np.isfinite(r)
        if keep.sum() < 2:
            continue
        p = jac.shape[1]
        grouped.setdefault(str(channel), []).append((t[keep], r[keep], jac[keep]))
    if p is None:
        raise InputError("discrepancy_covariance: no residual series with 2 or more samples")
    cache: dict = {}
    channels = [_Channel(name, pieces, settings, cache) for name, pieces in grouped.items()]
    return fit_channels(channels, settings, scales, settings.kernel, DiscrepancyResult)


def fit_channels(channels, settings, scales: dict, kernel: str, make):
    """REML of every channel's (ℓ, s, σ), the likelihood-ratio test, the covariances.

    The one fit of the discrepancy hyperparameters, shared by the time discrepancy
    (:func:`discrepancy_covariance`) and the state discrepancy
    (:mod:`identification.state_discrepancy`). A scalar length grid is refined once
    by a parabola in log ℓ.

    Parameters
    ----------
    channels : sequence
        One object per channel with ``name``, ``grid`` (candidate lengths),
        ``variance``, ``samples``, ``blocks``, ``terms(length, s2, n2)``,
        ``meat(length, s2, n2)``, ``gram()`` (JᵀJ) and ``neighbourhood(length)``
        (the lengths a later sweep tries).
    settings : DiscrepancySettings or StateDiscrepancySettings
        Reads ``restricted``, ``sweeps`` and ``test_level``.
    scales : dict of str to float
        Per channel name, the factor from the channels' (scaled) residual units
        back to the channel's units (default 1).
    kernel : str
        Kernel name recorded in each :class:`ChannelDiscrepancy`.
    make : callable
        Builds the result from keyword arguments ``channels`` (list of
        :class:`ChannelDiscrepancy`), ``covariance``, ``covariance_gls``,
        ``neg2_log_likelihood`` and ``settings``.

    Returns
    -------
    object
        What ``make`` returns (e.g. a :class:`DiscrepancyResult`).
    """
    # state per channel: [length, log s², log σ²]; start white (s² small, σ² = mean r²)
    state = [[c.grid[len(c.grid) // 2], math.log(1e-3 * c.variance), math.log(c.variance)]
             for c in channels]
    terms = [c.terms(*_hyper(st)) for c, st in zip(channels, state, strict=True)]

    def total(parts) -> float:
        logdet = sum(x[0] for x in parts)
        quad = sum(x[1] for x in parts)
        g = sum(x[2] for x in parts)
        a = sum(x[3] for x in parts)
        if settings.restricted:
            ld_a, q_a = _logdet_quad(a, g)
            return logdet + quad + ld_a - q_a
        return logdet + quad

    def clipped(ch, x):
        lo = math.log(1e-10 * ch.variance)
        hi = math.log(1e4 * ch.variance)
        return [float(np.clip(x[0], lo, hi)), float(np.clip(x[1], lo + 10.0, hi))]

    best = total(terms)
    for sweep in range(int(settings.sweeps) if len(channels) > 1 else 1):
        for k, ch in enumerate(channels):
            def objective(x, length, k=k, ch=ch):
                lx = clipped(ch, x)
                parts = list(terms)
                parts[k] = ch.terms(length, math.exp(lx[0]), math.exp(lx[1]))
                return total(parts)

            candidates = []
            grid = ch.neighbourhood(state[k][0]) if sweep else ch.grid
            for length in grid:
                starts = [state[k][1:], [math.log(0.5 * ch.variance)] * 2]
                runs = [_nelder_mead(lambda x, length=length: objective(x, length), x0)
                        for x0 in starts]
                x, fx = min(runs, key=lambda run: run[1])
                candidates.append((fx, length_key(length), clipped(ch, x)))
            candidates.sort(key=lambda c: c[0])
            fx, length, x = candidates[0]
            refined = (_refine_length(grid, candidates, objective)
                       if np.ndim(grid[0]) == 0 else None)
            if refined is not None and refined[0] < fx:
                fx, length, x = refined
            if fx <= best + 1e-12 * abs(best):
                best = fx
                state[k] = [length, x[0], x[1]]
                terms[k] = ch.terms(*_hyper(state[k]))
    statistics, kept = [], []
    for k, ch in enumerate(channels):      # likelihood-ratio test of each channel's δ
        def white(x, k=k, ch=ch):
            parts = list(terms)
            parts[k] = ch.terms(state[k][0], 0.0, math.exp(clipped(ch, [0.0, x[0]])[1]))
            return total(parts)

        x, fw = _nelder_mead(white, [state[k][2]])
        statistic = max(fw - best, 0.0)
        statistics.append(statistic)
        kept.append(not (settings.test_level > 0
                         and statistic < -2.0 * math.log(settings.test_level)))
        if not kept[-1]:
            state[k] = [state[k][0], -math.inf, clipped(ch, [0.0, x[0]])[1]]
            terms[k] = ch.terms(*_hyper(state[k]))
            best = total(terms)
    b = sum(ch.gram() for ch in channels)
    meat = sum(ch.meat(*_hyper(st)) for ch, st in zip(channels, state, strict=True))
    a = sum(x[3] for x in terms)
    binv = _inverse(b)
    cov = binv @ meat @ binv
    fitted = []
    for ch, st, stat, keep in zip(channels, state, statistics, kept, strict=True):
        scale = float(scales.get(ch.name, 1.0))
        length, s2, n2 = _hyper(st)
        fitted.append(ChannelDiscrepancy(channel=ch.name, kernel=kernel,
                                         s=math.sqrt(s2) * scale, length=length,
                                         sigma=math.sqrt(n2) * scale, samples=ch.samples,
                                         blocks=ch.blocks, lr_statistic=float(stat),
                                         significant=keep))
    return make(channels=fitted, covariance=0.5 * (cov + cov.T),
                covariance_gls=_inverse(a), neg2_log_likelihood=float(best),
                settings=settings)


def length_key(length):
    """A grid length as a float, or a tuple of floats (one per coordinate).

    Parameters
    ----------
    length : float or array_like
        A length scale, or one per coordinate.

    Returns
    -------
    float or tuple of float
        Hashable and comparable: the key lengths are stored and compared under.
    """
    return float(length) if np.ndim(length) == 0 else tuple(float(v) for v in length)


def _hyper(state) -> tuple:
    """(ℓ, s², σ²) of a channel state [ℓ, log s², log σ²] (ℓ a float or a tuple)."""
    return length_key(state[0]), math.exp(state[1]), math.exp(state[2])


def _refine_length(grid, candidates, objective):
    """One parabolic step in log ℓ through the best grid point and its neighbours."""
    grid = list(grid)
    best_length = candidates[0][1]
    i = int(np.argmin(np.abs(np.asarray(grid) - best_length)))
    if i == 0 or i == len(grid) - 1:
        return None
    by_length = {c[1]: c for c in candidates}
    xs = np.log([grid[i - 1], grid[i], grid[i + 1]])
    ys = [by_length[float(grid[j])][0] for j in (i - 1, i, i + 1)]
    denom = (ys[0] - 2.0 * ys[1] + ys[2])
    if not denom > 0:
        return None
    h = xs[1] - xs[0]
    vertex = xs[1] + 0.5 * h * (ys[0] - ys[2]) / denom
    length = float(math.exp(vertex))
    x, fx = _nelder_mead(lambda z: objective(z, length), candidates[0][2])
    return fx, length, x


def discrepancy_json(result: DiscrepancyResult) -> dict:
    """The FIT.json ``discrepancy`` entry: what is assumed, settings, s, ℓ, σ per channel.

    Parameters
    ----------
    result : DiscrepancyResult
        A fitted discrepancy.

    Returns
    -------
    dict
        ``{"assumes", "kernel", "max_block", "restricted", "channels": [...]}``.
    """
    st = result.settings
    return {"assumes": _assumption(st), "kernel": st.kernel, "max_block": int(st.max_block),
            "restricted": bool(st.restricted), "test_level": float(st.test_level),
            "channels": [{k: (finite_or_none(v) if isinstance(v, float) else v)
                          for k, v in c.to_dict().items()} for c in result.channels]}


def discrepancy_lines(result: DiscrepancyResult) -> list[str]:
    """Summary lines: the fitted s, ℓ, σ per channel and what ``± discr.`` assumes.

    Parameters
    ----------
    result : DiscrepancyResult
        A fitted discrepancy.

    Returns
    -------
    list of str
    """
    lines = [f"discrepancy {c.channel}: s {c.s:.3g}, length {c.length:.3g} s, white sigma "
             f"{c.sigma:.3g} ({c.kernel}, {c.samples} samples in {c.blocks} blocks, "
             f"2ΔlogL {c.lr_statistic:.3g}"
             + ("" if c.significant else ": not significant, s = 0") + ")"
             for c in result.channels]
    lines.append("± std: Fisher (white residuals); ± robust: block sandwich (correlated noise); "
                 "± discr.: " + _assumption(result.settings))
    return lines


def _assumption(settings: DiscrepancySettings) -> str:
    """:data:`ASSUMPTION` filled in for ``settings``."""
    method = ("restricted maximum likelihood" if settings.restricted
              else "maximum likelihood")
    return ASSUMPTION.format(kernel=settings.kernel, method=method, level=settings.test_level)

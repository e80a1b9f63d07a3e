"""Model discrepancy as a function of the model's state: exploratory, not in FIT.json.

The residual of each channel is modelled as a zero-mean Gaussian-process function
δ(state) of the fitted model's own states (temperature, martensite fraction), shared
by all logs, plus white noise — Kennedy–O'Hagan's discrepancy as a function of the
model's input/state rather than of time (:mod:`identification.discrepancy`). The
process is represented in a reduced-rank Hilbert-space basis (Solin & Särkkä: the
Laplacian's eigenfunctions on a box, weighted by the kernel's spectral density), so a
channel of any length costs a basis-sized solve; its hyperparameters are fitted by
REML at the optimum with the same likelihood-ratio test as the time discrepancy.

Exploratory: measured in ``experiments/coverage.py --state-variants`` on five
model-error cases, it does not generalise (docs/identification.md, "δ as a function
of the model's state"), so no FIT.json key reports it; the Python API is
:attr:`identification.report.ResidualReport.state_discrepancy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sma_casadi.data import finite_or_none
from sma_casadi.errors import InputError

from .discrepancy import KERNELS, DiscrepancyResult, fit_channels, length_key

__all__ = ["STATE_ASSUMPTION", "StateDiscrepancySettings", "StateChannelDiscrepancy",
           "StateDiscrepancyResult", "spectral_density", "hilbert_basis",
           "state_discrepancy_covariance", "state_discrepancy_json",
           "state_discrepancy_lines"]

#: One line saying what the state-coordinate discrepancy interval assumes.
STATE_ASSUMPTION = ("the residual of each channel is a model discrepancy δ(state) — one "
                    "zero-mean Gaussian-process function of the model's {coordinates}, shared "
                    "by all logs ({kernel} kernel, one length per coordinate, reduced-rank "
                    "Hilbert-space basis of {basis} functions) — plus white noise σ, fitted by "
                    "{method} at the optimum and kept where a likelihood-ratio test at level "
                    "{level} finds it (else s = 0: Fisher); std_discrepancy_state is the std "
                    "of the reported estimate under that model; it covers a missing term as "
                    "far as the term is a smooth function of those states")


@dataclass(frozen=True)
class StateDiscrepancySettings:
    """Options of :func:`state_discrepancy_covariance`.

    Attributes
    ----------
    kernel : str
        One of :data:`KERNELS` (its spectral density weighs the basis functions).
    basis : int or None
        Basis functions per coordinate (m per dimension, m^d in all); default 40 for
        one coordinate, 16 for two, 8 for three.
    boundary : float
        Half-width L of the basis domain in units of each coordinate's half-range
        (the coordinates are mapped to [−1, 1], the basis lives on [−L, L]).
    lengths : int
        Points per coordinate of the log grid of lengths (in units of the half-range,
        from the shortest the basis resolves, 3.42 L / m, to 4, twice the range):
        ``lengths ** d`` candidates. Beyond ≈ L/4 the basis is no longer a close
        approximation of the kernel (it is pinned to 0 at ±L) but stays a valid
        covariance.
    restricted, sweeps, test_level
        As in :class:`~identification.discrepancy.DiscrepancySettings`.

    Raises
    ------
    InputError
        For an unknown ``kernel``, ``basis`` < 4, ``boundary`` ≤ 1, ``lengths`` < 3,
        ``sweeps`` < 1, or ``test_level`` outside [0, 1).
    """

    kernel: str = "matern32"
    basis: int | None = None
    boundary: float = 2.0
    lengths: int = 6
    restricted: bool = True
    sweeps: int = 2
    test_level: float = 0.05

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise InputError(f"kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if self.basis is not None and int(self.basis) < 4:
            raise InputError(f"basis must be at least 4 functions per coordinate, "
                             f"got {self.basis}")
        if not float(self.boundary) > 1.0:
            raise InputError(f"boundary must be greater than 1, got {self.boundary}")
        if int(self.lengths) < 3:
            raise InputError(f"lengths must be at least 3, got {self.lengths}")
        if int(self.sweeps) < 1:
            raise InputError(f"sweeps must be at least 1, got {self.sweeps}")
        if not 0.0 <= float(self.test_level) < 1.0:
            raise InputError(f"test_level must be in [0, 1), got {self.test_level}")

    def functions(self, dimensions: int) -> int:
        """Basis functions per coordinate for ``dimensions`` coordinates.

        Parameters
        ----------
        dimensions : int
            Number of coordinates d.

        Returns
        -------
        int
        """
        if self.basis is not None:
            return int(self.basis)
        return {1: 40, 2: 16}.get(int(dimensions), 8)


@dataclass(frozen=True)
class StateChannelDiscrepancy:
    """Fitted state-coordinate discrepancy of one channel.

    Attributes
    ----------
    channel : str
        Channel name.
    kernel : str
        Kernel.
    s : float
        Discrepancy std s [channel units].
    lengths : dict of str to float
        Length scale per coordinate [that coordinate's units].
    sigma : float
        White-noise std σ [channel units].
    samples : int
        Residuals of the channel (all logs).
    basis : int
        Basis functions used (all coordinates).
    lr_statistic : float
        2 Δ log L of the fitted discrepancy against none.
    significant : bool
        Whether it passed the test (else s = 0 is used).
    """

    channel: str
    kernel: str
    s: float
    lengths: dict
    sigma: float
    samples: int
    basis: int
    lr_statistic: float = math.nan
    significant: bool = True

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"channel": self.channel, "kernel": self.kernel, "s": finite_or_none(self.s),
                "lengths": {k: finite_or_none(v) for k, v in self.lengths.items()},
                "sigma": finite_or_none(self.sigma), "samples": self.samples,
                "basis": self.basis, "lr_statistic": finite_or_none(self.lr_statistic),
                "significant": self.significant}


@dataclass
class StateDiscrepancyResult:
    """Outcome of :func:`state_discrepancy_covariance`.

    Attributes
    ----------
    channels : list of StateChannelDiscrepancy
        Per channel.
    covariance : ndarray
        (p, p) of the reported least-squares estimate under the discrepancy model.
    covariance_gls : ndarray
        (p, p) of the GLS estimate.
    neg2_log_likelihood : float
        −2 log L (restricted or not) at the optimum, constants dropped.
    coordinates : tuple of str
        Names of the coordinates.
    settings : StateDiscrepancySettings
        What was used.
    """

    channels: list
    covariance: np.ndarray
    covariance_gls: np.ndarray
    neg2_log_likelihood: float
    coordinates: tuple = ()
    settings: StateDiscrepancySettings = field(default_factory=StateDiscrepancySettings)


def spectral_density(omega, lengths, kind: str = "matern32") -> np.ndarray:
    """Spectral density of a unit-variance stationary kernel with one length per dimension.

    Parameters
    ----------
    omega : array_like
        (m, d) angular frequencies.
    lengths : array_like
        (d,) length scales, in the units of the coordinates ω is the frequency of.
    kind : str
        One of :data:`KERNELS`: Matérn-3/2, exponential (Matérn-1/2) or squared
        exponential. Matérn-ν: S(ω) = 2^d π^(d/2) Γ(ν + d/2) (2ν)^ν / Γ(ν) · ∏ℓ_k ·
        (2ν + Σ (ℓ_k ω_k)²)^−(ν + d/2); SE: (2π)^(d/2) ∏ℓ_k exp(−Σ (ℓ_k ω_k)²/2).

    Returns
    -------
    ndarray
        (m,) S(ω), so that k(x, x') ≈ Σ_j S(√λ_j) φ_j(x) φ_j(x').

    Examples
    --------
    >>> round(float(spectral_density([[0.0]], [1.0], "exponential")[0]), 6)
    2.0
    """
    omega = np.atleast_2d(np.asarray(omega, dtype=float))
    ell = np.asarray(lengths, dtype=float).ravel()
    d = omega.shape[1]
    scaled = np.sum((omega * ell[None, :]) ** 2, axis=1)
    prod = float(np.prod(ell))
    if kind == "se":
        return (2.0 * math.pi) ** (d / 2.0) * prod * np.exp(-0.5 * scaled)
    nu = 1.5 if kind == "matern32" else 0.5
    c = (2.0 ** d * math.pi ** (d / 2.0) * math.gamma(nu + d / 2.0) * (2.0 * nu) ** nu
         / math.gamma(nu))
    return c * prod * (2.0 * nu + scaled) ** -(nu + d / 2.0)


def hilbert_basis(x, functions: int, boundary: float):
    """Laplacian eigenfunctions on [−L, L]^d (Solin & Särkkä's reduced-rank GP basis).

    Parameters
    ----------
    x : array_like
        (n, d) coordinates, already mapped into [−1, 1].
    functions : int
        Basis functions per coordinate m.
    boundary : float
        L (> 1).

    Returns
    -------
    (phi, omega) : ndarray, ndarray
        (n, m^d) φ_j(x) = ∏_k L^(−1/2) sin(π j_k (x_k + L) / 2L) and (m^d, d) the
        square roots of the eigenvalues, π j_k / 2L.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    n, d = x.shape
    j = np.arange(1, int(functions) + 1)
    per = [np.sin(np.pi * j[None, :] * (x[:, k:k + 1] + boundary) / (2.0 * boundary))
           / math.sqrt(boundary) for k in range(d)]
    phi, omega = per[0], (np.pi * j / (2.0 * boundary))[:, None]
    for k in range(1, d):
        phi = (phi[:, :, None] * per[k][:, None, :]).reshape(n, -1)
        w = np.pi * j / (2.0 * boundary)
        omega = np.c_[np.repeat(omega, len(j), axis=0), np.tile(w, len(omega))]
    return phi, omega


class _BasisChannel:
    """One channel's residuals projected on a fixed reduced-rank basis (O(n m²) once)."""

    def __init__(self, name, x, r, jac, settings: StateDiscrepancySettings):
        self.name = name
        self.settings = settings
        d = x.shape[1]
        m = settings.functions(d)
        self.dims = d
        phi, self.omega = hilbert_basis(x, m, settings.boundary)
        self.samples = len(r)
        self.blocks = 1
        self.n_basis = phi.shape[1]
        self.variance = max(float(np.mean(r ** 2)), 1e-300)
        self.pp = phi.T @ phi
        self.pr = phi.T @ r
        self.pj = phi.T @ jac
        self.rr = float(r @ r)
        self.jr = jac.T @ r
        self.jj = jac.T @ jac
        shortest = min(3.42 * settings.boundary / m, 1.0)
        axis = np.geomspace(shortest, 4.0, settings.lengths)
        if d == 1:
            self.grid = axis
        else:
            mesh = np.meshgrid(*([axis] * d), indexing="ij")
            self.grid = [tuple(float(v) for v in point)
                         for point in np.stack([g.ravel() for g in mesh], axis=1)]
        self._axis = axis
        self._rotated: dict = {}

    def rotated(self, length):
        """(λ, r̃, J̃) on the data-supported directions of the basis for this length."""
        key = length_key(length)
        if key not in self._rotated:
            ell = np.atleast_1d(np.asarray(key, dtype=float))
            spec = np.sqrt(spectral_density(self.omega, ell, self.settings.kernel))
            gram = spec[:, None] * self.pp * spec[None, :]
            vals, vecs = np.linalg.eigh(0.5 * (gram + gram.T))
            keep = vals > 1e-10 * max(float(vals.max()), 1e-300)
            vals, vecs = vals[keep], vecs[:, keep]
            rot = vecs.T * spec[None, :] / np.sqrt(vals)[:, None]
            rt, jt = rot @ self.pr, rot @ self.pj
            # what lies outside the basis's span (eigenvalue 0 of ΦSΦᵀ): σ² only
            outside = (self.samples - len(vals), self.rr - float(rt @ rt),
                       self.jr - jt.T @ rt, self.jj - jt.T @ jt)
            self._rotated[key] = (vals, rt, jt, outside)
        return self._rotated[key]

    def terms(self, length, s2: float, n2: float):
        """log|K|, rᵀK⁻¹r, g = JᵀK⁻¹r and A = JᵀK⁻¹J (Woodbury through the basis)."""
        lam, rt, jt, (rest, rr, jr, jj) = self.rotated(length)
        d = s2 * lam + n2
        w = 1.0 / d
        jw = jt * w[:, None]
        logdet = float(np.sum(np.log(d))) + rest * math.log(n2)
        quad = float(rt @ (rt * w)) + rr / n2
        return logdet, quad, jw.T @ rt + jr / n2, jw.T @ jt + jj / n2

    def meat(self, length, s2: float, n2: float) -> np.ndarray:
        """M = JᵀKJ = s² JᵀΦSΦᵀJ + σ² JᵀJ."""
        lam, _, jt, _ = self.rotated(length)
        return s2 * (jt * lam[:, None]).T @ jt + n2 * self.jj

    def gram(self) -> np.ndarray:
        """JᵀJ of this channel."""
        return self.jj

    def neighbourhood(self, length):
        """The grid lengths within one grid step (per coordinate) of ``length``."""
        ell = np.log(np.atleast_1d(np.asarray(length, dtype=float)))
        step = float(np.log(self._axis[1] / self._axis[0]))
        if self.dims == 1:
            return self.grid[np.abs(np.log(self.grid) - ell[0]) <= 2.0 * step + 1e-9]
        return [g for g in self.grid
                if np.all(np.abs(np.log(np.asarray(g)) - ell) <= step + 1e-9)]


def state_discrepancy_covariance(series, coordinates=("temperature_C",),
                                 settings: StateDiscrepancySettings | None = None,
                                 scales: dict | None = None) -> StateDiscrepancyResult:
    """Fit a discrepancy δ(state) per channel, shared by the logs, and the covariances.

    Kennedy–O'Hagan's discrepancy as a function of the model's state (e.g. its
    temperature, or temperature and martensite fraction) instead of time: one
    Gaussian-process function per channel, the same for every log, so that a missing
    term that is a smooth function of the state (thermal expansion ∝ T − T_amb) is
    one function seen again in each log rather than an independent lobe per log.
    The kernel is approximated by Solin & Särkkä's reduced-rank Hilbert-space basis
    (m Laplacian eigenfunctions per coordinate on [−L, L], weighted by the kernel's
    spectral density), so that the cost is O(n m²) once plus O(m³) per candidate
    length, instead of a dense n × n decomposition. Otherwise as
    :func:`discrepancy_covariance`: REML of (ℓ per coordinate, s, σ) per channel,
    likelihood-ratio test, the covariance of the reported estimate B⁻¹(JᵀKJ)B⁻¹.

    Parameters
    ----------
    series : iterable of tuple
        ``(channel, states, residuals, jacobian)`` per log and channel: ``states``
        (n, d) the model's value of each coordinate at the residual's samples (or (n,)
        for one), residuals (n,) and Jacobian rows (n, p) weighted (residual/σ).
        Non-finite residuals or states are dropped. The series of one channel are
        pooled (one function shared by the logs).
    coordinates : sequence of str
        Names of the d coordinates (reported; lengths are in their units).
    settings : StateDiscrepancySettings, optional
        Kernel, basis size, grid.
    scales : dict of str to float, optional
        Per channel, σ of the weights (reported s and σ in channel units); default 1.

    Returns
    -------
    StateDiscrepancyResult

    Raises
    ------
    InputError
        No series with two or more finite samples, or states of the wrong width.

    Examples
    --------
    White residuals give back the Fisher covariance 1/n:

    >>> rng = np.random.default_rng(3)
    >>> x = np.linspace(20.0, 80.0, 400)
    >>> res = state_discrepancy_covariance([("x", x, rng.standard_normal(400),
    ...                                     np.ones((400, 1)))])
    >>> bool(0.9 < res.covariance[0, 0] * 400 < 1.1), res.channels[0].s < 0.1
    (True, True)
    """
    settings = settings or StateDiscrepancySettings()
    coordinates = tuple(str(c) for c in coordinates)
    d = len(coordinates)
    scales = dict(scales or {})
    grouped: dict = {}
    p = None
    for channel, x, r, jac in series:
        x = np.asarray(x, dtype=float).reshape(len(np.ravel(r)), -1)
        if x.shape[1] != d:
            raise InputError(f"state_discrepancy_covariance: {x.shape[1]} state columns for "
                             f"{d} coordinates ({', '.join(coordinates)})")
        r = np.asarray(r, dtype=float).ravel()
        jac = np.atleast_2d(np.asarray(jac, dtype=float))
        keep = np.isfinite(r) & np.all(np.isfinite(x), axis=1)
        if keep.sum() < 2:
            continue
        p = jac.shape[1]
        grouped.setdefault(str(channel), []).append((x[keep], r[keep], jac[keep]))
    if p is None:
        raise InputError("state_discrepancy_covariance: no residual series with 2 or more "
                         "samples")
    channels, ranges = [], {}
    for name, pieces in grouped.items():
        x = np.vstack([q[0] for q in pieces])
        lo, hi = x.min(axis=0), x.max(axis=0)
        half = np.where(hi > lo, 0.5 * (hi - lo), 1.0)
        ranges[name] = half
        channels.append(_BasisChannel(name, (x - 0.5 * (hi + lo)) / half,
                                      np.concatenate([q[1] for q in pieces]),
                                      np.vstack([q[2] for q in pieces]), settings))
    raw = fit_channels(channels, settings, scales, settings.kernel, DiscrepancyResult)
    fitted = []
    for ch, c in zip(channels, raw.channels, strict=True):
        ell = np.atleast_1d(np.asarray(c.length, dtype=float)) * ranges[ch.name]
        fitted.append(StateChannelDiscrepancy(
            channel=c.channel, kernel=c.kernel, s=c.s,
            lengths=dict(zip(coordinates, (float(v) for v in ell), strict=True)),
            sigma=c.sigma, samples=c.samples, basis=ch.n_basis,
            lr_statistic=c.lr_statistic, significant=c.significant))
    return StateDiscrepancyResult(channels=fitted, covariance=raw.covariance,
                                  covariance_gls=raw.covariance_gls,
                                  neg2_log_likelihood=raw.neg2_log_likelihood,
                                  coordinates=coordinates, settings=settings)


def _state_assumption(result: StateDiscrepancyResult) -> str:
    """:data:`STATE_ASSUMPTION` filled in for ``result``."""
    st = result.settings
    basis = sorted({c.basis for c in result.channels}) or [0]
    method = "restricted maximum likelihood" if st.restricted else "maximum likelihood"
    return STATE_ASSUMPTION.format(coordinates=" and ".join(result.coordinates),
                                   kernel=st.kernel, basis="/".join(str(b) for b in basis),
                                   method=method, level=st.test_level)


def state_discrepancy_json(result: StateDiscrepancyResult) -> dict:
    """The FIT.json ``discrepancy_state`` entry: assumption, settings, fit per channel.

    Parameters
    ----------
    result : StateDiscrepancyResult
        A fitted state-coordinate discrepancy.

    Returns
    -------
    dict
        ``{"assumes", "coordinates", "kernel", "boundary", "restricted", "test_level",
        "channels": [...]}``.
    """
    st = result.settings
    return {"assumes": _state_assumption(result), "coordinates": list(result.coordinates),
            "kernel": st.kernel, "boundary": float(st.boundary),
            "restricted": bool(st.restricted), "test_level": float(st.test_level),
            "channels": [c.to_dict() for c in result.channels]}


def state_discrepancy_lines(result: StateDiscrepancyResult) -> list[str]:
    """Summary lines: s, the lengths, σ per channel and what ``± state`` assumes.

    Parameters
    ----------
    result : StateDiscrepancyResult
        A fitted state-coordinate discrepancy.

    Returns
    -------
    list of str
    """
    lines = [f"state discrepancy {c.channel}: s {c.s:.3g}, lengths "
             + ", ".join(f"{k} {v:.3g}" for k, v in c.lengths.items())
             + f", white sigma {c.sigma:.3g} ({c.kernel}, {c.basis} basis functions, "
             f"{c.samples} samples, 2ΔlogL {c.lr_statistic:.3g}"
             + ("" if c.significant else ": not significant, s = 0") + ")"
             for c in result.channels]
    lines.append("± state: " + _state_assumption(result))
    return lines

"""Parameter uncertainty from the Fisher information, and identifiability warnings.

With residuals weighted by the noise of their channel, the Fisher information
at the optimum is ``F = JᵀJ`` (the Gauss–Newton Hessian) and the asymptotic
covariance of the unknowns is ``F⁻¹``, mapped back to physical units by the
parameter scales. Offsets (nuisance parameters) are part of ``F``, so the
parameters' covariance accounts for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Uncertainty", "fisher_uncertainty", "at_bound", "TEMPERATURE_SCALE_GROUP"]

#: Parameters that trade off against a scaling of the (unmeasured) temperature:
#: heating gain 1/(ρ c V), convection h(T), the transformation curves μ±, σ±.
HEATING_GROUP = ("density", "specific_heat", "volume", "surface_area", "h0", "h1", "h2",
                 "ambient_temperature")
CURVE_GROUP = ("mu_plus", "sigma_plus", "mu_minus", "sigma_minus")
TEMPERATURE_SCALE_GROUP = HEATING_GROUP + CURVE_GROUP

#: 97.5 % quantile of the standard normal distribution.
Z95 = 1.959963984540054


@dataclass
class Uncertainty:
    """Covariance-based uncertainty of the estimated parameters.

    Attributes
    ----------
    names : list of str
        Estimated parameters (then offsets are in ``offset_std``).
    covariance : ndarray
        Covariance of the parameters, physical units (NaN where not identifiable).
    std : ndarray
        Standard deviations (NaN where not identifiable).
    correlation : ndarray
        Correlation matrix (NaN rows for non-identifiable parameters).
    offset_std : ndarray
        Standard deviations of the offsets.
    condition_number : float
        Condition number of the normalised Fisher information (scale free).
    weak_direction : dict of str to float
        Components of its weakest eigenvector on the parameters (largest first).
    identifiable : bool
        False when JᵀJ is (near-)singular or a pair is indistinguishable.
    warnings : list of str
        One-line messages (at-bound, correlated pairs, near-singular JᵀJ, …).
    """

    names: list[str]
    covariance: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    offset_std: np.ndarray
    condition_number: float
    weak_direction: dict = field(default_factory=dict)
    identifiable: bool = True
    warnings: list[str] = field(default_factory=list)

    def ci95(self, values) -> list:
        """Wald 95 % intervals ``value ± 1.96 std`` (``None`` where not identifiable).

        Parameters
        ----------
        values : sequence of float
            The estimates, in the order of ``names``.

        Returns
        -------
        list of [float, float] or None
        """
        out = []
        for v, s in zip(values, self.std, strict=True):
            out.append(None if not math.isfinite(s) else [v - Z95 * s, v + Z95 * s])
        return out


def at_bound(u, lower, upper, n: int) -> list[bool]:
    """Whether each of the first ``n`` unknowns sits at a bound (within 10⁻⁷ of the width).

    Parameters
    ----------
    u : ndarray
        Unknowns (scaled parameters first).
    lower, upper : ndarray
        Their bounds.
    n : int
        Number of parameters checked (the offsets after them are unbounded).

    Returns
    -------
    list of bool
    """
    width = upper[:n] - lower[:n]
    return [bool(u[j] - lower[j] <= 1e-7 * width[j] or upper[j] - u[j] <= 1e-7 * width[j])
            for j in range(n)]


def fisher_uncertainty(jacobian, names, scale, values, at_bound, channels, *,
                       correlation_threshold=0.99, condition_threshold=1e8) -> Uncertainty:
    """Covariance, correlations and identifiability warnings at an optimum.

    Parameters
    ----------
    jacobian : ndarray
        Weighted residual Jacobian w.r.t. the unknowns (scaled parameters first,
        then offsets), at the optimum.
    names : list of str
        Estimated parameter names.
    scale : ndarray
        Parameter scales (value = scale · z).
    values : ndarray
        Parameter values (physical).
    at_bound : list of bool
        Whether each parameter sits at a bound.
    channels : list of str
        Fitted channels (to explain trade-offs when temperature is not measured).
    correlation_threshold, condition_threshold : float
        See :class:`~identification.settings.FitSettings`.

    Returns
    -------
    Uncertainty
    """
    n_z = len(names)
    fisher = jacobian.T @ jacobian
    diag = np.diag(fisher).copy()
    messages: list[str] = []
    dead = diag <= 1e-14 * max(1.0, float(np.max(diag)) if len(diag) else 1.0)
    for j in np.flatnonzero(dead[:n_z]):
        messages.append(f"{names[j]} has no effect on the fitted channels "
                        f"({', '.join(channels)}): fix it (remove it from --estimate)")
    live = ~dead
    d = np.where(live, np.sqrt(np.where(live, diag, 1.0)), 1.0)
    normalised = fisher[np.ix_(live, live)] / np.outer(d[live], d[live])
    eigval, eigvec = np.linalg.eigh(normalised)
    lam_max = max(float(eigval[-1]), 1e-300) if len(eigval) else 1.0
    lam_min = float(eigval[0]) if len(eigval) else 1.0
    condition = lam_max / lam_min if lam_min > 0 else math.inf
    cov_u = np.full_like(fisher, np.nan)
    singular = dead.any()
    if len(eigval):
        # pseudo-inverse: directions below the condition threshold are treated as unknown
        keep = eigval > lam_max / condition_threshold
        inv = (eigvec[:, keep] / eigval[keep]) @ eigvec[:, keep].T
        cov_live = inv / np.outer(d[live], d[live])
        cov_u[np.ix_(live, live)] = cov_live
        if not keep.all():
            singular = True
            weakness = np.abs(eigvec[:, ~keep]).max(axis=1)
            for k, idx in enumerate(np.flatnonzero(live)):
                if weakness[k] > 0.05:
                    cov_u[idx, :] = np.nan
                    cov_u[:, idx] = np.nan
    live_names = [n for n, ok in zip(names + ["offset"] * (len(diag) - n_z), live, strict=True)
                  if ok]
    weak = {}
    if len(eigval):
        comp = eigvec[:, 0]
        order = np.argsort(-np.abs(comp))
        weak = {live_names[k]: float(comp[k]) for k in order
                if abs(comp[k]) > 0.2 and k < len(live_names) and live_names[k] != "offset"}
    cov = cov_u[:n_z, :n_z] * np.outer(scale, scale)
    std = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    np.fill_diagonal(corr, np.where(np.isfinite(std), 1.0, np.nan))
    offset_std = np.sqrt(np.abs(np.diag(cov_u)[n_z:]))
    # pairs that cannot be told apart: from the normalised Fisher information itself
    # (finite even when the covariance is not)
    pairs = []
    full_corr = np.full((n_z, n_z), np.nan)
    if len(eigval) and lam_min > 0:
        inv_all = (eigvec / eigval) @ eigvec.T
        sd = np.sqrt(np.diag(inv_all))
        corr_all = inv_all / np.outer(sd, sd)
        idx_z = [k for k, i in enumerate(np.flatnonzero(live)) if i < n_z]
        for a in range(len(idx_z)):
            for b in range(a + 1, len(idx_z)):
                ia, ib = np.flatnonzero(live)[idx_z[a]], np.flatnonzero(live)[idx_z[b]]
                full_corr[ia, ib] = full_corr[ib, ia] = corr_all[idx_z[a], idx_z[b]]
    for a in range(n_z):
        for b in range(a + 1, n_z):
            c = full_corr[a, b]
            if math.isfinite(c) and abs(c) >= correlation_threshold:
                pairs.append((abs(c), a, b, c))
    ranked = sorted(pairs, reverse=True)
    for _, a, b, c in ranked[:3]:
        messages.append(f"{names[a]} and {names[b]} trade off (correlation {c:+.4f}): their "
                        "individual std (Fisher) assumes white residuals and the model right, "
                        "so the data pin only a combination of them; see std_robust / "
                        "--profile, or fix one of them (--set, and drop it from --estimate)")
    if len(ranked) > 3:
        messages.append(f"{len(ranked) - 3} more pairs have |correlation| ≥ "
                        f"{correlation_threshold:g} (see the correlation matrix)")
    if "stroke" in names and "position_mm" not in channels:
        messages.append("stroke is only seen through the wire length in the resistance without a "
                        "position_mm channel: fix it (datasheet or a position measurement)")
    if condition > condition_threshold or (singular and not dead.any()):
        named = ", ".join(f"{k} {v:+.2f}" for k, v in weak.items()) or "offsets"
        messages.append(f"JᵀJ is near-singular (condition number {condition:.3g}): the direction "
                        f"({named}) is not determined by the data; fix one of "
                        f"{', '.join(weak) or 'the offsets'}")
    if "temperature_C" not in channels:
        heating = [n for n in names if n in HEATING_GROUP]
        curves = [n for n in names if n in CURVE_GROUP]
        if heating and curves:
            messages.append(
                "no temperature channel: the temperature scale trades off against the heating "
                f"gain and convection ({', '.join(heating)}) and the transformation curves "
                f"({', '.join(curves)}); fix {', '.join(heating)} (from a run with a temperature "
                f"sensor or a datasheet) or fix {', '.join(curves)} (datasheet A_s, A_f, M_s, M_f)"
                ", or add a temperature_C channel")
    for j, flag in enumerate(at_bound):
        if flag:
            messages.append(f"{names[j]} = {values[j]:.6g} is at a bound: the optimum may lie "
                            f"beyond it; widen --bounds {names[j]}=LO:HI or fix it")
    identifiable = not (singular or condition > condition_threshold or pairs)
    corr = np.where(np.isfinite(corr), corr, full_corr)
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(names=list(names), covariance=cov, std=std, correlation=corr,
                       offset_std=offset_std, condition_number=condition, weak_direction=weak,
                       identifiable=identifiable, warnings=messages)

"""``FitSolution``: what a solver hands to the result (optimum, noise, weighted Jacobian)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FitSolution"]


@dataclass
class FitSolution:
    """Outcome of a solver of the fit (single or multiple shooting), before any statistics.

    :meth:`identification.FitResult.from_solution` turns it into a result
    (uncertainty, at-bound flags, summaries).

    Attributes
    ----------
    status : str
        ``converged``, ``max_iterations`` or ``failed``.
    message : str
        Why the solver stopped (the reason of a failure).
    u : ndarray or None
        Unknowns at the optimum (``None`` when the solver failed).
    cost : float
        ½ Σ (residual/σ)² at ``u`` with the noise ``sigma``.
    iterations : int
        Solver iterations, including re-weighting rounds.
    sigma : dict of str to float
        Noise per channel of the weights (given or estimated).
    jacobian : ndarray or None
        Weighted residual Jacobian at ``u`` with ``sigma`` (the Fisher information is JᵀJ).
    starts : int
        Number of starts.
    reached_best : int
        Starts that reached the best cost (within ``FitSettings.start_tolerance``).
    start_costs : list of float or None
        Final cost of every start (``None`` where not finite).
    start_runs : list of dict
        Per start, before noise re-weighting: ``{"start", "cost", "iterations",
        "status", "message"}`` (1-based start number, cost ``None`` where not finite,
        the solver's reason for stopping).
    """

    status: str
    message: str
    u: np.ndarray | None
    cost: float
    iterations: int
    sigma: dict
    jacobian: np.ndarray | None
    starts: int = 1
    reached_best: int = 0
    start_costs: list | None = None
    start_runs: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True unless the solver failed."""
        return self.status != "failed"

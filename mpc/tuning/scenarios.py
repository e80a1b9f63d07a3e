"""The closed-loop runs the tuning objective sums: references × plant variants."""

from __future__ import annotations

from dataclasses import dataclass

from sma_casadi.parameters import Parameters

from .settings import TuningSettings

__all__ = ["TuningScenario", "robust_variants", "tuning_scenarios"]


@dataclass(frozen=True)
class TuningScenario:
    """One closed-loop run of the objective: a reference on one plant variant.

    Attributes
    ----------
    reference : Sine or Step
    params : Parameters
    label : str
        E.g. ``sine:0.2`` or ``sine:0.2 h0-10% mu-10%``.
    duration : float
        [s]
    """

    reference: object
    params: Parameters
    label: str
    duration: float

    def samples(self, sample_time: float) -> int:
        """Number of controller samples.

        Parameters
        ----------
        sample_time : float
            [s]

        Returns
        -------
        int
            ``round(duration / sample_time)``.
        """
        return int(round(self.duration / sample_time))


def robust_variants(params: Parameters, fraction: float) -> list[tuple[str, Parameters]]:
    """The model and, if ``fraction > 0``, four perturbed wires.

    Parameters
    ----------
    params : Parameters
        The model.
    fraction : float
        Relative perturbation p (0.1 for ±10 %).

    The corners perturb the convection h0 by ±fraction and both transformation
    centres μ+ and μ− by ±fraction (relative, in °C), i.e. a wire that cools
    better or worse and transforms earlier or later than the model.

    Returns
    -------
    list of (label, Parameters)
    """
    variants = [("nominal", params)]
    if fraction <= 0:
        return variants
    pct = f"{100 * fraction:g}%"
    for sh in (-1, 1):
        for sm in (-1, 1):
            label = f"h0{'+' if sh > 0 else '-'}{pct} mu{'+' if sm > 0 else '-'}{pct}"
            variants.append((label, params.replace(h0=params.h0 * (1 + sh * fraction),
                                                   mu_plus=params.mu_plus * (1 + sm * fraction),
                                                   mu_minus=params.mu_minus * (1 + sm * fraction))))
    return variants


def tuning_scenarios(params: Parameters, settings: TuningSettings) -> list[TuningScenario]:
    """Every (reference, plant variant) pair the objective sums.

    Parameters
    ----------
    params : Parameters
    settings : TuningSettings

    Returns
    -------
    list of TuningScenario
    """
    scenarios = []
    for reference in settings.references:
        duration = settings.duration or reference.default_duration()
        for label, variant in robust_variants(params, settings.robust):
            name = getattr(reference, "label", str(reference))
            scenarios.append(TuningScenario(reference, variant, name if label == "nominal"
                                            else f"{name} {label}", float(duration)))
    return scenarios



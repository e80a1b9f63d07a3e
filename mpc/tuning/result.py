"""What the autotuner returns: :class:`TuningResult` (GAINS.json, summary), or raises
:class:`TuningFailed`."""

from __future__ import annotations

from dataclasses import dataclass, field

from sma_casadi.controllers import PIDGains, save_gains

from .plots import plot_tuning

__all__ = ["TuningFailed", "TuningResult"]


class TuningFailed(RuntimeError):
    """The tuner found no gains better than the start that respect tmax.

    Parameters
    ----------
    message : str
        One line naming the start used and why it failed.
    result : TuningResult, optional

    Attributes
    ----------
    result : TuningResult or None
        What the last attempt gave, for inspection.
    """

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


@dataclass
class TuningResult:
    """Tuned gains and how they were verified.

    Attributes
    ----------
    controller : str
    gains, initial_gains : PIDGains or CascadeGains
    start : str
        Which start the optimiser was run from (``"simc"``: the model core's default rule).
    objective, initial_objective : float
        Exact re-simulation objective of the tuned and of the starting gains.
    smoothed_objective : float
        The optimiser's own (smoothed, coarse) objective at the solution.
    max_temperature_C, initial_max_temperature_C : float
        Exact re-simulation, over all scenarios.
    status : str
        The solver's return status of the round that gave the gains.
    iterations : int
        Solver iterations over all rounds.
    wall_time_s : float
    tmax : float
        The temperature limit [°C].
    solver : str
        ``"levenberg-marquardt"`` or ``"ipopt (<hessian>)"``.
    scenarios : list of str
    references : list of str
    runs, initial_runs : list of ClosedLoopResult
        Exact re-simulations, one per scenario.
    """

    controller: str
    gains: object
    initial_gains: object
    start: str
    objective: float
    initial_objective: float
    smoothed_objective: float
    max_temperature_C: float
    initial_max_temperature_C: float
    status: str
    iterations: int
    wall_time_s: float
    tmax: float
    solver: str = "levenberg-marquardt"
    scenarios: list = field(default_factory=list)
    references: list = field(default_factory=list)
    runs: list = field(default_factory=list, repr=False)
    initial_runs: list = field(default_factory=list, repr=False)

    @property
    def improvement(self) -> float:
        """Relative reduction of the exact objective (0.3 = 30 % lower, −2 = 200 % higher)."""
        return 1.0 - self.objective / self.initial_objective

    @property
    def start_breaks_tmax(self) -> bool:
        """Whether the start's exact run goes above tmax (then any result below it is kept)."""
        return self.initial_max_temperature_C > self.tmax

    def to_json(self) -> dict:
        """GAINS.json content (design keys first, then extra ones).

        Returns
        -------
        dict
            The GAINS.json document (docs/contracts.md, "GAINS.json").
        """
        return {"controller": self.controller, "gains": self.gains.to_dict(),
                "objective": self.objective, "initial_objective": self.initial_objective,
                "max_temperature_C": self.max_temperature_C, "wall_time_s": self.wall_time_s,
                "start": self.start, "initial_gains": self.initial_gains.to_dict(),
                "initial_max_temperature_C": self.initial_max_temperature_C,
                "smoothed_objective": self.smoothed_objective, "status": self.status,
                "iterations": self.iterations, "solver": self.solver, "tmax": self.tmax,
                "references": self.references, "scenarios": self.scenarios}

    def save(self, path):
        """Write GAINS.json atomically (:func:`sma_casadi.controllers.save_gains`).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
            The file written.
        """
        record = self.to_json()
        record.pop("controller"), record.pop("gains")
        return save_gains(path, self.controller, self.gains, **record)

    def summary(self) -> str:
        """A few lines for the terminal.

        Returns
        -------
        str
            Start and tuned gains, objective and temperature before and after, solver
            status (and a note when the start breaks tmax).
        """
        def fmt(g):
            return ", ".join(f"{k}={v:.4g}" for k, v in g.to_dict().items()) if isinstance(
                g, PIDGains) else f"outer({fmt(g.outer)}) inner({fmt(g.inner)})"
        change = "lower" if self.improvement >= 0 else "higher"
        text = (f"{self.controller}: start {self.start}: {fmt(self.initial_gains)}\n"
                f"  tuned: {fmt(self.gains)}\n"
                f"  exact objective {self.initial_objective:.5g} -> {self.objective:.5g} "
                f"({100 * abs(self.improvement):.1f} % {change}), max T "
                f"{self.initial_max_temperature_C:.1f} -> {self.max_temperature_C:.1f} °C "
                f"(tmax {self.tmax:g}); {self.solver} {self.status}, {self.iterations} it, "
                f"{self.wall_time_s:.1f} s")
        if self.start_breaks_tmax and not self.objective < self.initial_objective:
            text += (f"\n  the start breaks the temperature bound "
                     f"({self.initial_max_temperature_C:.2f} > tmax {self.tmax:g} °C): the "
                     "feasible result is kept although its objective is higher")
        return text

    def plot(self, path=None):
        """Before/after tracking and temperature, one column per scenario.

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there.

        Returns
        -------
        matplotlib.figure.Figure
        """
        return plot_tuning(self, path)

"""``FitResult``: estimated parameters, uncertainty, diagnostics, FIT.json, summary and plot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sma_casadi.data import finite_or_none, write_json
from sma_casadi.frames import parameter_frame
from sma_casadi.model import OUTPUT_NAMES
from sma_casadi.parameters import Parameters, save_parameters

from .discrepancy import discrepancy_json, discrepancy_lines
from .plots import CHANNEL_LABELS, plot_measured_vs_model
from .report import ResidualReport, residual_report
from .solution import FitSolution
from .uncertainty import at_bound, fisher_uncertainty

__all__ = ["FitResult", "CHANNEL_LABELS"]


_num = finite_or_none


def _robust(entry: dict, source: dict) -> dict:
    """``entry`` with ``std_robust`` from ``source`` when it has one."""
    if "std_robust" in source:
        entry["std_robust"] = _num(source["std_robust"])
    return entry


class FitResult:
    """Outcome of :func:`identification.fit`.

    Attributes
    ----------
    status : str
        ``converged``, ``max_iterations`` or ``failed``.
    message : str
        Why the solver stopped (the reason of a failure).
    cost : float
        ½ Σ (residual/σ)² at the optimum with the reported noise σ.
    iterations : int
        Levenberg–Marquardt iterations of the best start, including re-weighting rounds.
    wall_time : float
        [s].
    estimate : list of str
        Estimated parameter names.
    start : dict of str to float
        Their start values.
    values : dict of str to float
        Their estimates.
    std : dict of str to float
        Standard deviations (NaN when not identifiable).
    at_bound : dict of str to bool
        Whether each estimate sits on a bound.
    sigma : dict of str to float
        Noise per channel used for the weights (given or estimated).
    rmse : dict of str to float
        Root-mean-square residual per channel.
    offsets : dict
        ``{experiment: {channel: {"value", "std"}}}`` for the nuisance offsets.
    initial_temperatures : dict
        ``{experiment: {"value", "std"}}`` when T0 is estimated (else empty).
    starts : dict
        ``{"n", "reached_best", "costs", "runs"}`` of the multi-start; ``runs`` holds
        per start ``{"start", "cost", "iterations", "status", "message"}``.
    std_robust : dict of str to float
        Block-sandwich std per estimated parameter (honest when the residuals are
        structured; :mod:`identification.report`).
    std_discrepancy, std_discrepancy_gls : dict of str to float
        Std per estimated parameter under the fitted Gaussian-process model discrepancy
        (:mod:`identification.discrepancy`): of the reported estimate, and of the GLS one.
    report : ResidualReport or None
        Residual diagnostics, robust std, RMSE per log, information criteria.
    uncertainty : Uncertainty
        Covariance, correlation, condition number, weakest direction.
    warnings : list of str
        Identifiability and at-bound warnings (one line each).
    validation : ValidationResult or None
        Set by :meth:`validate`.
    profiles : list of ProfileResult
        Set by :meth:`profile`.

    Parameters
    ----------
    problem : FitProblem
        The problem that was solved (kept as ``problem``).
    u : ndarray
        Unknowns at the optimum (kept as ``u``).
    status, message, cost, iterations, sigma, uncertainty, wall_time
        As the attributes.
    at_bound : list of bool
        Per estimated parameter (empty when the fit failed).
    starts : dict
        ``{"n", "reached_best", "costs", "runs"}``.
    report : ResidualReport, optional
        Residual diagnostics and robust uncertainty
        (:func:`~identification.report.residual_report`).

    Notes
    -----
    :meth:`from_solution` builds a result from a solver's :class:`FitSolution`
    (uncertainty and at-bound flags included); :meth:`failed` one for a failed fit.
    """

    def __init__(self, problem, u, status, message, cost, iterations, sigma, uncertainty,
                 at_bound, starts, wall_time, report: ResidualReport | None = None):
        self.problem = problem
        self.u = np.asarray(u, float)
        self.status = status
        self.message = message
        self.cost = float(cost)
        self.iterations = int(iterations)
        self.wall_time = float(wall_time)
        self.estimate = list(problem.estimate)
        self.start = {n: float(getattr(problem.base, n)) for n in self.estimate}
        self.sigma = dict(sigma or {})
        self.uncertainty = uncertainty
        self.starts = dict(starts)
        self.starts.setdefault("runs", [])
        self.report = report
        self.validation = None
        self.profiles = []
        n_z = problem.n_z
        if uncertainty is not None:
            vals = problem.scale * self.u[:n_z]
            self.values = dict(zip(self.estimate, vals.tolist(), strict=True))
            self.std = dict(zip(self.estimate, uncertainty.std.tolist(), strict=True))
            self.at_bound = dict(zip(self.estimate, at_bound, strict=True))
            self.warnings = list(uncertainty.warnings)
            residuals = (report.residuals if report is not None and report.residuals is not None
                         else problem.raw_residuals(self.u))
            self.rmse = problem.channel_rmse(residuals)
            off_std = uncertainty.offset_std
            self.offsets = {}
            for k, ((name, channel), value) in enumerate(problem.offsets(self.u).items()):
                self.offsets.setdefault(name, {})[channel] = {"value": value,
                                                              "std": float(off_std[k])}
            n_off = len(problem.offset_keys)
            slots = problem.initial_slots()
            self.initial_temperatures = {
                name: {"value": value, "std": float(off_std[n_off + slots[name]])}
                for name, value in problem.initial_temperatures(self.u).items()}
        else:
            self.values = dict(self.start)
            self.std = dict.fromkeys(self.estimate, math.nan)
            self.at_bound = dict.fromkeys(self.estimate, False)
            self.warnings = []
            self.rmse = {}
            self.offsets = {}
            self.initial_temperatures = {}
        self.std_robust = dict.fromkeys(self.estimate, math.nan)
        if report is not None:
            for j, n in enumerate(self.estimate):
                # a direction the Fisher information cannot resolve has no robust std either
                if math.isfinite(self.std[n]):
                    self.std_robust[n] = float(report.robust_std[j])
            self.warnings = list(report.warnings) + self.warnings
            n_off = len(problem.offset_keys)
            rob = report.robust_nuisance_std
            for k, (name, channel) in enumerate(problem.offset_keys):
                self.offsets[name][channel]["std_robust"] = float(rob[k])
            slots = problem.initial_slots()
            for name, d in self.initial_temperatures.items():
                d["std_robust"] = float(rob[n_off + slots[name]])
        self.warnings += problem.initial_state_warnings(self.u)
        if status == "max_iterations":
            self.warnings.append(f"the solver stopped after {self.iterations} iterations without "
                                 "converging: raise max_iterations or improve the start")

    @classmethod
    def from_solution(cls, problem, solution: FitSolution, wall_time: float) -> FitResult:
        """The result of a solver's solution: at-bound flags, Fisher uncertainty, diagnostics.

        Parameters
        ----------
        problem : FitProblem
            The problem solved (its settings give the identifiability thresholds).
        solution : FitSolution
            What the solver returned.
        wall_time : float
            Duration of the fit [s].

        Returns
        -------
        FitResult
            :meth:`failed` when the solver failed.
        """
        if not solution.ok:
            return cls.failed(problem, solution.message, solution.starts, wall_time,
                              solution.start_runs)
        u = solution.u
        n_z = problem.n_z
        flags = at_bound(u, problem.lower, problem.upper, n_z)
        settings = problem.settings
        unc = fisher_uncertainty(solution.jacobian, problem.estimate, problem.scale,
                                 problem.scale * u[:n_z], flags, problem.channels,
                                 correlation_threshold=settings.correlation_threshold,
                                 condition_threshold=settings.condition_threshold)
        estimated = sum(1 for c in problem.channels if c not in settings.sigma)
        report = residual_report(problem, u, solution.sigma, solution.jacobian, estimated)
        return cls(problem=problem, u=u, status=solution.status, message=solution.message,
                   cost=solution.cost, iterations=solution.iterations, sigma=solution.sigma,
                   uncertainty=unc, at_bound=flags,
                   starts={"n": solution.starts, "reached_best": solution.reached_best,
                           "costs": solution.start_costs, "runs": solution.start_runs},
                   wall_time=wall_time, report=report)

    @classmethod
    def failed(cls, problem, reason: str, starts: int, wall_time: float,
               runs: list | None = None) -> FitResult:
        """A result for a fit whose solver failed (``status == "failed"``).

        Parameters
        ----------
        problem : FitProblem
            The problem.
        reason : str
            The solver's message.
        starts : int
            Number of starts tried.
        wall_time : float
            Duration of the fit [s].
        runs : list of dict, optional
            Per start ``{"start", "cost", "iterations", "status", "message"}``.

        Returns
        -------
        FitResult
            Values at their start, no uncertainty.
        """
        z = np.asarray([getattr(problem.base, n) for n in problem.estimate]) / problem.scale
        u = np.r_[z, np.zeros(len(problem.offset_keys)), problem.initial_start()]
        return cls(problem, u, "failed", reason, math.nan, 0, {}, None, [],
                   {"n": starts, "reached_best": 0, "costs": [None] * starts,
                    "runs": list(runs or [])}, wall_time)

    # -------------------------------------------------------------------------------------
    def _discrepancy_dict(self, gls: bool) -> dict:
        """Per estimated parameter, its discrepancy std (NaN where Fisher's is)."""
        out = dict.fromkeys(self.estimate, math.nan)
        std = (None if self.report is None
               else self.report.discrepancy_gls_std if gls else self.report.discrepancy_std)
        if std is not None:
            for j, n in enumerate(self.estimate):
                if math.isfinite(self.std[n]):
                    out[n] = float(std[j])
        return out

    @property
    def std_discrepancy(self) -> dict:
        """Std per estimated parameter under the Gaussian-process model discrepancy.

        Of the reported estimate (:mod:`identification.discrepancy`); computed on first
        use (a few seconds for long logs), NaN without a residual report.
        """
        return self._discrepancy_dict(gls=False)

    @property
    def std_discrepancy_gls(self) -> dict:
        """The same for the GLS estimate (for comparison)."""
        return self._discrepancy_dict(gls=True)

    @property
    def ok(self) -> bool:
        """True unless the solver failed."""
        return self.status != "failed"

    @property
    def parameters(self) -> Parameters:
        """The full parameter set: fixed values and the estimates."""
        return self.problem.base.replace(**self.values)

    to_dataframe = parameter_frame

    def ci95(self) -> dict:
        """Wald 95 % intervals per estimated parameter (``None`` when not identifiable).

        Returns
        -------
        dict of str to [float, float] or None
            Per estimated parameter; all ``None`` when the uncertainty was not computed.
        """
        if self.uncertainty is None:
            return dict.fromkeys(self.estimate)
        return dict(zip(self.estimate, self.uncertainty.ci95(list(self.values.values())),
                        strict=True))

    def ci95_robust(self) -> dict:
        """95 % intervals ``value ± 1.96 std_robust`` (``None`` where not available).

        Returns
        -------
        dict of str to [float, float] or None
            Per estimated parameter.
        """
        return self._interval(self.std_robust)

    def ci95_discrepancy(self) -> dict:
        """95 % intervals ``value ± 1.96 std_discrepancy`` (``None`` where not available).

        Returns
        -------
        dict of str to [float, float] or None
            Per estimated parameter.
        """
        return self._interval(self.std_discrepancy)

    def _interval(self, std: dict) -> dict:
        """``value ± 1.96 std`` per estimated parameter (``None`` for a non-finite std)."""
        from .uncertainty import Z95

        out = {}
        for n in self.estimate:
            s = std[n]
            v = self.values[n]
            out[n] = [v - Z95 * s, v + Z95 * s] if math.isfinite(s) else None
        return out

    def to_json(self) -> dict:
        """The FIT.json document (DESIGN.md), plus diagnostic keys.

        The design's keys are ``status, cost, iterations, wall_time_s, parameters,
        fixed, correlation, channels``. Added: ``message`` (the solver's reason),
        ``warnings``, ``offsets`` (per experiment), ``starts``, ``identifiability``,
        ``experiments`` and, when computed, ``validation`` and ``profiles``; then
        per parameter ``std_robust`` and ``ci95_robust`` (block sandwich),
        ``std_discrepancy``, ``ci95_discrepancy`` and ``std_discrepancy_gls``
        (Gaussian-process model discrepancy, with its fitted s, ℓ, σ per channel under
        ``discrepancy``), per
        experiment ``rmse`` (train, per channel) and the initial temperature used,
        ``residuals`` (whiteness per log and channel), ``information_criteria``,
        ``starts["runs"]`` (every start's cost, iterations, status and reason) and
        ``max_step_s`` (the RK4 step used).
        Non-finite numbers (e.g. the std of a parameter the data cannot
        determine) are written as ``null``.

        Returns
        -------
        dict
            The document (docs/contracts.md, "FIT.json").
        """
        ci = self.ci95()
        ci_r = self.ci95_robust()
        ci_d = self.ci95_discrepancy()
        params = {n: {"value": _num(self.values[n]), "std": _num(self.std[n]),
                      "ci95": None if ci[n] is None else [_num(ci[n][0]), _num(ci[n][1])],
                      "at_bound": bool(self.at_bound[n]),
                      "std_robust": _num(self.std_robust[n]),
                      "ci95_robust": None if ci_r[n] is None else [_num(ci_r[n][0]),
                                                                   _num(ci_r[n][1])],
                      "std_discrepancy": _num(self.std_discrepancy[n]),
                      "ci95_discrepancy": None if ci_d[n] is None else [_num(ci_d[n][0]),
                                                                        _num(ci_d[n][1])],
                      "std_discrepancy_gls": _num(self.std_discrepancy_gls[n])}
                  for n in self.estimate}
        fixed = {n: float(v) for n, v in self.problem.base.to_dict().items()
                 if n not in self.estimate}
        if self.uncertainty is not None:
            matrix = [[_num(c) for c in row] for row in self.uncertainty.correlation]
        else:
            matrix = [[None] * len(self.estimate) for _ in self.estimate]
        doc = {
            "status": self.status,
            "cost": _num(self.cost),
            "iterations": self.iterations,
            "wall_time_s": self.wall_time,
            "parameters": params,
            "fixed": fixed,
            "correlation": {"names": list(self.estimate), "matrix": matrix},
            "channels": {c: {"rmse": _num(self.rmse.get(c)), "sigma": _num(self.sigma.get(c))}
                         for c in self.problem.channels},
            "message": self.message,
            "warnings": list(self.warnings),
            "offsets": {e: {c: _robust({"value": _num(d["value"]), "std": _num(d["std"])}, d)
                            for c, d in chans.items()} for e, chans in self.offsets.items()},
            "initial_temperatures": {e: _robust({"value": _num(d["value"]),
                                                 "std": _num(d["std"])}, d)
                                     for e, d in self.initial_temperatures.items()},
            "starts": {"n": self.starts["n"], "reached_best": self.starts["reached_best"],
                       "costs": [_num(c) for c in self.starts["costs"]],
                       "runs": [dict(run, cost=_num(run["cost"]))
                                for run in self.starts["runs"]]},
            "identifiability": None if self.uncertainty is None else {
                "identifiable": bool(self.uncertainty.identifiable),
                "condition_number": _num(self.uncertainty.condition_number),
                "weak_direction": {k: _num(v)
                                   for k, v in self.uncertainty.weak_direction.items()}},
            "experiments": [{"name": e.name, "samples": len(e.time),
                             "channels": list(e.measured),
                             "initial_temperature_C": e.initial_temperature}
                            for e in self.problem.experiments],
        }
        t0_used = self.problem.initial_temperature_report(self.u)
        for i, entry in enumerate(doc["experiments"]):
            if self.report is not None:
                entry["rmse"] = {c: _num(v) for c, v in self.report.experiment_rmse[i].items()}
            entry["T0_C"] = _num(t0_used[i][0])
            entry["T0_source"] = t0_used[i][1]
        if self.report is not None:
            doc["residuals"] = [d.to_dict() for d in self.report.diagnostics]
            doc["information_criteria"] = {k: _num(v) if isinstance(v, float) else v
                                           for k, v in self.report.information_criteria.items()}
            if self.report.discrepancy is not None:
                doc["discrepancy"] = discrepancy_json(self.report.discrepancy)
        doc["max_step_s"] = float(self.problem.max_step)
        if self.validation is not None:
            doc["validation"] = self.validation.to_dict()
        if self.profiles:
            doc["profiles"] = {p.name: p.to_dict() for p in self.profiles}
        return doc

    def save(self, path) -> Path:
        """Write FIT.json atomically.

        Parameters
        ----------
        path : str or Path
            Destination.

        Returns
        -------
        Path
        """
        return write_json(path, self.to_json())

    def save_parameters(self, path) -> Path:
        """Write the full parameter set as TOML/JSON that ``--params`` accepts.

        Parameters
        ----------
        path : str or Path
            Destination (``.toml`` or ``.json``).

        Returns
        -------
        Path
        """
        return save_parameters(self.parameters, path)

    def summary(self) -> str:
        """A printable table: name, start, value, ± std, then channels, offsets, warnings.

        Returns
        -------
        str
            The lines joined by newlines.
        """
        lines = [f"fit {self.status} after {self.iterations} iterations "
                 f"({self.wall_time:.2f} s), cost {self.cost:.6g}"
                 + (f": {self.message}" if self.status == "failed" else "")]
        if self.starts["n"] > 1:
            lines.append(f"{self.starts['reached_best']} of {self.starts['n']} starts reached "
                         "the best cost")
            costs = [run["cost"] for run in self.starts["runs"]
                     if run["cost"] is not None and math.isfinite(run["cost"])]
            best = min(costs) if costs else math.nan
            for run in self.starts["runs"]:
                cost = "n/a" if run["cost"] is None else f"{run['cost']:.6g}"
                # a start that ended far above the best start is a local minimum or
                # stalled, whatever its stopping test says
                far = run["cost"] is not None and best > 0 and run["cost"] > 10.0 * best
                lines.append(f"  start {run['start']}: cost {cost}, {run['iterations']} "
                             f"iterations, {run['status']} ({run['message']})"
                             + (f" — {run['cost'] / best:.3g}× the best: a local minimum, or "
                                "the model insensitive there" if far else ""))

        def fmt(x):
            return f"{x:.3g}" if math.isfinite(x) else "n/a"

        lines.append(f"{'parameter':<20}{'start':>14}{'value':>14}{'± std':>12}"
                     f"{'± robust':>12}{'± discr.':>12}")
        for n in self.estimate:
            flag = "  at bound" if self.at_bound[n] else ""
            lines.append(f"{n:<20}{self.start[n]:>14.6g}{self.values[n]:>14.6g}"
                         f"{fmt(self.std[n]):>12}{fmt(self.std_robust[n]):>12}"
                         f"{fmt(self.std_discrepancy[n]):>12}{flag}")
        for c in self.problem.channels:
            if c in self.rmse:
                lines.append(f"channel {c}: rmse {self.rmse[c]:.4g}, sigma {self.sigma[c]:.4g}")
        if self.report is not None:
            for e, rmse in zip(self.problem.experiments, self.report.experiment_rmse,
                               strict=True):
                lines.append(f"train {e.name}: " + ", ".join(f"{c} rmse {v:.4g}"
                                                             for c, v in rmse.items()))
            for d in self.report.diagnostics:
                lines.append(f"residuals {d.log} {d.channel}: integrated time "
                             f"{d.integrated_time:.3g} samples, {d.effective_samples:.0f} "
                             f"effective of {d.samples}, lag-1 {d.lag1:+.2f}"
                             + ("  structured" if d.structured else ""))
            lines.append(f"RK4 step {1e3 * self.problem.max_step:.3g} ms"
                         + (" (automatic: min(sample time, τ/20, stability bound))"
                            if self.problem.settings.automatic_step else ""))
            if self.report.discrepancy is not None:
                lines += discrepancy_lines(self.report.discrepancy)
            ic = self.report.information_criteria
            lines.append(f"information criteria (n {ic['n']}, k {ic['k']}): AIC {ic['aic']:.6g},"
                         f" BIC {ic['bic']:.6g} (comparable only between fits of the same data)")
        for e, chans in self.offsets.items():
            for c, d in chans.items():
                lines.append(f"offset {e} {c}: {d['value']:+.4g} ± {d['std']:.2g}")
        for e, d in self.initial_temperatures.items():
            lines.append(f"initial temperature {e}: {d['value']:.4g} ± {d['std']:.2g} °C")
        if self.validation is not None:
            lines.append(self.validation.summary())
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)

    def predictions(self) -> list[dict]:
        """Per experiment: ``{"name", "time", "measured": {ch: (t, y)}, "fitted": {ch: y},
        "idx", "states": {"temperature_C", "martensite_fraction"}}`` (the model's states).

        Returns
        -------
        list of dict
            One per experiment, in the problem's order; ``fitted`` includes the fitted
            offsets and ``idx`` maps each channel to its measured sample indices.
        """
        out = []
        offsets = self.problem.offsets(self.u)
        for i, e in enumerate(self.problem.experiments):
            y = self.problem.outputs(self.u, i)
            fitted = {}
            measured = {}
            for c, (idx, values) in e.measured.items():
                fitted[c] = y[OUTPUT_NAMES.index(c)] + offsets.get((e.name, c), 0.0)
                measured[c] = (e.time[idx], values)
            out.append({"name": e.name, "time": e.time, "measured": measured, "fitted": fitted,
                        "idx": {c: idx for c, (idx, _) in e.measured.items()},
                        "states": {"temperature_C": y[0], "martensite_fraction": y[1]}})
        return out

    def plot(self, path=None):
        """Measured vs fitted signals per channel (rows) and experiment (columns), with residuals.

        Parameters
        ----------
        path : str or Path, optional
            Save as PNG there (atomically).

        Returns
        -------
        matplotlib.figure.Figure
        """
        return plot_measured_vs_model(self.predictions(), self.problem.channels, path,
                                      title=f"fit ({self.status}): "
                                      + ", ".join(self.estimate))

    def validate(self, logs, supply: float | None = None, offsets: str = "baseline",
                 initial_temperatures: dict | None = None):
        """Prediction RMSE per channel on held-out logs (see :func:`identification.validate`).

        Parameters
        ----------
        logs : iterable of str, Path or ExperimentLog
            Logs that were not fitted.
        supply : float, optional
            PWM supply [V] for logs with ``duty``.
        offsets : str
            ``"baseline"`` (the held-out log's samples before its input changes) or
            ``"fit"`` (least squares over the whole held-out log, optimistic).
        initial_temperatures : dict of str to float, optional
            Given T0 [°C] per held-out log name.

        Returns
        -------
        ValidationResult
            Also kept as ``validation`` (and written to FIT.json).
        """
        from .validation import validate

        self.validation = validate(self, logs, supply=supply, offsets=offsets,
                                   initial_temperatures=initial_temperatures)
        return self.validation

    def profile(self, name: str, points: int = 13, span: float = 3.0):
        """Profile likelihood of one parameter (see :func:`identification.profile_likelihood`).

        Parameters
        ----------
        name : str
            An estimated parameter.
        points : int
            Grid points.
        span : float
            Half-width of the grid in Fisher stds.

        Returns
        -------
        ProfileResult
            Also appended to ``profiles`` (and written to FIT.json).
        """
        from .profile import profile_likelihood

        prof = profile_likelihood(self, name, points=points, span=span)
        self.profiles.append(prof)
        return prof

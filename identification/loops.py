"""Fitting the major hysteresis curves to quasi-static temperature–strain loops.

The standard material test of a wire: isobaric loops, the wire heated and cooled
slowly under a constant stress while temperature and strain (or position) are
recorded, one row per point in test order, no time column. Such a file carries the
major curves directly: on heating the wire follows ξ_H(T) = 1 − h+(T), on cooling
ξ_C(T) = 1 − h−(T) (:mod:`sma_casadi.hysteresis`). Each file's strain or position
amplitude and zero are nuisance parameters; with files at several stresses, the
Clausius–Clapeyron coefficient dT/dσ (canonical name ``clausius_clapeyron``, K/Pa)
shifts both curves, μ±(σ) = μ± + (dT/dσ)·σ.

File format (CSV, ``#`` comment lines allowed before the header):

================= =======================================================
column            meaning
================= =======================================================
``temperature_C`` wire temperature [°C], required
``strain``        strain [-] (martensite is the long phase), or
``position_mm``   contraction [mm] (austenite is the short phase)
``stress_MPa``    applied stress [MPa], optional, constant within a file
================= =======================================================

The direction of each point (heating or cooling) is that of the run it belongs to:
a run ends at a turning point, an extreme after which the temperature moves back by
more than 1 % of the file's temperature span. Sensor jitter smaller than that (a
point a few hundredths of a degree warmer than the one before, on cooling) does not
flip a point onto the other curve. A loaded wire's stress column is noisy (a few MPa
around the nominal stress): a file is isobaric when the medians of its quarters, in
test order, stay within 2 % (at least 1 MPa) of the file's median, whatever the
scatter of single rows.
"""

from __future__ import annotations

import csv
import io
import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from identification.diagnostics import block_sandwich_covariance, residual_diagnostics
from identification.report import structured_warnings
from sma_casadi.data import DataError
from sma_casadi.errors import did_you_mean
from sma_casadi.hysteresis import major_curves, stress_shift
from sma_casadi.parameters import Parameters

__all__ = ["QuasiStaticLoop", "read_loop", "is_loop_file", "LoopFitResult", "fit_loops",
           "LOOP_PARAMETERS"]

#: What a loop fit can estimate.
LOOP_PARAMETERS = ("mu_plus", "sigma_plus", "mu_minus", "sigma_minus", "clausius_clapeyron")
_SIGNALS = ("strain", "position_mm")
#: Every column a loop file may have.
_LOOP_COLUMNS = ("temperature_C", *_SIGNALS, "stress_MPa")
#: A loop temperature above this [°C] is warned about as likely kelvin (NiTi alloys,
#: the high-temperature ones included, transform well below it).
KELVIN_SUSPECT_C = 250.0
#: Relative drift of stress_MPa (median of each quarter of the file against the file's
#: median) still taken as isobaric; single rows may scatter more (load noise).
_ISOBARIC_TOLERANCE = 0.02
#: A reversal of the temperature by less than this fraction of the file's span is jitter.
_TURN_FRACTION = 0.01
#: What a structured-residual warning of a loop fit points to.
_STRUCTURED_REMEDY = ("read std_robust / ci95_robust (block sandwich over each file's "
                      "points in test order)")


@dataclass
class QuasiStaticLoop:
    """One isobaric heating/cooling loop.

    Attributes
    ----------
    path : Path
        Where it was read from.
    temperature : ndarray
        Temperature of each point [°C], in test order.
    signal : ndarray
        Strain [-] or position [mm] of each point.
    signal_name : str
        ``"strain"`` or ``"position_mm"``.
    stress_mpa : float or None
        The file's stress [MPa] (median of the column), None without the column.
    heating : ndarray of bool
        Whether each point was reached by heating.
    ignored_columns : tuple of str
        Header columns that are not loop columns (a misspelling, an extra channel).
    """

    path: Path
    temperature: np.ndarray
    signal: np.ndarray
    signal_name: str
    stress_mpa: float | None = None
    heating: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    ignored_columns: tuple = ()

    @property
    def name(self) -> str:
        """The file's stem."""
        return self.path.stem


def _cells(path: Path):
    """Header and data rows with their 1-based line numbers (comment lines skipped)."""
    try:
        text = path.read_text(encoding="utf-8-sig")   # a BOM (Excel's "CSV UTF-8") dropped
    except UnicodeDecodeError:
        raise DataError(path, "not a text file") from None
    rows = []
    for number, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or (row[0].lstrip().startswith("#")):
            continue
        rows.append((number, [c.strip() for c in row]))
    if not rows:
        raise DataError(path, "no header row")
    return rows[0][1], rows[1:]


def is_loop_file(path: str | Path) -> bool:
    """Whether a CSV file is a quasi-static loop (temperature and strain or position, no
    ``time_s``).

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    bool
    """
    try:
        header, _ = _cells(Path(path))
    except (DataError, OSError):
        return False
    # every time log has time_s and an input: without both, a file with temperatures is
    # meant as a loop (and a missing or misspelled strain column is told as such, not as
    # time_s); a file with voltage_V or duty is a time log, whatever else it lacks
    return ("time_s" not in header and "temperature_C" in header
            and not any(name in header for name in ("voltage_V", "duty")))


def _number(text: str, path: Path, row: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataError(path, f"{text!r} is not a number", row, column) from None
    if not math.isfinite(value):
        raise DataError(path, f"{text!r} is not a finite number", row, column)
    return value


def _directions(temperature: np.ndarray, deadband: float) -> np.ndarray:
    """Heating (True) or cooling per point: the direction of the run the point is on.

    A run ends at a turning point, the running extreme after which the temperature
    moves back by more than ``deadband``; the extreme belongs to the run that reached
    it. Points before the first move larger than ``deadband`` take the first run's
    direction, and a reversal smaller than ``deadband`` (jitter) does not start a run.
    """
    n = len(temperature)
    heating = np.ones(n, dtype=bool)
    low = high = 0
    k = 1
    while k < n and temperature[high] - temperature[low] <= deadband:
        low = k if temperature[k] < temperature[low] else low
        high = k if temperature[k] > temperature[high] else high
        k += 1
    if temperature[high] - temperature[low] <= deadband:
        return heating          # never moves by more than the deadband: one run
    rising = high > low
    start, extreme = 0, max(high, low)
    for k in range(extreme + 1, n):
        beyond = temperature[k] > temperature[extreme] if rising else \
            temperature[k] < temperature[extreme]
        if beyond:
            extreme = k
        elif abs(temperature[k] - temperature[extreme]) > deadband:
            heating[start:extreme + 1] = rising
            start, extreme, rising = extreme + 1, k, not rising
    heating[start:] = rising
    return heating


def _isobaric_drift(stress: np.ndarray) -> float:
    """Largest distance [MPa] of a quarter's median (test order) from the file's median."""
    median = float(np.median(stress))
    return max(abs(float(np.median(part)) - median) for part in np.array_split(stress, 4))


def read_loop(path: str | Path) -> QuasiStaticLoop:
    """Read a quasi-static loop file.

    Parameters
    ----------
    path : str or Path
        CSV with ``temperature_C`` and ``strain`` or ``position_mm``, optionally
        ``stress_MPa``; one row per point in test order.

    Returns
    -------
    QuasiStaticLoop

    Raises
    ------
    DataError
        One line naming the file, row and column: missing column, empty or
        non-numeric cell, fewer than 8 points, no heating or no cooling part, a
        stress that drifts (a quarter of the rows off the file's median).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "no such file")
    header, rows = _cells(path)
    if "temperature_C" not in header:
        raise DataError(path, "required column temperature_C missing (a quasi-static loop "
                        "has temperature_C and strain or position_mm)", 1)
    present = [name for name in _SIGNALS if name in header]
    if not present:
        others = [c for c in header if c not in _LOOP_COLUMNS]
        hint = "".join(did_you_mean(c, _SIGNALS) for c in others)
        raise DataError(path, "required column strain or position_mm missing"
                        f"{hint} (header has: {', '.join(header)})", 1)
    if len(present) > 1:
        raise DataError(path, "both strain and position_mm: give one", 1)
    signal_name = present[0]
    columns = {"temperature_C": [], signal_name: []}
    has_stress = "stress_MPa" in header
    if has_stress:
        columns["stress_MPa"] = []
    index = {name: header.index(name) for name in columns}
    for number, row in rows:
        if len(row) != len(header):
            raise DataError(path, f"{len(row)} cells, the header has {len(header)}", number)
        for name, k in index.items():
            if row[k] == "":
                raise DataError(path, "empty cell (a loop has no missing points)", number, name)
            columns[name].append(_number(row[k], path, number, name))
    temperature = np.array(columns["temperature_C"])
    if len(temperature) < 8:
        raise DataError(path, f"{len(temperature)} points; a loop needs at least 8")
    span = float(np.max(temperature) - np.min(temperature))
    heating = _directions(temperature, _TURN_FRACTION * span)
    if heating.all() or not heating.any():
        raise DataError(path, "the temperature only rises or only falls: a loop needs a "
                        "heating and a cooling part", column="temperature_C")
    stress = None
    if has_stress:
        values = np.array(columns["stress_MPa"])
        stress = float(np.median(values))
        drift = _isobaric_drift(values)
        if drift > _ISOBARIC_TOLERANCE * max(abs(stress), 50.0):
            raise DataError(path, f"stress varies by {drift:.3g} MPa within the file (median "
                            "of a quarter of the rows against the file's median); one "
                            "isobaric loop per file", column="stress_MPa")
    return QuasiStaticLoop(path=path, temperature=temperature,
                           signal=np.array(columns[signal_name]), signal_name=signal_name,
                           stress_mpa=stress, heating=heating,
                           ignored_columns=tuple(c for c in header if c not in _LOOP_COLUMNS))


@dataclass
class LoopFitResult:
    """Major-curve parameters fitted to quasi-static loops.

    Attributes
    ----------
    status : str
        ``"converged"``, ``"max_iterations"`` or ``"failed"`` (as in FIT.json).
    parameters : dict
        ``{name: {"value", "std", "ci95", "std_robust", "ci95_robust", "at_bound"}}`` of
        the estimated names (the robust ones None where the information is singular).
    params : Parameters
        The base parameters with the estimates in (``clausius_clapeyron`` too).
    loops : list of QuasiStaticLoop
        The data.
    nuisance : dict
        Per file: ``amplitude``, ``zero``, ``stress_MPa``, ``rmse``.
    cost : float
        ½ Σ r² at the optimum, r in the signal's units.
    iterations : int
        Ipopt iterations.
    wall_time_s : float
        Wall time of the fit.
    correlation : ndarray
        Correlation matrix of the estimates.
    names : list of str
        Estimated names, in order.
    warnings : list of str
        One line per estimate the loops do not constrain (:func:`loop_warnings`), then
        one per file whose residuals are structured.
    """

    status: str
    parameters: dict
    params: Parameters
    loops: list
    nuisance: dict
    cost: float
    iterations: int
    wall_time_s: float
    correlation: np.ndarray
    names: list
    warnings: list = field(default_factory=list)

    def predicted(self, loop: QuasiStaticLoop, temperature=None, heating=None) -> np.ndarray:
        """The fitted signal of one loop at its points (or at given temperatures).

        Parameters
        ----------
        loop : QuasiStaticLoop
            One of the fitted loops.
        temperature : array_like, optional
            Temperatures [°C]; default the loop's own points.
        heating : array_like of bool, optional
            Branch of each temperature; default the loop's own.

        Returns
        -------
        ndarray
        """
        temperature = loop.temperature if temperature is None else np.asarray(temperature)
        heating = loop.heating if heating is None else np.asarray(heating, dtype=bool)
        values = {name: getattr(self.params, name) for name in LOOP_PARAMETERS[:4]}
        cc = self.params.clausius_clapeyron
        extra = self.nuisance[loop.name]
        return _signal(temperature, heating, values, cc, loop.stress_mpa, extra["amplitude"],
                       extra["zero"], loop.signal_name, np)

    def to_json(self) -> dict:
        """The FIT.json contract (plus ``loops``: per-file nuisance values and RMSE).

        Returns
        -------
        dict
        """
        residual = np.concatenate([self.predicted(loop) - loop.signal for loop in self.loops])
        rmse = float(np.sqrt(np.mean(residual**2)))
        channel = self.loops[0].signal_name
        fixed = {k: v for k, v in self.params.to_dict().items() if k not in self.parameters}
        return {"status": self.status, "cost": self.cost, "iterations": self.iterations,
                "wall_time_s": self.wall_time_s, "parameters": self.parameters,
                "fixed": fixed,
                "correlation": {"names": list(self.names),
                                "matrix": np.round(self.correlation, 12).tolist()},
                "channels": {channel: {"rmse": rmse, "sigma": rmse}},
                "kind": "quasi_static_loops", "loops": self.nuisance,
                "warnings": list(self.warnings)}

    def summary(self) -> str:
        """A short text table of the estimates and each file's RMSE.

        Returns
        -------
        str
        """
        lines = [f"loop fit {self.status} after {self.iterations} iterations "
                 f"({self.wall_time_s:.2f} s), {len(self.loops)} file(s)",
                 f"{'parameter':<22}{'value':>14}{'± std':>12}{'robust std':>12}"]
        for name, entry in self.parameters.items():
            robust = entry.get("std_robust")
            robust = "n/a" if robust is None else f"{robust:.3g}"
            lines.append(f"{name:<22}{entry['value']:>14.6g}{entry['std']:>12.3g}{robust:>12}")
        for name, extra in self.nuisance.items():
            stress = "" if extra["stress_MPa"] is None else f", {extra['stress_MPa']:.4g} MPa"
            lines.append(f"loop {name}{stress}: amplitude {extra['amplitude']:.4g}, "
                         f"rmse {extra['rmse']:.3g}")
        lines.extend(f"warning: {w}" for w in self.warnings)
        return "\n".join(lines)

    def plot(self, path=None):
        """Each loop's points with the fitted heating and cooling curves.

        Parameters
        ----------
        path : str or Path, optional
            Save the figure there (PNG); otherwise return it unsaved.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 4.4), layout="constrained")
        ax = fig.add_subplot()
        colors = [f"C{k}" for k in range(10)]
        for k, loop in enumerate(self.loops):
            color = colors[k % 10]
            stress = "" if loop.stress_mpa is None else f" ({loop.stress_mpa:.4g} MPa)"
            label = loop.name + stress
            ax.plot(loop.temperature, loop.signal, ".", color=color, ms=3, label=label)
            grid = np.linspace(loop.temperature.min(), loop.temperature.max(), 300)
            for heating, style in ((True, "-"), (False, "--")):
                ax.plot(grid, self.predicted(loop, grid, np.full(grid.shape, heating)), style,
                        color=color, lw=1.2)
        ax.plot([], [], "k-", label="fitted heating curve")
        ax.plot([], [], "k--", label="fitted cooling curve")
        unit = "strain [-]" if self.loops[0].signal_name == "strain" else "position [mm]"
        ax.set(xlabel="temperature [°C]", ylabel=unit, title="quasi-static loops")
        ax.legend(fontsize=8)
        if path is not None:
            fig.savefig(path, dpi=120)
        return fig


def _signal(temperature, heating, values, cc, stress_mpa, amplitude, zero, signal_name, lib):
    """Model of a loop's signal: amplitude·ξ + zero (strain) or amplitude·(1 − ξ) + zero."""
    shift = 0.0 if stress_mpa is None else stress_shift(stress_mpa * 1e6, cc)
    xi_heat, xi_cool = major_curves(temperature, values["mu_plus"] + shift, values["sigma_plus"],
                                    values["mu_minus"] + shift, values["sigma_minus"])
    if lib is np:
        xi_heat = np.asarray(xi_heat, dtype=float).ravel()
        xi_cool = np.asarray(xi_cool, dtype=float).ravel()
        xi = np.where(heating, xi_heat, xi_cool)
    else:
        weight = ca.DM(heating.astype(float))
        xi = weight * xi_heat + (1 - weight) * xi_cool
    return amplitude * (xi if signal_name == "strain" else 1 - xi) + zero


def _start(loops, base: Parameters) -> tuple[dict, list]:
    """Starting values from the data: each file normalised to [0, 1], 50 % crossings."""
    values = {name: getattr(base, name) for name in LOOP_PARAMETERS[:4]}
    nuisance = []
    crossings = {True: [], False: []}
    for loop in loops:
        low, high = float(loop.signal.min()), float(loop.signal.max())
        amplitude = (high - low) or 1.0
        nuisance.append((amplitude, low))
        xi = (loop.signal - low) / amplitude
        if loop.signal_name != "strain":
            xi = 1 - xi
        for branch in (True, False):
            mask = loop.heating == branch
            t, x = loop.temperature[mask], xi[mask]
            order = np.argsort(t)
            t, x = t[order], x[order]
            if len(t) > 2 and x.max() > 0.5 > x.min():
                crossings[branch].append(float(np.interp(0.5, x[::-1], t[::-1])))
    if crossings[True]:
        values["mu_plus"] = float(np.median(crossings[True]))
    if crossings[False]:
        values["mu_minus"] = float(np.median(crossings[False]))
    return values, nuisance


def fit_loops(loops, estimate, base: Parameters, max_iterations: int = 200,
              verbose: bool = False) -> LoopFitResult:
    """Fit major-curve parameters (and dT/dσ) to quasi-static loops.

    Least squares over all points by Ipopt with the Gauss–Newton Hessian; each file
    has its own amplitude and zero (nuisance). The standard deviations are the
    Fisher ones, σ² (JᵀJ)⁻¹ with σ² from the residuals, a lower bound when the
    residuals are not white; ``std_robust`` is the block-sandwich one
    (:func:`identification.diagnostics.block_sandwich_covariance`, each file's points
    in test order), and a file whose residuals are structured is warned about.

    Parameters
    ----------
    loops : list of QuasiStaticLoop
        Files read by :func:`read_loop`, all with the same signal (strain or position).
    estimate : sequence of str
        Names among :data:`LOOP_PARAMETERS`; ``clausius_clapeyron`` needs files at two
        or more stresses.
    base : Parameters
        Values of the names not estimated (its ``clausius_clapeyron`` shifts the
        curves of files with ``stress_MPa`` when that slope is not estimated), and
        the base of :attr:`LoopFitResult.params`.
    max_iterations : int
        Ipopt's iteration limit.
    verbose : bool
        Print Ipopt's iterations.

    Returns
    -------
    LoopFitResult

    Raises
    ------
    InputError
        Unknown or unsupported names, mixed signals, too few stresses for dT/dσ.
    """
    from sma_casadi.errors import InputError

    started = _time.perf_counter()
    estimate = list(dict.fromkeys(estimate))
    unknown = [n for n in estimate if n not in LOOP_PARAMETERS]
    if unknown:
        raise InputError(f"--estimate: {', '.join(unknown)} cannot be fitted to quasi-static "
                         f"loops (they give {', '.join(LOOP_PARAMETERS)})")
    if not estimate:
        raise InputError("--estimate: name at least one of " + ", ".join(LOOP_PARAMETERS))
    signals = {loop.signal_name for loop in loops}
    if len(signals) > 1:
        raise InputError("loop files mix strain and position_mm: give one kind")
    stresses = {loop.stress_mpa for loop in loops}
    if "clausius_clapeyron" in estimate and (None in stresses or len(stresses) < 2):
        raise InputError("--estimate clausius_clapeyron needs loop files with stress_MPa at "
                         "two or more stresses")
    start, nuisance_start = _start(loops, base)
    names = estimate
    theta = ca.SX.sym("theta", len(names))
    nuis = ca.SX.sym("nuisance", 2 * len(loops))
    values = {n: (theta[names.index(n)] if n in names else start[n])
              for n in LOOP_PARAMETERS[:4]}
    cc = theta[names.index("clausius_clapeyron")] if "clausius_clapeyron" in names else 0.0
    # Scale: temperatures in °C, dT/dσ in K/MPa inside the solver.
    scale = np.array([1e-6 if n == "clausius_clapeyron" else 1.0 for n in names])
    cc_si = cc * 1e-6 if isinstance(cc, ca.SX) else base.clausius_clapeyron
    residuals = []   # each file's residual in units of its amplitude
    for k, loop in enumerate(loops):
        model = _signal(loop.temperature, loop.heating, values, cc_si, loop.stress_mpa,
                        nuis[2 * k], nuis[2 * k + 1], loop.signal_name, ca)
        residuals.append((model - loop.signal) / nuisance_start[k][0])
    r = ca.vertcat(*residuals)
    w = ca.vertcat(theta, nuis)
    x0 = [start.get(n, 0.0) if n != "clausius_clapeyron" else 0.0 for n in names]
    x0 += [v for pair in nuisance_start for v in pair]
    # σ± stay positive, dT/dσ non-negative (Parameters.validate's rule)
    lbx = [(0.05 if n.startswith("sigma") else 0.0 if n == "clausius_clapeyron" else -np.inf)
           for n in names] + [-np.inf] * nuis.numel()
    jac = ca.jacobian(r, w)
    sigma_obj = ca.SX.sym("obj_factor")
    lam = ca.SX.sym("lam_g", 0)
    hess = ca.Function("nlp_hess_l", [w, ca.SX.sym("p", 0), sigma_obj, lam],
                       [ca.triu(sigma_obj * ca.mtimes(jac.T, jac))])
    solver = ca.nlpsol("loops", "ipopt", {"x": w, "f": 0.5 * ca.sumsqr(r)},
                       {"hess_lag": hess, "print_time": False,
                        "ipopt": {"print_level": 5 if verbose else 0, "sb": "yes",
                                  "max_iter": max_iterations, "tol": 1e-10}})
    sol = solver(x0=x0, lbx=lbx)
    stats = solver.stats()
    status = ("converged" if stats["success"] else
              "max_iterations" if stats["return_status"] == "Maximum_Iterations_Exceeded"
              else "failed")
    w_opt = np.asarray(sol["x"]).ravel()
    r_opt = np.asarray(ca.Function("r", [w], [r])(w_opt)).ravel()
    j_opt = np.asarray(ca.Function("j", [w], [jac])(w_opt))
    dof = max(len(r_opt) - len(w_opt), 1)
    variance = float(r_opt @ r_opt) / dof
    try:
        covariance = variance * np.linalg.inv(j_opt.T @ j_opt)
    except np.linalg.LinAlgError:
        covariance = np.full((len(w_opt), len(w_opt)), np.nan)
    std = np.sqrt(np.clip(np.diag(covariance), 0, None))
    rows = np.cumsum([0] + [len(loop.temperature) for loop in loops])
    parts = [slice(int(a), int(b)) for a, b in zip(rows[:-1], rows[1:], strict=True)]
    # each file's residuals in test order: structured ones make the Fisher std over-confident
    robust = block_sandwich_covariance([j_opt[part] for part in parts],
                                       [r_opt[part] for part in parts])
    std_robust = np.sqrt(np.clip(np.diag(robust), 0, None))
    diagnostics = residual_diagnostics({(loop.name, loop.signal_name): r_opt[part]
                                        for loop, part in zip(loops, parts, strict=True)})
    estimates, changes = {}, {}
    for k, name in enumerate(names):
        value, s = float(w_opt[k]) * scale[k], float(std[k]) * scale[k]
        sr = float(std_robust[k]) * scale[k]
        sr = sr if math.isfinite(sr) else None
        estimates[name] = {"value": value, "std": s, "ci95": [value - 1.96 * s, value + 1.96 * s],
                           "std_robust": sr,
                           "ci95_robust": None if sr is None else [value - 1.96 * sr,
                                                                   value + 1.96 * sr],
                           "at_bound": bool(w_opt[k] <= lbx[k] + 1e-9)}
        changes[name] = value
    for name in LOOP_PARAMETERS[:4]:
        changes.setdefault(name, start[name])
    params = base.replace(**changes)
    block = covariance[: len(names), : len(names)]
    d = np.sqrt(np.clip(np.diag(block), 1e-300, None))
    correlation = block / np.outer(d, d)
    nuisance = {}
    result = LoopFitResult(status=status, parameters=estimates, params=params, loops=list(loops),
                           nuisance={}, cost=0.0, iterations=int(stats["iter_count"]),
                           wall_time_s=0.0, correlation=correlation, names=names)
    for k, loop in enumerate(loops):
        nuisance[loop.name] = {"amplitude": float(w_opt[len(names) + 2 * k]),
                               "zero": float(w_opt[len(names) + 2 * k + 1]),
                               "stress_MPa": loop.stress_mpa}
    result.nuisance = nuisance
    cost = 0.0
    for loop in loops:
        error = result.predicted(loop) - loop.signal
        nuisance[loop.name]["rmse"] = float(np.sqrt(np.mean(error**2)))
        cost += 0.5 * float(error @ error)
    result.cost = cost
    result.warnings = (loop_warnings(estimates, loops, params.clausius_clapeyron)
                       + structured_warnings(diagnostics, limit=len(diagnostics),
                                             remedy=_STRUCTURED_REMEDY))
    result.wall_time_s = _time.perf_counter() - started
    return result


def loop_warnings(estimates: dict, loops, clausius_clapeyron: float = 0.0) -> list[str]:
    """Estimates of a loop fit that the loops do not constrain.

    A transformation temperature μ± outside the loops' temperature range (at every
    loop's stress, μ± + dT/dσ·σ), or a temperature parameter (μ±, σ±) whose std
    exceeds the range itself, means the
    signal barely transforms over the points (a loop that never reaches the
    band, or the wrong column): the number is the optimiser's, not the wire's.

    Parameters
    ----------
    estimates : dict
        ``{name: {"value", "std", ...}}`` as :attr:`LoopFitResult.parameters`.
    loops : sequence of QuasiStaticLoop
        The data.
    clausius_clapeyron : float
        dT/dσ [K/Pa] that shifts μ± at each loop's ``stress_mpa``.

    Returns
    -------
    list of str

    Examples
    --------
    >>> class Loop:
    ...     temperature, stress_mpa = np.array([20.0, 60.0]), None
    >>> (warning,) = loop_warnings({"mu_plus": {"value": 150.0, "std": 1.0}}, [Loop()])
    >>> warning.split(":")[0]
    "mu_plus = 150 °C lies outside the loops' temperatures 20–60 °C"
    """
    low = min(float(np.min(loop.temperature)) for loop in loops)
    high = max(float(np.max(loop.temperature)) for loop in loops)
    span = high - low
    out = []
    for loop in loops:
        ignored = getattr(loop, "ignored_columns", ())
        if ignored:
            names = ", ".join(f"{c}{did_you_mean(c, _LOOP_COLUMNS)}" for c in ignored)
            out.append(f"{loop.path}: ignored column(s) {names}; known: "
                       f"{', '.join(_LOOP_COLUMNS)}")
    if high > KELVIN_SUSPECT_C:
        out.append(f"the loops' temperatures reach {high:.4g} °C: in kelvin? "
                   "(temperature_C is in °C; subtract 273.15)")
    for name, entry in estimates.items():
        if name not in LOOP_PARAMETERS[:4]:
            continue
        value, std = entry["value"], entry["std"]
        shifted = [value + stress_shift((loop.stress_mpa or 0.0) * 1e6, clausius_clapeyron)
                   for loop in loops]
        if name.startswith("mu_") and not any(low <= mu <= high for mu in shifted):
            out.append(f"{name} = {value:.4g} °C lies outside the loops' temperatures "
                       f"{low:.4g}–{high:.4g} °C: the loops do not constrain it "
                       "(do they transform?)")
        elif not (math.isfinite(std) and std <= span):
            out.append(f"{name}: std {std:.3g} °C exceeds the loops' temperature span "
                       f"{span:.4g} °C: the loops do not constrain it")
    return out

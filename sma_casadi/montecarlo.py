"""Monte-Carlo robustness: plants drawn around the model, statistics of the bench rows.

``sma-casadi bench --monte-carlo N --spread h0=10%,mu_plus=2,sigma_plus=20% --seed S``
draws N wires by Latin hypercube sampling, each parameter uniform in its interval
(``X%`` a relative half-width, ``X`` an absolute one), runs every controller on every
wire, and reports per controller and frequency the 5/50/95 % percentiles of RMSE and
peak temperature and the fraction of wires overheated (peak above tmax).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .parameters import Parameters

__all__ = ["Spread", "parse_spread", "latin_hypercube", "draw_plants", "summarize_rows",
           "markdown_table", "plot_summary", "PERCENTILES"]

PERCENTILES = (5, 50, 95)


@dataclass(frozen=True)
class Spread:
    """The interval one parameter is drawn from.

    Attributes
    ----------
    name : str
        Canonical parameter name.
    half_width : float
        Half-width of the interval (relative if ``relative``).
    relative : bool
        ``X%``: the interval is value·(1 ± X/100); else value ± X.
    """

    name: str
    half_width: float
    relative: bool

    def interval(self, value: float) -> tuple[float, float]:
        """The (low, high) interval around a nominal value.

        Parameters
        ----------
        value : float
            Nominal value.

        Returns
        -------
        (float, float)
        """
        width = abs(value) * self.half_width / 100 if self.relative else self.half_width
        return value - width, value + width


def parse_spread(text: str, option: str = "--spread") -> list[Spread]:
    """Parse ``NAME=X%|NAME=X,...``.

    Parameters
    ----------
    text : str
        Comma-separated entries.
    option : str
        Option name for messages.

    Returns
    -------
    list of Spread

    Raises
    ------
    InputError
        One line naming the bad entry: unknown name, not a number, negative or
        non-finite, a name given twice, empty.

    Examples
    --------
    >>> [(s.name, s.half_width, s.relative) for s in parse_spread("h0=10%,mu_plus=2")]
    [('h0', 10.0, True), ('mu_plus', 2.0, False)]
    """
    entries = [e.strip() for e in (text or "").split(",") if e.strip()]
    if not entries:
        raise InputError(f"{option}: expected NAME=X% or NAME=X, e.g. h0=10%,mu_plus=2")
    names = Parameters.names()
    out, seen = [], set()
    for entry in entries:
        name, sep, value = entry.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise InputError(f"{option}: {entry!r} is not NAME=X% or NAME=X")
        if name not in names:
            raise InputError(f"{option}: unknown parameter {name!r} (canonical names: "
                             f"{', '.join(names)})")
        if name in seen:
            raise InputError(f"{option}: {name} given twice")
        seen.add(name)
        relative = value.endswith("%")
        number = value[:-1] if relative else value
        try:
            width = float(number)
        except ValueError:
            raise InputError(f"{option}: {entry!r}: {number!r} is not a number") from None
        if not math.isfinite(width) or width < 0:
            raise InputError(f"{option}: {entry!r}: the half-width must be finite and ≥ 0")
        if relative and width >= 100:
            raise InputError(f"{option}: {entry!r}: a relative half-width must be below 100 %")
        out.append(Spread(name=name, half_width=width, relative=relative))
    return out


def latin_hypercube(n: int, dimensions: int, seed: int) -> np.ndarray:
    """A Latin hypercube sample in [0, 1)^d: each axis has one point in each of n strata.

    Parameters
    ----------
    n : int
        Points.
    dimensions : int
        Axes.
    seed : int
        Seed of numpy's default generator (same seed, same sample).

    Returns
    -------
    ndarray
        (n, dimensions).

    Examples
    --------
    >>> u = latin_hypercube(4, 2, 0)
    >>> sorted((u[:, 0] * 4).astype(int).tolist())
    [0, 1, 2, 3]
    """
    rng = np.random.default_rng(seed)
    u = (rng.random((n, dimensions)) + np.arange(n)[:, None]) / n
    for d in range(dimensions):
        u[:, d] = u[rng.permutation(n), d]
    return u


def _check_corners(params: Parameters, spreads, most: int = 10) -> None:
    """Refuse a spread whose box holds invalid wires, whatever the seed: every corner of
    the box is validated (up to ``most`` spread parameters; 2^most corners)."""
    import itertools

    intervals = [spread.interval(getattr(params, spread.name)) for spread in spreads]
    if not spreads or len(spreads) > most:
        return
    for corner in itertools.product(*intervals):
        changes = {spread.name: value for spread, value in zip(spreads, corner, strict=True)}
        try:
            params.replace(**changes).validate()
        except InputError as err:
            where = ", ".join(f"{name} = {value:g}" for name, value in changes.items())
            raise InputError(f"--spread holds invalid wires, e.g. at {where} ({err})") from None


def draw_plants(params: Parameters, spreads, n: int, seed: int = 0) -> list[Parameters]:
    """N wires around ``params``, each spread parameter uniform in its interval (LHS).

    Parameters
    ----------
    params : Parameters
        The nominal wire.
    spreads : list of Spread
        From :func:`parse_spread`.
    n : int
        Number of wires (≥ 1).
    seed : int
        Sampling seed.

    Returns
    -------
    list of Parameters
        Each validated (:meth:`Parameters.validate`). Every corner of the spread's
        box is validated first, so a spread that can draw an invalid wire (e.g. μ−
        above μ+) is refused whatever the seed.

    Raises
    ------
    InputError
        If ``n`` < 1, or the spread's box holds a wire that is not a valid parameter set.
    """
    if n < 1:
        raise InputError(f"--monte-carlo: expected at least 1 plant, got {n}")
    _check_corners(params, spreads)
    u = latin_hypercube(n, len(spreads), seed)
    plants = []
    for k in range(n):
        changes = {}
        for d, spread in enumerate(spreads):
            low, high = spread.interval(getattr(params, spread.name))
            changes[spread.name] = low + (high - low) * float(u[k, d])
        try:
            plants.append(params.replace(**changes).validate())
        except InputError as err:
            raise InputError(f"--spread draws an invalid wire ({err})") from None
    return plants


def summarize_rows(rows, tmax: float) -> list[dict]:
    """Percentiles per controller and frequency over Monte-Carlo bench rows.

    Parameters
    ----------
    rows : list of dict
        BENCH.json rows, each with ``controller``, ``freq_hz``, ``rmse_mm``,
        ``max_temperature_C`` (one per plant).
    tmax : float
        Temperature limit [°C] for the overheated fraction.

    Returns
    -------
    list of dict
        ``{"controller", "freq_hz", "plants", "rmse_mm": {"p5","p50","p95"},
        "max_temperature_C": {...}, "overheated_fraction"}`` in first-seen order.
    """
    groups: dict = {}
    for row in rows:
        groups.setdefault((row["controller"], float(row["freq_hz"])), []).append(row)
    out = []
    for (controller, freq), group in groups.items():
        rmse = np.array([r["rmse_mm"] for r in group], dtype=float)
        peak = np.array([r["max_temperature_C"] for r in group], dtype=float)
        out.append({"controller": controller, "freq_hz": freq, "plants": len(group),
                    "rmse_mm": {f"p{q}": float(np.percentile(rmse, q)) for q in PERCENTILES},
                    "max_temperature_C": {f"p{q}": float(np.percentile(peak, q))
                                          for q in PERCENTILES},
                    "overheated_fraction": float(np.mean(peak > tmax))})
    return out


def markdown_table(summary: list[dict]) -> str:
    """The summary as a Markdown table.

    Parameters
    ----------
    summary : list of dict
        From :func:`summarize_rows`.

    Returns
    -------
    str
    """
    lines = ["| controller | f [Hz] | plants | RMSE p5 / p50 / p95 [mm] | "
             "peak T p5 / p50 / p95 [°C] | overheated |", "|---|---|---|---|---|---|"]
    for s in summary:
        r, t = s["rmse_mm"], s["max_temperature_C"]
        lines.append(f"| {s['controller']} | {s['freq_hz']:g} | {s['plants']} | "
                     f"{r['p5']:.3f} / {r['p50']:.3f} / {r['p95']:.3f} | "
                     f"{t['p5']:.1f} / {t['p50']:.1f} / {t['p95']:.1f} | "
                     f"{100 * s['overheated_fraction']:.0f} % |")
    return "\n".join(lines)


def plot_summary(rows, tmax: float, path=None):
    """Box plots of RMSE and peak temperature against frequency, one colour per controller.

    Parameters
    ----------
    rows : list of dict
        Monte-Carlo BENCH.json rows.
    tmax : float
        Temperature limit [°C], drawn as a line.
    path : str or Path, optional
        Save the figure there (PNG).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    freqs = sorted({float(r["freq_hz"]) for r in rows})
    fig = Figure(figsize=(max(6.4, 1.2 * len(freqs) * len(controllers)), 6.0),
                 layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / len(controllers)
    for c, name in enumerate(controllers):
        color = f"C{c}"
        for key, ax in zip(("rmse_mm", "max_temperature_C"), axes, strict=True):
            data = [[r[key] for r in rows if r["controller"] == name
                     and float(r["freq_hz"]) == f] for f in freqs]
            positions = np.arange(len(freqs)) + (c - (len(controllers) - 1) / 2) * width
            ax.boxplot(data, positions=positions, widths=width * 0.9, patch_artist=True,
                       boxprops={"facecolor": color, "alpha": 0.5, "edgecolor": color},
                       medianprops={"color": "k"}, whiskerprops={"color": color},
                       capprops={"color": color}, flierprops={"markeredgecolor": color},
                       whis=(5, 95), manage_ticks=False)
        axes[0].plot([], [], "s", color=color, alpha=0.5, label=name)
    axes[1].axhline(tmax, color="r", ls=":", label=f"tmax {tmax:g} °C")
    axes[0].set(ylabel="RMSE [mm]", yscale="log", title="Monte-Carlo plants: 5–95 % whiskers")
    axes[1].set(ylabel="peak temperature [°C]", xlabel="reference frequency [Hz]")
    axes[1].set_xticks(np.arange(len(freqs)), [f"{f:g}" for f in freqs])
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig

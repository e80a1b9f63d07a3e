"""Figures of the autotuner: tracking and temperature before and after tuning."""

from __future__ import annotations

__all__ = ["plot_tuning"]


def plot_tuning(result, path=None):
    """Before/after tracking and temperature, one column per scenario.

    Parameters
    ----------
    result : TuningResult
        Gives the exact runs before and after, the scenario labels and tmax.
    path : str or Path, optional
        Save as PNG there (the figure is then made off-screen, outside pyplot).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from sma_casadi.graphics import REFERENCE_STYLE, finish_figure, limit_line, new_figure

    n = len(result.runs)
    fig, axes = new_figure(2, n, for_file=path is not None, figsize=(4.2 * n + 1, 5.6),
                           squeeze=False, sharex="col")
    for j, (before, after, label) in enumerate(zip(result.initial_runs, result.runs,
                                                   result.scenarios, strict=True)):
        ax = axes[0, j]
        ax.plot(after.time, after.reference, label="reference", **REFERENCE_STYLE)
        ax.plot(before.time, before.position, label=f"start ({result.start})")
        ax.plot(after.time, after.position, label="tuned")
        ax.set(title=label, ylabel="position [mm]" if j == 0 else None)
        ax = axes[1, j]
        ax.plot(before.time, before.temperature, label=f"start ({result.start})")
        ax.plot(after.time, after.temperature, label="tuned")
        limit_line(ax, result.tmax)
        ax.set(xlabel="time [s]", ylabel="temperature [°C]" if j == 0 else None)
        for a in axes[:, j]:
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    return finish_figure(fig, path, f"{result.controller} tuning: exact objective "
                         f"{result.initial_objective:.4g} → {result.objective:.4g}")

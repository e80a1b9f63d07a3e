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
        Save as PNG there.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from sma_casadi.graphics import _pyplot, save_figure

    plt = _pyplot()
    n = len(result.runs)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n + 1, 5.6), squeeze=False, sharex="col")
    for j, (before, after, label) in enumerate(zip(result.initial_runs, result.runs,
                                                   result.scenarios, strict=True)):
        ax = axes[0, j]
        ax.plot(after.time, after.reference, "k:", label="reference")
        ax.plot(before.time, before.position, label=f"start ({result.start})")
        ax.plot(after.time, after.position, label="tuned")
        ax.set(title=label, ylabel="position [mm]" if j == 0 else None)
        ax = axes[1, j]
        ax.plot(before.time, before.temperature, label=f"start ({result.start})")
        ax.plot(after.time, after.temperature, label="tuned")
        ax.axhline(result.tmax, color="k", linestyle=":", label="tmax")
        ax.set(xlabel="time [s]", ylabel="temperature [°C]" if j == 0 else None)
        for a in axes[:, j]:
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{result.controller} tuning: exact objective {result.initial_objective:.4g}"
                 f" → {result.objective:.4g}")
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig

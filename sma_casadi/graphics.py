"""Figures: stacked signal panels saved as PNG (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_signals", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> Path:
    """Save a figure as PNG through a temporary file (never half-written).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        Destination; missing directories are created.

    Returns
    -------
    Path
    """
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .data import new_file_mode

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        os.chmod(tmp, new_file_mode(path))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def plot_signals(time, panels, path=None, title=None, figsize=None):
    """Plot stacked panels sharing the time axis.

    Parameters
    ----------
    time : array_like
    panels : list of (ylabel, {label: values}, drawstyle or None)
        One panel per entry; a value may also be ``(time, values)`` to use its own axis.
    path : str or Path, optional
        Save as PNG there.
    title : str, optional
    figsize : (float, float), optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, sharex=True,
                             figsize=figsize or (8, 1.9 * len(panels) + 0.6), squeeze=False)
    for ax, (ylabel, series, style) in zip(axes[:, 0], panels, strict=True):
        for label, values in series.items():
            t, y = values if isinstance(values, tuple) else (time, values)
            if style == "steps":
                ax.step(t, y, where="post", label=label)
            else:
                ax.plot(t, y, label=label, linestyle=style or "-")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig

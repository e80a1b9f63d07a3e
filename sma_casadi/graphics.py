"""Figures: stacked signal panels saved as PNG, without touching the user's backend.

A figure made to be saved (``path=...``) is a bare :class:`matplotlib.figure.Figure`
on an Agg canvas: pyplot is not imported and the backend the user chose is left
alone. A figure returned to be looked at goes through pyplot with whatever
backend is selected (matplotlib itself falls back to Agg without a display).

One style per signal across every panel: :func:`series_styles` gives each
controller one colour, and the reference (:data:`REFERENCE_STYLE`) is black,
dashed and drawn on top of the lines it is tracked by.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_signals", "save_figure", "finish_figure", "new_figure", "pyplot", "series_styles",
           "limit_line", "figure_format",
           "REFERENCE_STYLE", "REFERENCE_LABEL", "LIMIT_STYLE", "FIGURE_FORMATS"]

#: Suffixes a figure may be saved as (matplotlib's writers that need neither LaTeX
#: nor an optional Pillow codec); the suffix picks the format.
FIGURE_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff")

#: The label that gets :data:`REFERENCE_STYLE` in :func:`series_styles`.
REFERENCE_LABEL = "reference"
#: Black dashed, above the tracking lines (paper Fig. 5).
REFERENCE_STYLE = {"color": "k", "linestyle": "--", "linewidth": 1.0, "zorder": 5}
#: A limit (tmax): red dotted, with a legend entry.
LIMIT_STYLE = {"color": "r", "linestyle": ":", "linewidth": 1.0}


def pyplot():
    """pyplot as the user configured it (no backend switch).

    The one import of :mod:`matplotlib.pyplot` for figures meant for the user's
    backend; figures only saved to a file use :func:`new_figure` with
    ``for_file=True`` instead.

    Returns
    -------
    module
        :mod:`matplotlib.pyplot`.
    """
    import matplotlib.pyplot as plt

    return plt


def new_figure(nrows: int = 1, ncols: int = 1, for_file: bool = False, **subplots):
    """A figure and its axes, drawn off-screen when it is only saved.

    Parameters
    ----------
    nrows, ncols : int
        Grid of axes.
    for_file : bool
        True: a :class:`matplotlib.figure.Figure` on an Agg canvas, outside pyplot
        (nothing to close, the user's backend and figures untouched). False: a pyplot
        figure, shown by the user's backend.
    **subplots
        ``figsize`` and the keywords of :meth:`matplotlib.figure.Figure.subplots`
        (``sharex``, ``squeeze``, …).

    Returns
    -------
    (matplotlib.figure.Figure, axes)
    """
    figsize = subplots.pop("figsize", None)
    if for_file:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize)
        FigureCanvasAgg(fig)
        return fig, fig.subplots(nrows, ncols, **subplots)
    return pyplot().subplots(nrows, ncols, figsize=figsize, **subplots)


def series_styles(labels) -> dict[str, dict]:
    """One line style per label, the same in every panel.

    Parameters
    ----------
    labels : iterable of str
        Series labels in order of first appearance (repeats are ignored).

    Returns
    -------
    dict of str to dict
        Matplotlib keywords per label: :data:`REFERENCE_STYLE` for
        :data:`REFERENCE_LABEL`, else colours ``C0``, ``C1``, … in order.
    """
    styles: dict[str, dict] = {}
    for label in labels:
        if label in styles:
            continue
        if label == REFERENCE_LABEL:
            styles[label] = dict(REFERENCE_STYLE)
        else:
            colour = sum(name != REFERENCE_LABEL for name in styles)
            styles[label] = {"color": f"C{colour}"}
    return styles


def limit_line(ax, value: float, label: str = "tmax"):
    """A horizontal limit line (:data:`LIMIT_STYLE`) with a legend entry.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Where to draw.
    value : float
        The limit (y value).
    label : str
        Its legend entry.

    Returns
    -------
    matplotlib.lines.Line2D
    """
    return ax.axhline(value, label=label, **LIMIT_STYLE)


def figure_format(path, option: str | None = None) -> str:
    """The format a figure path asks for, by its suffix (``fig.png`` -> ``"png"``).

    Parameters
    ----------
    path : str or Path
        Destination of a figure.
    option : str, optional
        The option naming it, for the message (``--plot``).

    Returns
    -------
    str
        One of :data:`FIGURE_FORMATS`.

    Raises
    ------
    InputError
        A suffix that is not a figure format (``--plot s.txt`` would get a PNG named .txt).
    """
    from .errors import InputError

    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FIGURE_FORMATS:
        where = f"{option} {path}" if option else str(path)
        raise InputError(f"{where}: a figure ends in "
                         f"{', '.join('.' + f for f in FIGURE_FORMATS)}, not "
                         f"{repr('.' + suffix) if suffix else 'no suffix'}")
    return suffix


def save_figure(fig, path) -> Path:
    """Save a figure in its suffix's format, never half-written (``data.atomic_write``).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        Destination, ending in one of :data:`FIGURE_FORMATS` (``.png`` for PNG);
        missing directories are created.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        A suffix that is not a figure format (:func:`figure_format`).
    """
    from .data import atomic_write

    kind = figure_format(path)
    return atomic_write(path, lambda temporary: fig.savefig(temporary, format=kind, dpi=110,
                                                            bbox_inches="tight"))


def finish_figure(fig, path=None, title=None):
    """The end of every figure: its title, a tight layout, and the PNG if asked for.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path, optional
        Save there, in its suffix's format (:func:`save_figure`).
    title : str, optional
        Figure title (``suptitle``).

    Returns
    -------
    matplotlib.figure.Figure
        ``fig``.
    """
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_signals(time, panels, path=None, title=None, figsize=None, limits=None):
    """Plot stacked panels sharing the time axis.

    Each label keeps one style in every panel (:func:`series_styles`); a series
    labelled ``"reference"`` is black dashed, drawn on top.

    Parameters
    ----------
    time : array_like
        The shared time axis [s].
    panels : list of (ylabel, {label: values}, drawstyle or None)
        One panel per entry; a value may also be ``(time, values)`` to use its own axis.
    path : str or Path, optional
        Save as PNG there (the figure is then made off-screen, see :func:`new_figure`).
    title : str, optional
        Figure title.
    figsize : (float, float), optional
        Figure size [in].
    limits : dict of int to (float, str), optional
        Horizontal limit lines by panel index, ``{1: (90.0, "tmax")}``, each with a
        legend entry (:func:`limit_line`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = new_figure(len(panels), 1, for_file=path is not None, sharex=True,
                           figsize=figsize or (8, 1.9 * len(panels) + 0.6), squeeze=False)
    styles = series_styles(label for _, series, _ in panels for label in series)
    limits = limits or {}
    for index, (ax, (ylabel, series, style)) in enumerate(zip(axes[:, 0], panels, strict=True)):
        for label, values in series.items():
            t, y = values if isinstance(values, tuple) else (time, values)
            look = styles[label]
            if style == "steps":
                ax.step(t, y, where="post", label=label, **look)
            else:
                ax.plot(t, y, label=label, **{"linestyle": style or "-", **look})
        entries = len(series)
        if index in limits:
            limit_line(ax, *limits[index])
            entries += 1
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if entries > 1:
            ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    return finish_figure(fig, path, title)

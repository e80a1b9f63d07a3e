"""Figures of fits, validations and likelihood profiles (PNG, no display needed)."""

from __future__ import annotations

import numpy as np

from sma_casadi.graphics import save_figure

__all__ = ["plot_measured_vs_model", "plot_profile", "CHANNEL_LABELS", "CHANNEL_UNITS",
           "STATE_LABELS"]

#: Unit of each channel.
CHANNEL_UNITS = {"temperature_C": "°C", "resistance_ohm": "Ω", "position_mm": "mm",
                 "current_A": "A"}
#: Axis label of each channel.
CHANNEL_LABELS = {"temperature_C": "temperature [°C]", "resistance_ohm": "resistance [Ω]",
                  "position_mm": "position [mm]", "current_A": "current [A]"}
#: Axis label of each model state drawn when it is not measured.
STATE_LABELS = {"temperature_C": "temperature [°C]", "martensite_fraction": "martensite ξ [-]"}
#: Unit of each state in the legend ("" for none).
STATE_UNITS = {"temperature_C": "°C", "martensite_fraction": ""}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _state_rows(predictions, channels) -> list[str]:
    """Model states to draw below the channels: those no channel row shows."""
    states = []
    for name in STATE_LABELS:
        if name in channels:
            continue
        if any(name in pred.get("states", {}) for pred in predictions):
            states.append(name)
    return states


def plot_measured_vs_model(predictions, channels, path=None, title=None):
    """Measured (dots) vs model (line) and residuals, channel rows × experiment columns.

    Below the channels, every model state that is not measured (the temperature of
    a position-only fit, the martensite fraction) gets a row of its own, so that a
    fit reaching 150 °C unseen shows it. Residual axes and legends carry units.

    Parameters
    ----------
    predictions : list of dict
        As returned by :meth:`FitResult.predictions` (``states`` optional).
    channels : list of str
        Channels to show (a channel not measured in an experiment leaves its cell empty).
    path : str or Path, optional
        Save as PNG there.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    states = _state_rows(predictions, channels)
    n_cols = max(1, len(predictions))
    heights = [3, 1.3] * len(channels) + [1.8] * len(states)
    fig, axes = plt.subplots(len(heights), n_cols, figsize=(4.2 * n_cols + 1, 1.15 * sum(heights)),
                             squeeze=False, sharex="col",
                             gridspec_kw={"height_ratios": heights})
    for col, pred in enumerate(predictions):
        for k, c in enumerate(channels):
            ax, axr = axes[2 * k, col], axes[2 * k + 1, col]
            if c not in pred["measured"]:
                ax.set_axis_off()
                axr.set_axis_off()
                continue
            unit = CHANNEL_UNITS.get(c, "")
            t, y = pred["measured"][c]
            fitted = pred["fitted"][c]
            res = y - fitted[pred["idx"][c]]
            rms = float(np.sqrt(np.mean(res**2)))
            ax.plot(t, y, ".", ms=2, alpha=0.5, label=f"measured [{unit}]")
            ax.plot(pred["time"], fitted, "-", lw=1.2, label=f"model [{unit}]")
            axr.plot(t, res, ".", ms=1.5, color="tab:red")
            axr.axhline(0.0, color="k", lw=0.6)
            if col == 0:
                ax.set_ylabel(CHANNEL_LABELS.get(c, c))
                axr.set_ylabel(f"residual [{unit}]")
            if k == 0:
                ax.set_title(f"{pred['name']}", fontsize=9)
            ax.legend(loc="best", fontsize=7, title=f"rmse {rms:.3g} {unit}", title_fontsize=7)
            ax.grid(True, alpha=0.3)
            axr.grid(True, alpha=0.3)
        for j, name in enumerate(states):
            ax = axes[2 * len(channels) + j, col]
            values = pred.get("states", {}).get(name)
            if values is None:
                ax.set_axis_off()
                continue
            values = np.asarray(values, float).ravel()
            peak = f" (max {values.max():.4g} {STATE_UNITS[name]})" if STATE_UNITS[name] else ""
            ax.plot(pred["time"], values, "-", lw=1.2, color="tab:purple",
                    label=f"model, not measured{peak}")
            if col == 0:
                ax.set_ylabel(STATE_LABELS[name])
            ax.legend(loc="best", fontsize=7)
            ax.grid(True, alpha=0.3)
        axes[-1, col].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_profile(profile, path=None):
    """Δχ² profile of one parameter with the 95 % threshold and the Wald parabola.

    Parameters
    ----------
    profile : ProfileResult
        The profile to draw.
    path : str or Path, optional
        Save as PNG there (atomically).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(profile.values, profile.delta_chi2, "o-", label="profile (others re-fitted)")
    if np.isfinite(profile.std) and profile.std > 0:
        grid = np.linspace(min(profile.values), max(profile.values), 200)
        ax.plot(grid, ((grid - profile.optimum) / profile.std) ** 2, "--",
                label="Wald (Fisher information)")
    ax.axhline(profile.threshold, color="k", lw=0.8, ls=":", label="95 % threshold")
    ax.set_xlabel(profile.name)
    ax.set_ylabel("Δχ² = 2 Δcost")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig

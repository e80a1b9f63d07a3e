"""Fit figures: unmeasured states drawn, units on residual axes and legends."""

import numpy as np

from identification.plots import plot_measured_vs_model


def _prediction(measured_channels):
    time = np.linspace(0, 2, 21)
    temperature = 26 + 100 * np.sin(time) ** 2
    outputs = {"temperature_C": temperature, "position_mm": 4 + np.cos(time)}
    idx = np.arange(len(time))
    return {"name": "run", "time": time, "idx": {c: idx for c in measured_channels},
            "measured": {c: (time, outputs[c] + 0.01) for c in measured_channels},
            "fitted": {c: outputs[c] for c in measured_channels},
            "states": {"temperature_C": temperature, "martensite_fraction": 0.5 + 0 * time}}


def _texts(fig):
    labels = [ax.get_ylabel() for ax in fig.axes]
    legends = [t.get_text() for ax in fig.axes if ax.get_legend()
               for t in [*ax.get_legend().get_texts(), ax.get_legend().get_title()]]
    return labels, legends


def test_position_only_fit_shows_the_unmeasured_temperature():
    fig = plot_measured_vs_model([_prediction(["position_mm"])], ["position_mm"])
    labels, legends = _texts(fig)
    assert labels == ["position [mm]", "residual [mm]", "temperature [°C]", "martensite ξ [-]"]
    assert any("not measured (max 125.9 °C)" in text for text in legends)
    assert "measured [mm]" in legends and "rmse 0.01 mm" in legends


def test_measured_temperature_is_not_drawn_twice():
    fig = plot_measured_vs_model([_prediction(["temperature_C", "position_mm"])],
                                 ["temperature_C", "position_mm"])
    labels, _ = _texts(fig)
    assert labels.count("temperature [°C]") == 1
    assert labels[-1] == "martensite ξ [-]" and "residual [°C]" in labels

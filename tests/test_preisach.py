"""The Preisach plant: the model's major curves, but return-point memory inside the band."""

import numpy as np
import pytest

from sma_casadi.hysteresis import austenite_curve
from sma_casadi.parameters import preset
from sma_casadi.plants import ModelPlant, PreisachPlant, hysteron_thresholds, preisach_plant

PAPER = preset("paper")


def _ramp(plant, voltages):
    plant.reset()
    rows = []
    for v in voltages:
        m = plant.step(v)
        rows.append((m["temperature_C"], plant.state[1], m["position_mm"]))
    return np.array(rows)


def test_slow_heating_and_cooling_follow_the_model_s_major_curves():
    n = 2000
    plant = PreisachPlant(PAPER, 0.01, hysterons=n)
    up = np.linspace(0.0, 6.5, 6000)
    rows = _ramp(plant, np.concatenate([up, up[::-1]]))
    heating, cooling = rows[:6000], rows[6000:]
    assert heating[:, 1].min() == 0.0 and cooling[-1, 1] > 0.99   # the whole stroke
    xi_h = 1 - np.array([float(austenite_curve(t, PAPER.mu_plus, PAPER.sigma_plus))
                         for t in heating[:, 0]])
    xi_c = 1 - np.array([float(austenite_curve(t, PAPER.mu_minus, PAPER.sigma_minus))
                         for t in cooling[:, 0]])
    # the temperature rises (falls) monotonically here, so ξ is the major curve's at it,
    # to within the hysterons' resolution and the Halton set's discrepancy
    assert np.max(np.abs(heating[:, 1] - xi_h)) < 5.0 / n
    assert np.max(np.abs(cooling[:, 1] - xi_c)) < 5.0 / n
    # position is the model's output map: stroke·(1 − ξ) without expansion
    assert np.allclose(rows[:, 2], 1e3 * PAPER.stroke * (1 - rows[:, 1]))


def _dither(plant, cycles=300):
    """Heat to mid-band at 4.3 V, then alternate 5.3 / 3.3 V every sample (what a
    chattering controller does); (T, ξ) before, and ξ after every cycle."""
    plant.reset()
    for _ in range(3000):
        plant.step(4.3)
    before, ends = plant.state.copy(), []
    for _ in range(cycles):
        plant.step(5.3)
        plant.step(3.3)
        ends.append(plant.state[1])
    return before, np.array(ends), plant.state[0]


def test_a_dither_inside_the_band_closes_a_minor_loop_where_the_duhem_model_walks():
    before, preisach, t_preisach = _dither(PreisachPlant(PAPER, 0.01))
    before_d, duhem, t_duhem = _dither(ModelPlant(PAPER, 0.01, switch="exact"))
    assert 0.4 < before[1] < 0.6 and 0.4 < before_d[1] < 0.6   # mid-band, both
    # return-point memory: once the dither's own (slightly warmer) maximum is reached,
    # every cycle ends where it began
    assert np.all(preisach[100:] == preisach[100]) and preisach[100] > 0.3
    # the Duhem model has none: the same dither walks ξ to the austenite end at an
    # unchanged mean temperature (what a dithering controller exploits, docs/nmpc.md)
    assert duhem[-1] < 0.01 and abs(t_duhem - t_preisach) < 3.0


def test_thresholds_are_ordered_and_their_correlation_is_the_one_asked():
    a, b = hysteron_thresholds(PAPER, 4000, correlation=0.0)
    assert np.all(a >= b)
    za, zb = (a - PAPER.mu_plus) / PAPER.sigma_plus, (b - PAPER.mu_minus) / PAPER.sigma_minus
    assert abs(np.corrcoef(za, zb)[0, 1]) < 0.05
    a, b = hysteron_thresholds(PAPER, 4000, correlation=0.8)
    za, zb = (a - PAPER.mu_plus) / PAPER.sigma_plus, (b - PAPER.mu_minus) / PAPER.sigma_minus
    assert np.corrcoef(za, zb)[0, 1] == pytest.approx(0.8, abs=0.05)
    for bad in ({"hysterons": 1}, {"correlation": 1.0}, {"correlation": -0.1}):
        with pytest.raises(ValueError):
            hysteron_thresholds(PAPER, **{"hysterons": 10, **bad})


def test_a_warm_start_is_on_the_heating_curve_and_the_factory_pickles():
    import pickle

    plant = preisach_plant(PAPER, initial_temperature=PAPER.mu_plus)(0.01)
    first = plant.reset()
    assert first["temperature_C"] == PAPER.mu_plus
    assert plant.state[1] == pytest.approx(0.5, abs=2.0 / 4096)
    again = pickle.loads(pickle.dumps(preisach_plant(PAPER, hysterons=100)))(0.01)
    assert again.alpha.size == 100


@pytest.mark.parametrize("name", ["paper", "flexinol_381um", "paper_rho05", "paper_rho09",
                                  "paper_low", "paper_high", "flexinol_381um_low",
                                  "flexinol_381um_high"])
def test_the_documented_preisach_plug_ins_load_and_run(name, monkeypatch):
    from pathlib import Path

    from sma_casadi.plants import load_plant

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    plant = load_plant(f"experiments/plants/preisach.py:{name}", ("position_mm",))(0.01)
    first = plant.reset()
    assert first["temperature_C"] == pytest.approx(preset(name.split("_rho")[0].removesuffix(
        "_low").removesuffix("_high")).ambient_temperature)
    assert plant.step(5.0)["temperature_C"] >= first["temperature_C"]

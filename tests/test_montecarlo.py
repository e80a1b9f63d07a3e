"""Monte-Carlo plants: the spread syntax, Latin hypercube draws, percentile summaries."""

from __future__ import annotations

import numpy as np
import pytest

from sma_casadi.errors import InputError
from sma_casadi.montecarlo import (
    draw_plants,
    latin_hypercube,
    markdown_table,
    parse_spread,
    plot_summary,
    summarize_rows,
)
from sma_casadi.parameters import preset


def test_draws_are_seeded_stratified_and_inside_their_intervals():
    nominal = preset("paper")
    spreads = parse_spread("h0=10%,mu_plus=2,sigma_plus=20%")
    a, b = draw_plants(nominal, spreads, 50, seed=3), draw_plants(nominal, spreads, 50, seed=3)
    assert [p.to_dict() for p in a] == [p.to_dict() for p in b]
    h0 = np.array([p.h0 for p in a])
    assert h0.min() >= 0.9 * nominal.h0 and h0.max() <= 1.1 * nominal.h0
    strata = np.floor((h0 - 0.9 * nominal.h0) / (0.2 * nominal.h0) * 50).astype(int)
    assert sorted(strata) == list(range(50))          # one wire per stratum
    mu = np.array([p.mu_plus for p in a])
    assert abs(mu.mean() - nominal.mu_plus) < 0.1 and mu.max() <= nominal.mu_plus + 2
    assert all(p.h2 == nominal.h2 for p in a)         # not spread: nominal
    assert draw_plants(nominal, spreads, 5, seed=4)[0].h0 != a[0].h0


def test_latin_hypercube_columns_are_independent_permutations():
    u = latin_hypercube(200, 3, 1)
    assert abs(np.corrcoef(u.T)[0, 1]) < 0.2
    for d in range(3):
        assert sorted((u[:, d] * 200).astype(int)) == list(range(200))


@pytest.mark.parametrize("text, words", [
    ("", "expected NAME=X%"), ("h0", "not NAME=X%"), ("bogus=3", "unknown parameter"),
    ("h0=x%", "not a number"), ("h0=-1", "≥ 0"), ("h0=nan", "finite"), ("h0=1,h0=2", "twice"),
    ("h0=150%", "below 100 %"),
])
def test_a_malformed_spread_is_one_line(text, words):
    with pytest.raises(InputError, match="--spread") as err:
        parse_spread(text)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_spread_that_draws_an_unphysical_wire_is_refused():
    with pytest.raises(InputError, match="invalid wire"):
        draw_plants(preset("paper"), parse_spread("sigma_plus=5"), 20, seed=0)


def test_summary_percentiles_and_overheated_fraction(tmp_path):
    rows = [{"controller": "pid", "freq_hz": 0.1, "rmse_mm": float(k),
             "max_temperature_C": 80.0 + k} for k in range(21)]
    (summary,) = summarize_rows(rows, tmax=90.0)
    assert summary["plants"] == 21 and summary["rmse_mm"]["p50"] == 10.0
    assert summary["overheated_fraction"] == pytest.approx(10 / 21)
    assert "| pid | 0.1 | 21 |" in markdown_table([summary])
    plot_summary(rows, 90.0, tmp_path / "mc.png")
    assert (tmp_path / "mc.png").stat().st_size > 5000


def test_a_spread_that_can_draw_an_invalid_wire_is_refused_whatever_the_seed():
    from sma_casadi.errors import InputError
    from sma_casadi.montecarlo import draw_plants, parse_spread
    from sma_casadi.parameters import preset

    spreads = parse_spread("mu_minus=40")   # μ− up to 87 °C, above μ+ = 73 °C
    for seed in range(4):
        with pytest.raises(InputError, match="--spread holds invalid wires, e.g. at "
                                             "mu_minus = 87"):
            draw_plants(preset("paper"), spreads, 4, seed=seed)
    assert len(draw_plants(preset("paper"), parse_spread("mu_minus=2,h0=10%"), 4)) == 4

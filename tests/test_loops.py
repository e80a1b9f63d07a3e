"""Quasi-static temperature–strain loops: reading them and fitting the major curves."""

from __future__ import annotations

import numpy as np
import pytest

from identification.loops import fit_loops, is_loop_file, read_loop
from sma_casadi.data import DataError
from sma_casadi.errors import InputError
from sma_casadi.hysteresis import major_curves
from sma_casadi.parameters import preset

TRUTH = dict(mu_plus=78.9, sigma_plus=11.2, mu_minus=34.0, sigma_minus=5.8)
CC = 1 / 6.5e6   # dT/dσ [K/Pa]: 6.5 MPa per °C


def write_loop(path, stress_mpa=None, cc=0.0, noise=2e-5, seed=0, signal="strain",
               amplitude=0.04, zero=0.001, points=120):
    """A loop heated from 0 to 160 °C and cooled back, strain = amplitude·ξ + zero."""
    rng = np.random.default_rng(seed)
    up = np.linspace(0, 160, points)
    temperature = np.concatenate([up, up[::-1][1:]])
    heating = np.concatenate([np.ones(points, bool), np.zeros(points - 1, bool)])
    shift = 0.0 if stress_mpa is None else cc * stress_mpa * 1e6
    xi_h, xi_c = major_curves(temperature, TRUTH["mu_plus"] + shift, TRUTH["sigma_plus"],
                              TRUTH["mu_minus"] + shift, TRUTH["sigma_minus"])
    xi = np.where(heating, np.asarray(xi_h, float).ravel(), np.asarray(xi_c, float).ravel())
    value = amplitude * (xi if signal == "strain" else 1 - xi) + zero
    value = value + noise * rng.standard_normal(len(value))
    header = ["temperature_C", signal] + ([] if stress_mpa is None else ["stress_MPa"])
    lines = ["# isobaric loop", ",".join(header)]
    for k in range(len(value)):
        cells = [f"{temperature[k]:.4f}", f"{value[k]:.8g}"]
        if stress_mpa is not None:
            cells.append(f"{stress_mpa:g}")
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_loop_file_is_recognised_and_read_in_test_order(tmp_path):
    path = write_loop(tmp_path / "loop.csv", stress_mpa=150)
    assert is_loop_file(path)
    loop = read_loop(path)
    assert loop.signal_name == "strain" and loop.stress_mpa == 150
    assert loop.heating[:120].all() and not loop.heating[121:].any()


def test_the_major_curves_are_recovered_from_one_loop(tmp_path):
    loop = read_loop(write_loop(tmp_path / "loop.csv"))
    result = fit_loops([loop], list(TRUTH), preset("flexinol_381um"))
    assert result.status == "converged"
    for name, truth in TRUTH.items():
        entry = result.parameters[name]
        assert abs(entry["value"] - truth) <= 4 * entry["std"] + 1e-3 * truth, (name, entry)
        assert abs(entry["value"] - truth) < 0.01 * truth
    assert result.to_json()["channels"]["strain"]["rmse"] < 4e-5
    assert result.warnings == [] and result.to_json()["warnings"] == []


def test_a_loop_that_never_transforms_is_flagged(tmp_path):
    path = tmp_path / "cold.csv"
    temperature = np.concatenate([np.linspace(20, 45, 60), np.linspace(45, 20, 60)[1:]])
    rng = np.random.default_rng(3)
    strain = 0.001 + 2e-5 * rng.standard_normal(len(temperature))   # no transformation
    path.write_text("temperature_C,strain\n" + "".join(
        f"{t:.4f},{e:.8g}\n" for t, e in zip(temperature, strain, strict=True)))
    result = fit_loops([read_loop(path)], list(TRUTH), preset("flexinol_381um"))
    assert result.warnings, result.summary()
    assert any("do not constrain" in w for w in result.warnings)
    assert "warning:" in result.summary()


def test_loops_at_several_stresses_give_the_clausius_clapeyron_coefficient(tmp_path):
    loops = [read_loop(write_loop(tmp_path / f"loop_{s}.csv", stress_mpa=s, cc=CC, seed=s,
                                  signal="position_mm", amplitude=30.0, noise=0.01))
             for s in (50, 150, 250)]
    result = fit_loops(loops, [*TRUTH, "clausius_clapeyron"], preset("flexinol_381um"))
    cc = result.parameters["clausius_clapeyron"]
    assert abs(cc["value"] - CC) < 0.02 * CC and abs(cc["value"] - CC) <= 4 * cc["std"]
    assert result.params.mu_plus == pytest.approx(TRUTH["mu_plus"], rel=0.01)


def test_the_loop_figure_is_written(tmp_path):
    loop = read_loop(write_loop(tmp_path / "loop.csv"))
    result = fit_loops([loop], ["mu_plus", "mu_minus"], preset("flexinol_381um"))
    result.plot(tmp_path / "loops.png")
    assert (tmp_path / "loops.png").stat().st_size > 10_000


@pytest.mark.parametrize("text, words", [
    ("temperature_C,stress_MPa\n1,2\n", "strain or position_mm missing"),
    ("strain\n0.1\n", "temperature_C missing"),
    ("temperature_C,strain\n" + "".join(f"{t},0.01\n" for t in range(20)), "only rises"),
    ("temperature_C,strain\n1,x\n", "row 2, column strain: 'x' is not a number"),
    ("temperature_C,strain\n1,\n", "empty cell"),
    ("temperature_C,strain\n1,0\n2,0\n1,0\n", "at least 8"),
    ("temperature_C,strain,stress_MPa\n" + "".join(f"{t},0,{t}\n" for t in (*range(10),
                                                                          *range(9, 0, -1))),
     "stress varies"),
])
def test_a_bad_loop_file_is_one_line_naming_the_place(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match="bad.csv") as err:
        read_loop(path)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_clausius_clapeyron_needs_two_stresses(tmp_path):
    loop = read_loop(write_loop(tmp_path / "loop.csv", stress_mpa=100))
    with pytest.raises(InputError, match="two or more stresses"):
        fit_loops([loop], ["mu_plus", "clausius_clapeyron"], preset("paper"))
    with pytest.raises(InputError, match="cannot be fitted"):
        fit_loops([loop], ["h0"], preset("paper"))


def write_rows(path, temperature, strain, stress=None):
    """A loop file from given columns (stress_MPa when ``stress`` is given)."""
    header = "temperature_C,strain" + ("" if stress is None else ",stress_MPa")
    rows = [f"{t:.4f},{e:.8g}" + ("" if stress is None else f",{p:.4f}")
            for t, e, p in zip(temperature, strain,
                               stress if stress is not None else temperature, strict=True)]
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def synthetic_branches(points=120, low=0.0, high=160.0):
    """Temperatures up then down, the heating flags and a noiseless strain on them."""
    up = np.linspace(low, high, points)
    temperature = np.concatenate([up, up[::-1][1:]])
    heating = np.arange(len(temperature)) < points
    xi_h, xi_c = major_curves(temperature, TRUTH["mu_plus"], TRUTH["sigma_plus"],
                              TRUTH["mu_minus"], TRUTH["sigma_minus"])
    xi = np.where(heating, np.asarray(xi_h, float).ravel(), np.asarray(xi_c, float).ravel())
    return temperature, heating, 0.04 * xi + 0.001


def test_a_noisy_stress_column_is_isobaric_but_a_step_is_not(tmp_path):
    # a load frame's stress: ±3 MPa of noise and a few spikes of ±16 MPa around 50 MPa
    temperature, _, strain = synthetic_branches()
    rng = np.random.default_rng(5)
    stress = 50 + 3 * rng.standard_normal(len(temperature))
    stress[[30, 150, 200]] = [66.2, 37.1, 63.0]
    loop = read_loop(write_rows(tmp_path / "noisy.csv", temperature, strain, stress))
    assert loop.stress_mpa == pytest.approx(50, abs=0.6)
    # two isobaric loops in one file (50 then 60 MPa) are not one loop
    stepped = np.where(np.arange(len(temperature)) < 120, 50.0, 60.0)
    with pytest.raises(DataError, match="stress varies"):
        read_loop(write_rows(tmp_path / "step.csv", temperature, strain, stepped))
    # nor is a stress that drifts by 10 % over the test
    drifting = np.linspace(190, 210, len(temperature))
    with pytest.raises(DataError, match="stress varies"):
        read_loop(write_rows(tmp_path / "drift.csv", temperature, strain, drifting))


def test_temperature_jitter_does_not_move_a_point_to_the_other_curve(tmp_path):
    # on cooling a point a few hundredths of a degree warmer than the one before (sensor
    # jitter) stays on the cooling curve, in the band as at the cold end; so does a
    # small initial dip before heating
    temperature, heating, strain = synthetic_branches()
    for k in (160, 230):                       # inside the cooling band, at the cold end
        temperature[k] = temperature[k - 1] + 0.05
    temperature[:3] = [1.0, 0.6, 0.3]          # a dip of 0.7 °C before heating
    xi_h, xi_c = major_curves(temperature, TRUTH["mu_plus"], TRUTH["sigma_plus"],
                              TRUTH["mu_minus"], TRUTH["sigma_minus"])
    xi = np.where(heating, np.asarray(xi_h, float).ravel(), np.asarray(xi_c, float).ravel())
    strain = 0.04 * xi + 0.001
    loop = read_loop(write_rows(tmp_path / "jitter.csv", temperature, strain))
    assert np.array_equal(loop.heating, heating)
    result = fit_loops([loop], list(TRUTH), preset("flexinol_381um"))
    for name, truth in TRUTH.items():
        assert result.parameters[name]["value"] == pytest.approx(truth, abs=1e-4), name


def test_a_loop_that_starts_hot_is_cooling_then_heating(tmp_path):
    temperature, heating, strain = synthetic_branches()
    cool_first = np.concatenate([temperature[119:], temperature[1:120]])
    labels = np.concatenate([heating[119:], heating[1:120]])
    values = np.concatenate([strain[119:], strain[1:120]])
    loop = read_loop(write_rows(tmp_path / "hot.csv", cool_first, values))
    assert not loop.heating[1:120].any() and loop.heating[120:].all()
    assert np.array_equal(loop.heating[1:], labels[1:])


def test_a_whitespace_separated_loop_file_is_told_to_use_commas(tmp_path):
    # a published loop as it often comes: "Temperature Strain Stress", space-separated
    from sma_casadi.data import read_log

    path = tmp_path / "filtered_data_50MPa.txt"
    path.write_text("Temperature Strain Stress\r\n30.1 0.041 50.2\r\n31.0 0.041 49.8\r\n")
    assert not is_loop_file(path)
    with pytest.raises(DataError, match="comma-separated") as err:
        read_log(path)
    assert "quasi-static loop" in str(err.value) and "\n" not in str(err.value)


def _halfway_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "loop_halfway.py"
    spec = importlib.util.spec_from_file_location("script_loop_halfway", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_half_way_check_reads_mu_and_the_stress_slope_off_synthetic_loops(tmp_path,
                                                                              capsys):
    import json

    script = _halfway_script()
    paths = [write_loop(tmp_path / f"loop_{s}.csv", stress_mpa=s, cc=CC, noise=0.0,
                        points=400) for s in (50, 150, 250)]
    for path, s in zip(paths, (50, 150, 250), strict=True):
        loop = read_loop(path)
        for branch, mu in ((True, "mu_plus"), (False, "mu_minus")):
            got = script.halfway_temperature(loop.temperature[loop.heating == branch],
                                             loop.signal[loop.heating == branch])
            assert got["temperature"] == pytest.approx(TRUTH[mu] + CC * s * 1e6, abs=0.02)
    fit = fit_loops([read_loop(p) for p in paths], [*TRUTH, "clausius_clapeyron"],
                    preset("flexinol_381um"))
    (tmp_path / "loops.json").write_text(json.dumps(fit.to_json()))
    out = tmp_path / "out" / "halfway.json"
    assert script.main([*map(str, paths), "--fit", str(tmp_path / "loops.json"),
                        "--out", str(out)]) == 0
    document = json.loads(out.read_text())
    for key in ("heating_line", "cooling_line"):
        assert document[key]["slope"] == pytest.approx(CC * 1e6, rel=1e-3)
    row = document["loops"][0]
    assert row["fit_mu_plus"] == pytest.approx(row["heating"], abs=0.05)
    assert "MPa/°C" in capsys.readouterr().out
    assert script.main([str(tmp_path / "missing.csv")]) == 2


def test_a_shape_the_major_curves_miss_is_warned_and_widens_the_robust_std(tmp_path):
    # martensite that keeps contracting with temperature (a slope the curves lack, as on
    # a real wire) leaves lobes in the residuals: warned, and std_robust wider than std
    temperature, _, strain = synthetic_branches()
    rng = np.random.default_rng(7)
    sloped = strain - 6e-5 * np.clip(TRUTH["mu_plus"] - temperature, 0, None) \
        + 2e-5 * rng.standard_normal(len(strain))
    loop = read_loop(write_rows(tmp_path / "sloped.csv", temperature, sloped))
    result = fit_loops([loop], list(TRUTH), preset("flexinol_381um"))
    assert any("sloped strain are structured" in w and "std_robust" in w
               for w in result.warnings), result.warnings
    mu = result.parameters["mu_plus"]
    assert mu["std_robust"] > 1.5 * mu["std"]   # 1.8× here (5 blocks of 48 points)
    assert mu["ci95_robust"] == pytest.approx([mu["value"] - 1.96 * mu["std_robust"],
                                               mu["value"] + 1.96 * mu["std_robust"]])
    # white noise around the curves themselves: no warning, the two std agree
    white = fit_loops([read_loop(write_loop(tmp_path / "white.csv"))], list(TRUTH),
                      preset("flexinol_381um"))
    assert white.warnings == []
    for entry in white.parameters.values():
        assert 0.5 < entry["std_robust"] / entry["std"] < 2.0


def test_a_loop_file_from_excel_with_a_byte_order_mark_is_read(tmp_path):
    plain = write_loop(tmp_path / "plain.csv", stress_mpa=50)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert is_loop_file(bom)
    assert np.array_equal(read_loop(bom).signal, read_loop(plain).signal)


def test_a_misspelled_or_missing_strain_column_is_named_not_time_s(tmp_path):
    text = write_loop(tmp_path / "good.csv").read_text()
    (tmp_path / "strian.csv").write_text(text.replace("temperature_C,strain",
                                                      "temperature_C,strian"))
    assert is_loop_file(tmp_path / "strian.csv")   # no time_s: meant as a loop
    # a time log that lacks time_s (its input column says what it is) is no loop
    (tmp_path / "notime.csv").write_text("t,voltage_V,temperature_C,position_mm\n0,0,25,0\n")
    assert not is_loop_file(tmp_path / "notime.csv")
    with pytest.raises(DataError, match=r"required column strain or position_mm missing "
                                        r"\(did you mean strain\?\) \(header has: "
                                        r"temperature_C, strian\)"):
        read_loop(tmp_path / "strian.csv")


def test_extra_columns_and_kelvin_temperatures_are_warned(tmp_path):
    text = write_loop(tmp_path / "good.csv").read_text().splitlines()
    rows = [text[0], text[1] + ",load_N"] + [line + ",1.0" for line in text[2:]]
    (tmp_path / "extra.csv").write_text("\n".join(rows) + "\n")
    loop = read_loop(tmp_path / "extra.csv")
    assert loop.ignored_columns == ("load_N",)
    result = fit_loops([loop], ["mu_plus"], preset("flexinol_381um").replace(**TRUTH))
    assert any("extra.csv: ignored column(s) load_N; known: temperature_C" in w
               for w in result.warnings)
    kelvin = [text[0], text[1]] + [
        ",".join([f"{float(line.split(',')[0]) + 273.15:.4f}", *line.split(",")[1:]])
        for line in text[2:]]
    (tmp_path / "kelvin.csv").write_text("\n".join(kelvin) + "\n")
    base = preset("flexinol_381um").replace(**{k: v + 273.15 if k.startswith("mu") else v
                                               for k, v in TRUTH.items()})
    result = fit_loops([read_loop(tmp_path / "kelvin.csv")], ["mu_plus"], base)
    assert any("in kelvin?" in w for w in result.warnings)


def test_a_missing_file_among_loop_files_is_said_to_be_missing(tmp_path):
    from sma_casadi.cli.loops import loop_files

    good = write_loop(tmp_path / "good.csv")
    with pytest.raises(DataError, match=r"nofile.csv: file not found"):
        loop_files([str(good), str(tmp_path / "nofile.csv")])
    with pytest.raises(DataError, match=r"adir: is a directory"):
        (tmp_path / "adir").mkdir()
        loop_files([str(good), str(tmp_path / "adir")])

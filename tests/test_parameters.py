"""Parameters: validation, presets, TOML/JSON files, ``--set`` overrides."""

import json
import math
import warnings

import pytest

from sma_casadi.parameters import (
    PRESETS,
    ParameterError,
    Parameters,
    apply_overrides,
    load_parameters,
    parse_override,
    preset,
    resolve_parameters,
    save_parameters,
)

CANONICAL = ["density", "specific_heat", "volume", "surface_area", "ambient_temperature", "h0",
             "h1", "h2", "rho_martensite", "rho_austenite", "mu_plus", "sigma_plus", "mu_minus",
             "sigma_minus", "stroke", "thermal_expansion", "clausius_clapeyron", "bias_force",
             "bias_spring_rate"]


def test_canonical_names_and_vector_order():
    assert Parameters.names() == CANONICAL
    p = preset("paper")
    assert p.to_vector() == [getattr(p, n) for n in CANONICAL]
    assert Parameters.from_vector(p.to_vector()) == p
    with pytest.raises(ParameterError, match="expected 19"):
        Parameters.from_vector([1.0, 2.0])


def test_paper_preset_is_table_1():
    p = preset("paper")
    assert (p.density, p.specific_heat, p.volume, p.surface_area) == (6450, 320, 3.10e-10, 3.26e-5)
    assert (p.ambient_temperature, p.h0, p.h1, p.h2) == (26, 42.53, 0, 0.0029)
    assert (p.rho_martensite, p.rho_austenite) == (80e-8, 100e-8)
    assert (p.mu_plus, p.sigma_plus, p.mu_minus, p.sigma_minus) == (73, 3.04, 47, 3.04)
    assert p.stroke == 8e-3
    # Flexinol A_s/A_f/M_s/M_f = 68/78/52/42 °C as 5 %/95 % points.
    z95 = 1.6448536
    assert p.mu_plus - z95 * p.sigma_plus == pytest.approx(68.0, abs=0.05)
    assert p.mu_plus + z95 * p.sigma_plus == pytest.approx(78.0, abs=0.05)
    assert p.mu_minus + z95 * p.sigma_minus == pytest.approx(52.0, abs=0.05)
    assert p.mu_minus - z95 * p.sigma_minus == pytest.approx(42.0, abs=0.05)


def test_presets_validate_without_warnings():
    for name in PRESETS:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert resolve_parameters(name) == preset(name)


def test_unknown_preset():
    with pytest.raises(ParameterError, match="unknown preset 'nope'.*paper"):
        preset("nope")


@pytest.mark.parametrize("name", ["density", "specific_heat", "volume", "surface_area",
                                  "rho_martensite", "rho_austenite", "sigma_plus",
                                  "sigma_minus", "stroke"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_quantities_rejected(name, value):
    with pytest.raises(ParameterError, match=f"{name} must be positive") as info:
        preset("paper").replace(**{name: value}).validate()
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["thermal_expansion", "clausius_clapeyron", "bias_force",
                                  "bias_spring_rate"])
def test_real_wire_terms_default_off_and_non_negative(name):
    assert getattr(preset("paper"), name) == 0.0
    preset("paper").replace(**{name: 0.0}).validate()
    with pytest.raises(ParameterError, match=f"{name} must be ≥ 0") as info:
        preset("paper").replace(**{name: -1e-9}).validate()
    assert "\n" not in str(info.value)
    with pytest.raises(ParameterError, match=f"{name} must be finite"):
        preset("paper").replace(**{name: math.inf}).validate()


def test_wire_stress_from_bias_load():
    p = preset("flexinol_ht_500um").replace(bias_force=20.0, bias_spring_rate=400.0)
    area = math.pi * 0.5e-3**2 / 4
    assert p.wire_cross_section == pytest.approx(area, rel=1e-12)
    assert p.wire_length == pytest.approx(1.0, rel=1e-12)
    assert p.wire_stress() == pytest.approx(20.0 / area)
    assert p.wire_stress(0.01) == pytest.approx(24.0 / area)   # the spring stretches
    with pytest.raises(ParameterError, match="MPa at full stroke"):
        p.replace(bias_force=1e4).validate()


def test_real_wire_terms_in_files_and_overrides(tmp_path):
    p = preset("paper").replace(thermal_expansion=1e-5, clausius_clapeyron=1 / 6.5e6)
    path = save_parameters(p, tmp_path / "wire.toml")
    assert load_parameters(path) == p
    assert apply_overrides(preset("paper"), ["bias_spring_rate=250"]).bias_spring_rate == 250.0


def test_non_finite_rejected():
    with pytest.raises(ParameterError, match="h0 must be finite"):
        preset("paper").replace(h0=math.nan).validate()
    with pytest.raises(ParameterError, match="mu_plus must be finite"):
        preset("paper").replace(mu_plus=math.inf).validate()


@pytest.mark.parametrize("mu_plus", [47.0, 40.0])
def test_mu_plus_must_exceed_mu_minus(mu_plus):
    with pytest.raises(ParameterError, match="mu_plus .* must exceed mu_minus"):
        preset("paper").replace(mu_plus=mu_plus).validate()


def test_other_consistency_checks():
    with pytest.raises(ParameterError, match="convection"):
        preset("paper").replace(h0=-100.0).validate()
    with pytest.raises(ParameterError, match="stroke .* shorter than the wire"):
        preset("paper").replace(stroke=0.5).validate()


def test_unknown_names_rejected():
    with pytest.raises(ParameterError, match="unknown parameter name.*lenght"):
        preset("paper").replace(lenght=1.0)
    with pytest.raises(ParameterError, match="unknown parameter name 'lenght'"):
        parse_override("lenght=1")


def test_non_numeric_values_rejected():
    with pytest.raises(ParameterError, match="h0 must be a number"):
        preset("paper").replace(h0="abc")
    with pytest.raises(ParameterError, match="not a number"):
        parse_override("h0=abc")
    with pytest.raises(ParameterError, match="expected NAME=VALUE"):
        parse_override("h0")


def test_crossing_curves_warn():
    # σ+ ≠ σ−: the curves cross at T* = (μ−σ+ − μ+σ−)/(σ+ − σ−).
    p = preset("paper").replace(sigma_plus=20.0)
    t_cross = p.crossing_temperature()
    assert t_cross == pytest.approx((47 * 20 - 73 * 3.04) / (20 - 3.04))
    with pytest.warns(UserWarning, match=rf"cross at T\* = {t_cross:.1f} °C.*below it"):
        p.validate()
    # Outside the operating range: no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p.validate(operating_range=(t_cross + 1.0, 200.0))
    # Equal spreads never cross.
    assert preset("paper").crossing_temperature() is None


def test_crossing_in_the_far_tails_does_not_warn():
    """flexinol_381um crosses at −14 °C, where both curves are 1 to ~1e-20."""
    p = preset("flexinol_381um")
    assert -40 < p.crossing_temperature() < 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p.validate()


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_file_round_trip(tmp_path, suffix):
    p = preset("flexinol_381um").replace(h0=40.123456789012345, mu_minus=33.3)
    path = save_parameters(p, tmp_path / f"wire{suffix}")
    assert path.exists()
    assert load_parameters(path) == p
    assert not list(tmp_path.glob(".*.tmp")), "temporary file left behind"


def test_partial_file_uses_base(tmp_path):
    path = tmp_path / "partial.toml"
    path.write_text("# my wire\nh0 = 50.0\nstroke = 0.005\n")
    p = load_parameters(path)
    assert p == preset("paper").replace(h0=50.0, stroke=0.005)
    q = load_parameters(path, base=preset("flexinol_381um"))
    assert q.volume == preset("flexinol_381um").volume and q.h0 == 50.0


def test_fit_json_is_accepted(tmp_path):
    path = tmp_path / "FIT.json"
    path.write_text(json.dumps({"status": "converged", "parameters": {
        "h0": {"value": 45.0, "std": 1.0, "ci95": [43, 47], "at_bound": False}},
        "fixed": {"density": 6000.0}}))
    p = load_parameters(path)
    assert p.h0 == 45.0 and p.density == 6000.0


@pytest.mark.parametrize(("name", "text", "message"), [
    ("bad.toml", "h0 = 'abc'\n", "parameter h0 must be a number"),
    ("bad.json", '{"h0": "abc"}', "parameter h0 must be a number"),
    ("bool.json", '{"h0": true}', "parameter h0 must be a number"),
    ("table.toml", "[h0]\nx = 1\n", "parameter h0 must be a number"),
    ("unknown.toml", "lenght = 1.0\n", "unknown parameter name"),
    ("syntax.toml", "h0 = = 1\n", "not a valid TOML file"),
    ("syntax.json", "{h0: 1}", "not a valid JSON file"),
    ("list.json", "[1, 2]", "expected a table"),
])
def test_bad_files(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        load_parameters(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_parameters(tmp_path / "none.toml")


def test_overrides_applied_last(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("h0 = 50.0\nh2 = 0.001\n")
    p = resolve_parameters("flexinol_381um", path, ["h0=60", "stroke = 0.004"])
    assert p.h0 == 60.0 and p.h2 == 0.001 and p.stroke == 0.004
    assert p.volume == preset("flexinol_381um").volume
    assert apply_overrides(preset("paper"), [("h1", 0.5)]).h1 == 0.5
    assert apply_overrides(preset("paper"), []) == preset("paper")


def test_overrides_are_validated():
    with pytest.raises(ParameterError, match="volume must be positive"):
        resolve_parameters("paper", None, ["volume=-1"])
    with pytest.raises(ParameterError, match="not a number"):
        resolve_parameters("paper", None, ["volume=big"])


def test_derived_quantities():
    p = preset("paper")
    assert p.heat_capacity == pytest.approx(6450 * 320 * 3.10e-10)
    assert p.wire_length == pytest.approx(3.26e-5**2 / (4 * math.pi * 3.10e-10))
    assert p.wire_diameter == pytest.approx(4 * 3.10e-10 / 3.26e-5)


def test_parameter_file_messages_say_how_it_was_read_and_name_the_file(tmp_path):
    from sma_casadi.parameters import ParameterError, load_parameters, resolve_parameters

    (tmp_path / "p.json5").write_text('{"mu_minus": 80}')
    with pytest.raises(ParameterError, match=r"p.json5: not a valid TOML file \(read as TOML: "
                                             r"only a .json suffix is read as JSON\)"):
        load_parameters(tmp_path / "p.json5")
    (tmp_path / "empty.toml").write_text("")
    with pytest.raises(ParameterError, match="empty.toml: holds no parameters"):
        load_parameters(tmp_path / "empty.toml")
    (tmp_path / "p.json").write_text('{"mu_minus": 80}')
    with pytest.raises(ParameterError, match=r"p.json: mu_plus \(73.0\) must exceed mu_minus"):
        resolve_parameters(params_file=tmp_path / "p.json")
    with pytest.raises(ParameterError, match=r"p.json with --set: mu_plus"):
        resolve_parameters(params_file=tmp_path / "p.json", overrides=["h0=40"])

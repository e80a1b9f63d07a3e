"""Gaussian-process model-discrepancy covariance: white → Fisher, covers a smooth discrepancy."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from identification import fit
from identification.discrepancy import (
    KERNELS,
    DiscrepancySettings,
    discrepancy_covariance,
    kernel_matrix,
)
from identification.state_discrepancy import (
    StateDiscrepancySettings,
    hilbert_basis,
    spectral_density,
    state_discrepancy_covariance,
    state_discrepancy_json,
)
from identification.synthetic import steps_profile, synthetic_log, write_synthetic_logs
from sma_casadi.data import write_csv
from sma_casadi.errors import InputError
from sma_casadi.parameters import Parameters

ROOT = Path(__file__).resolve().parent.parent
TRUTH = Parameters().replace(h0=50.0, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
START = TRUTH.replace(h0=44.0, mu_plus=72.0)


def _design(n, dt=0.01):
    t = np.arange(n) * dt
    return t, np.c_[np.ones(n), np.sin(2 * np.pi * t / (n * dt)), t - t.mean()]


@pytest.mark.parametrize("kernel", KERNELS)
def test_white_residuals_of_two_logs_give_back_the_fisher_covariance(kernel):
    """Two logs, an offset each and two shared sensitivities, white least-squares residuals."""
    rng = np.random.default_rng(7)
    n = 500
    t, shared = _design(n)
    zero, one = np.zeros((n, 1)), np.ones((n, 1))
    jac = np.vstack([np.c_[one, zero, shared[:, 1:]], np.c_[zero, one, shared[:, 1:]]])
    y = 0.5 * rng.standard_normal(2 * n)
    theta, *_ = np.linalg.lstsq(jac, y, rcond=None)
    r = y - jac @ theta
    fisher = float(r @ r) / (2 * n - 4) * np.linalg.inv(jac.T @ jac)
    res = discrepancy_covariance([("x", t, r[:n], jac[:n]), ("x", t, r[n:], jac[n:])],
                                 DiscrepancySettings(kernel=kernel))
    assert res.channels[0].s == 0.0 and not res.channels[0].significant
    for cov in (res.covariance, res.covariance_gls):
        ratio = np.sqrt(np.diag(cov) / np.diag(fisher))
        assert np.all(np.abs(ratio - 1.0) < 0.05), ratio


def test_white_least_squares_residuals_reml_reduces_to_fisher():
    rng = np.random.default_rng(11)
    t, jac = _design(800)
    y = jac @ [1.0, 0.3, -0.2] + 0.5 * rng.standard_normal(800)
    theta, *_ = np.linalg.lstsq(jac, y, rcond=None)
    r = y - jac @ theta
    fisher = float(r @ r) / (800 - 3) * np.linalg.inv(jac.T @ jac)
    res = discrepancy_covariance([("x", t, r, jac)], scales={"x": 2.0})
    ratio = np.sqrt(np.diag(res.covariance) / np.diag(fisher))
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    assert abs(res.channels[0].sigma - 2.0 * 0.5) < 0.05      # reported in channel units


def test_linear_model_with_a_smooth_discrepancy_fisher_undercovers_the_new_one_covers():
    """y = a + b·sin + c·t + δ + ε, δ a Matérn-3/2 draw 6× the noise: coverage of b, c."""
    rng = np.random.default_rng(2)
    n = 200
    t, jac = _design(n, dt=0.02)
    chol = np.linalg.cholesky(0.3 ** 2 * kernel_matrix(t, 0.4) + 1e-12 * np.eye(n))
    truth = np.array([1.0, 0.3, -0.2])
    hits = {"fisher": 0, "discrepancy": 0}
    trials = 0
    seeds = 16
    for _ in range(seeds):
        y = jac @ truth + chol @ rng.standard_normal(n) + 0.05 * rng.standard_normal(n)
        theta, *_ = np.linalg.lstsq(jac, y, rcond=None)
        r = y - jac @ theta
        fisher = float(r @ r) / (n - 3) * np.linalg.inv(jac.T @ jac)
        res = discrepancy_covariance([("x", t, r, jac)], DiscrepancySettings(lengths=8))
        for name, cov in (("fisher", fisher), ("discrepancy", res.covariance)):
            std = np.sqrt(np.diag(cov))[1:]
            hits[name] += int(np.sum(np.abs(theta[1:] - truth[1:]) < 1.96 * std))
        trials += 2
    assert hits["fisher"] / trials < 0.6
    assert hits["discrepancy"] / trials >= 0.8
    assert hits["discrepancy"] >= hits["fisher"] + 0.3 * trials


@pytest.fixture(scope="module")
def white_fit(tmp_path_factory):
    out = tmp_path_factory.mktemp("discrepancy_logs")
    logs = [str(p) for p in write_synthetic_logs(TRUTH, out, kinds=("steps", "prbs"), seed=3,
                                                 duration=5.0, dt=0.02)]
    return fit(logs, ["h0", "mu_plus"], base=START)


def test_fit_json_has_the_discrepancy_keys_finite(white_fit):
    doc = white_fit.to_json()
    for entry in doc["parameters"].values():
        for key in ("std_discrepancy", "std_discrepancy_gls"):
            assert entry[key] is not None and math.isfinite(entry[key]) and entry[key] > 0
        lo, hi = entry["ci95_discrepancy"]
        assert lo < entry["value"] < hi
        assert 0.5 < entry["std_discrepancy"] / entry["std"] < 3.0
    disc = doc["discrepancy"]
    assert disc["kernel"] == "matern32" and disc["restricted"] is True
    assert "Gaussian-process" in disc["assumes"]
    assert {c["channel"] for c in disc["channels"]} == {"temperature_C", "position_mm"}
    for c in disc["channels"]:
        assert all(math.isfinite(c[k]) and c[k] >= 0 for k in ("s", "length_s", "sigma"))
    text = white_fit.summary()
    assert "± discr." in text and "discrepancy position_mm: s" in text
    assert "± state" not in text and "state discrepancy" not in text


def test_the_exploratory_state_discrepancy_is_not_in_fit_json_and_white_residuals_give_fisher(
        white_fit):
    doc = white_fit.to_json()
    assert "discrepancy_state" not in doc
    assert white_fit.report._state_discrepancy is None       # neither fit() nor FIT.json asks
    for entry in doc["parameters"].values():
        assert "std_discrepancy_state" not in entry and "ci95_discrepancy_state" not in entry
    disc = white_fit.report.state_discrepancy                 # the exploratory Python API
    assert disc.coordinates == ("temperature_C", "martensite_fraction")
    assert "function of the model's temperature_C and martensite_fraction" in (
        state_discrepancy_json(disc)["assumes"])
    for c in disc.channels:
        assert not c.significant and c.s == 0.0 and c.basis == 256
        assert set(c.lengths) == {"temperature_C", "martensite_fraction"}
    ratio = white_fit.report.state_discrepancy_std / np.array(
        [white_fit.std[n] for n in white_fit.estimate])
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio          # no model error: Fisher


def test_a_smooth_lobe_the_model_lacks_widens_the_discrepancy_std(tmp_path):
    time, voltage = steps_profile(duration=8.0, dt=0.02)
    cols, comments = synthetic_log(TRUTH, time, voltage, seed=1, channels=("position_mm",))
    cols["position_mm"] = cols["position_mm"] + 0.3 * np.sin(2 * np.pi * time / 2.5)
    write_csv(tmp_path / "lobes.csv", cols, comments)
    result = fit([str(tmp_path / "lobes.csv")], ["h0", "mu_plus"], base=START)
    ch = result.report.discrepancy.channels[0]
    assert ch.s > 3 * ch.sigma and 0.1 < ch.length < 5.0
    for n in ("h0", "mu_plus"):
        assert result.std_discrepancy[n] > 2 * result.std[n]


@pytest.mark.parametrize("kwargs", [{"kernel": "rbf"}, {"max_block": 3}, {"lengths": 1},
                                    {"sweeps": 0}])
def test_bad_settings_are_one_line_input_errors(kwargs):
    with pytest.raises(InputError) as err:
        DiscrepancySettings(**kwargs)
    assert "\n" not in str(err.value) and str(next(iter(kwargs))) in str(err.value)


def test_kernel_matrix_rejects_a_bad_length_or_kind():
    with pytest.raises(InputError):
        kernel_matrix([0.0, 1.0], 0.0)
    with pytest.raises(InputError):
        kernel_matrix([0.0, 1.0], 1.0, "gauss")


@pytest.mark.parametrize("option, value, message", [
    ("--kernels", "gauss", "unknown kernel(s) gauss"),
    ("--cases", "model_error,drift", "unknown case(s) drift"),
    ("--state-variants", "fraction", "unknown state variant(s) fraction"),
])
def test_coverage_script_rejects_an_unknown_name(tmp_path, option, value, message):
    out = tmp_path / "cov.json"
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "coverage.py"),
                           option, value, "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and message in proc.stderr
    assert not out.exists()


# --- discrepancy as a function of a state coordinate (reduced-rank basis) -----------------

@pytest.mark.parametrize("kernel", KERNELS)
def test_hilbert_basis_reproduces_the_kernel_inside_the_domain(kernel):
    x = np.linspace(-1.0, 1.0, 101)
    phi, omega = hilbert_basis(x[:, None], 64, 2.0)
    approx = (phi * spectral_density(omega, [0.5], kernel)) @ phi.T
    exact = kernel_matrix(x, 0.5, kernel)
    inner = slice(10, 91)          # the Dirichlet boundary at ±L bends it near the edges
    assert np.max(np.abs(approx[inner, inner] - exact[inner, inner])) < 0.05


def test_two_coordinate_basis_is_the_product_of_one_coordinate_bases():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (50, 2))
    phi, omega = hilbert_basis(x, 6, 1.5)
    one, _ = hilbert_basis(x[:, :1], 6, 1.5)
    two, _ = hilbert_basis(x[:, 1:], 6, 1.5)
    assert phi.shape == (50, 36) and omega.shape == (36, 2)
    assert np.allclose(phi[:, 6 * 2 + 3], one[:, 2] * two[:, 3])


@pytest.mark.parametrize("coordinates", [("T",), ("T", "xi")])
def test_state_discrepancy_of_white_residuals_is_fisher(coordinates):
    rng = np.random.default_rng(5)
    n = 600
    t, jac = _design(n)
    state = np.c_[50 + 25 * np.sin(3 * t), 0.5 + 0.5 * np.cos(2 * t)][:, :len(coordinates)]
    y = jac @ [1.0, 0.3, -0.2] + 0.5 * rng.standard_normal(n)
    theta, *_ = np.linalg.lstsq(jac, y, rcond=None)
    r = y - jac @ theta
    fisher = float(r @ r) / (n - 3) * np.linalg.inv(jac.T @ jac)
    res = state_discrepancy_covariance([("x", state, r, jac)], coordinates, scales={"x": 2.0})
    ch = res.channels[0]
    assert ch.s == 0.0 and not ch.significant and set(ch.lengths) == set(coordinates)
    assert abs(ch.sigma - 1.0) < 0.1                      # 0.5 × scale 2, channel units
    ratio = np.sqrt(np.diag(res.covariance) / np.diag(fisher))
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio


def test_a_discrepancy_in_a_state_shared_by_two_logs_is_covered_where_fisher_is_not():
    """y = a_log + b·T + δ(T) + ε on two logs, δ one Matérn-3/2 draw in T per seed."""
    rng = np.random.default_rng(4)
    n = 300
    t = np.arange(n) * 0.02
    temps = [50 + 25 * np.sin(2 * np.pi * t / 6.0) ** 2 + 20 * (t / t[-1]),
             45 + 30 * np.abs(np.sin(2 * np.pi * t / 4.0))]
    grid = np.linspace(40.0, 95.0, 300)
    chol = np.linalg.cholesky(0.3 ** 2 * kernel_matrix(grid, 8.0) + 1e-10 * np.eye(300))
    zero, one = np.zeros(n), np.ones(n)
    jac = [np.c_[one, zero, (temps[0] - 60) / 20], np.c_[zero, one, (temps[1] - 60) / 20]]
    hits = {"fisher": 0, "state": 0}
    seeds = 16
    for _ in range(seeds):
        delta = chol @ rng.standard_normal(300)
        y = [j @ [1.0, 2.0, 0.5] + np.interp(x, grid, delta) + 0.05 * rng.standard_normal(n)
             for j, x in zip(jac, temps, strict=True)]
        big = np.vstack(jac)
        theta, *_ = np.linalg.lstsq(big, np.concatenate(y), rcond=None)
        r = np.concatenate(y) - big @ theta
        fisher = float(r @ r) / (2 * n - 3) * np.linalg.inv(big.T @ big)
        res = state_discrepancy_covariance([("x", temps[0], r[:n], jac[0]),
                                            ("x", temps[1], r[n:], jac[1])],
                                           ("temperature_C",))
        for name, cov in (("fisher", fisher), ("state", res.covariance)):
            hits[name] += int(abs(theta[2] - 0.5) < 1.96 * np.sqrt(cov[2, 2]))
    assert hits["fisher"] / seeds < 0.3          # measured 3 of 16
    assert hits["state"] / seeds >= 0.75         # measured 13 of 16


@pytest.mark.parametrize("kwargs", [{"kernel": "rbf"}, {"basis": 2}, {"boundary": 1.0},
                                    {"lengths": 2}, {"sweeps": 0}, {"test_level": 1.0}])
def test_bad_state_settings_are_one_line_input_errors(kwargs):
    with pytest.raises(InputError) as err:
        StateDiscrepancySettings(**kwargs)
    assert "\n" not in str(err.value) and str(next(iter(kwargs))) in str(err.value)


def test_state_columns_must_match_the_coordinates():
    with pytest.raises(InputError, match="2 state columns for 1 coordinates"):
        state_discrepancy_covariance([("x", np.zeros((5, 2)), np.ones(5), np.ones((5, 1)))],
                                     ("T",))

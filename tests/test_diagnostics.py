"""Residual diagnostics and the block-sandwich covariance: statistical checks on series
whose answer is known (white noise, AR(1))."""

from __future__ import annotations

import numpy as np

from identification.diagnostics import (
    block_sandwich_covariance,
    effective_sample_size,
    integrated_time,
    residual_diagnostics,
)


def ar1(n, phi, rng):
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0] / np.sqrt(1 - phi**2)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + e[k]
    return x * np.sqrt(1 - phi**2)   # unit variance


def test_white_noise_is_worth_its_samples_and_not_called_structured():
    rng = np.random.default_rng(3)
    r = rng.standard_normal(5000)
    assert 0.8 < integrated_time(r) < 1.25
    (diag,) = residual_diagnostics({("log", "position_mm"): r})
    assert not diag.structured and diag.effective_samples > 4000


def test_ar1_residuals_have_the_known_integrated_time_and_are_flagged():
    rng = np.random.default_rng(4)
    for phi in (0.5, 0.95):
        taus = [integrated_time(ar1(20000, phi, rng)) for _ in range(5)]
        truth = (1 + phi) / (1 - phi)
        assert abs(np.median(taus) - truth) < 0.2 * truth, (phi, taus)
    (diag,) = residual_diagnostics({("run", "position_mm"): ar1(3000, 0.95, rng)})
    assert diag.structured and diag.effective_samples < 300
    assert effective_sample_size(np.full(10, np.nan)) == 0.0


def test_the_block_sandwich_variance_of_a_mean_matches_monte_carlo_under_ar1():
    # Estimating a mean from AR(1) data: the Fisher variance 1/n is far too small,
    # the true one is τ/n; the sandwich must find it (within its sampling error).
    rng = np.random.default_rng(5)
    n, phi = 4000, 0.9
    truth = (1 + phi) / (1 - phi) / n
    estimates, sandwich = [], []
    for _ in range(60):
        y = ar1(n, phi, rng)
        estimates.append(y.mean())
        sandwich.append(block_sandwich_covariance([np.ones((n, 1))], [y - y.mean()])[0, 0])
    assert abs(np.var(estimates) - truth) < 0.4 * truth
    assert abs(np.median(sandwich) - truth) < 0.3 * truth, (np.median(sandwich), truth)
    fisher = 1 / n
    assert np.median(sandwich) > 10 * fisher


def test_blocks_from_several_logs_add_up():
    rng = np.random.default_rng(6)
    jac = [np.ones((2000, 1)), np.ones((2000, 1))]
    res = [rng.standard_normal(2000), rng.standard_normal(2000)]
    one = block_sandwich_covariance(jac, res)[0, 0]
    assert 0.7 < one * 4000 < 1.3

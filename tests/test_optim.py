"""Shared numerical kernels (sma_casadi.optim): the bounded LM step, λ update, GN hess_lag."""

from __future__ import annotations

import doctest

import casadi as ca
import numpy as np
import pytest

import sma_casadi.optim as optim
from sma_casadi.optim import STEP_VARIANTS, bounded_lm_step, gauss_newton_hessian, nielsen_damping


def test_doctests():
    assert doctest.testmod(optim).failed == 0


@pytest.mark.parametrize("variant", STEP_VARIANTS)
def test_step_is_least_squares_without_damping_and_predicts_the_linear_model(variant):
    rng = np.random.default_rng(5)
    jacobian, residual = rng.normal(size=(30, 4)), rng.normal(size=30)
    x, wide = rng.normal(size=4), np.full(4, 1e3)
    step = bounded_lm_step(jacobian, residual, x, -wide, wide, 0.0, variant=variant)
    np.testing.assert_allclose(step.step, np.linalg.lstsq(jacobian, -residual, rcond=None)[0],
                               rtol=1e-9)
    np.testing.assert_array_equal(step.point, x + step.step)
    linear = residual @ residual - np.sum((residual + jacobian @ step.step) ** 2)
    assert step.predicted == pytest.approx(linear, rel=1e-9)


@pytest.mark.parametrize("variant", STEP_VARIANTS)
def test_step_respects_bounds_and_held_variables(variant):
    rng = np.random.default_rng(6)
    jacobian, residual = rng.normal(size=(30, 4)), rng.normal(size=30)
    x, tight = np.zeros(4), np.full(4, 0.01)
    hold = np.array([False, True, False, False])
    step = bounded_lm_step(jacobian, residual, x, -tight, tight, 1e-3, hold=hold,
                           variant=variant)
    assert np.all(np.abs(step.point) <= 0.01) and step.step[1] == 0.0
    assert step.predicted > 0
    assert np.sum((residual + jacobian @ step.step) ** 2) < residual @ residual


def test_damping_shrinks_the_step_and_unknown_variant_is_rejected():
    rng = np.random.default_rng(7)
    jacobian, residual = rng.normal(size=(20, 3)), rng.normal(size=20)
    x, wide = np.zeros(3), np.full(3, 1e3)
    small, large = (np.linalg.norm(bounded_lm_step(jacobian, residual, x, -wide, wide, lam).step)
                    for lam in (1e-3, 1e3))
    assert large < 0.01 * small
    with pytest.raises(ValueError, match="variant"):
        bounded_lm_step(jacobian, residual, x, -wide, wide, 1.0, variant="trust-region")


def test_active_set_step_without_a_usable_model_is_zero():
    jacobian = np.array([[1e200, 0.0], [0.0, 1.0]])
    step = bounded_lm_step(jacobian, np.ones(2), np.zeros(2), -np.ones(2), np.ones(2), 1.0)
    assert np.all(step.step == 0) and step.predicted == 0.0


def test_nielsen_damping():
    assert nielsen_damping(3.0, 1.0) == 1.0  # a perfect model: λ / 3
    assert nielsen_damping(2.0, 0.5) == 2.0  # half the predicted reduction: λ kept
    assert nielsen_damping(2.0, 0.1) > 2.0   # a poor model: λ grows


@pytest.mark.parametrize("symbol", [ca.SX, ca.MX])
@pytest.mark.parametrize(("weight", "regularisation", "upper"),
                         [(1.0, 1e-8, False), (0.5, 0.0, True), (1 / 3, 0.0, True)])
def test_gauss_newton_hessian(symbol, weight, regularisation, upper):
    x, p = symbol.sym("x", 3), symbol.sym("p", 2)
    r = ca.vertcat(x[0] * x[1] - p[0], ca.sin(x[2]) + p[1] * x[0], x[1] ** 2, x[2] - x[0])
    hess = gauss_newton_hessian(x, ca.jacobian(r, x), parameters=p, n_constraints=2,
                                weight=weight, regularisation=regularisation, upper=upper)
    assert hess.name_in() == ["x", "p", "lam_f", "lam_g"]
    assert hess.name_out() == ["hess_gamma_x_x"]
    xv, pv, lam_f = np.array([0.3, -1.2, 0.7]), np.array([0.5, 2.0]), 0.8
    jacobian = np.asarray(ca.Function("j", [x, p], [ca.jacobian(r, x)])(xv, pv))
    expected = lam_f * (2 * weight * jacobian.T @ jacobian + regularisation * np.eye(3))
    got = np.asarray(ca.densify(hess(xv, pv, lam_f, [1.0, -1.0])))
    np.testing.assert_allclose(got, np.triu(expected) if upper else expected, rtol=1e-12)

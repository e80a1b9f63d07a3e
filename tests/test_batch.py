"""Batch closed loops (sma_casadi.batch): one call for many plants equals one run per plant."""

from dataclasses import replace

import numpy as np
import pytest

from sma_casadi.batch import BatchOptions, batch_metrics, monte_carlo_rows, run_closed_loop_batch
from sma_casadi.batchkernel import kernel_available
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.montecarlo import draw_plants, parse_spread
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller

NOISE = {"position_mm": 0.01, "temperature_C": 0.3}
SEEDS = [11, 12, 13]
#: 6.05 s at 10 ms: 605 samples, so chunks of 100 end with a partial one
SETTINGS = ClosedLoopSettings(duration=6.05)
needs_kernel = pytest.mark.skipif(not kernel_available(), reason="no C compiler with libmvec")


@pytest.fixture(scope="module")
def plants():
    return draw_plants(preset("paper"), parse_spread("h0=10%,mu_plus=2,sigma_plus=20%"), 3,
                       seed=4)


def one_at_a_time(controller, plants, settings, seeds=SEEDS):
    return [run_closed_loop(controller, plant, Sine(0.3), replace(settings, seed=seed))
            for plant, seed in zip(plants, seeds, strict=True)]


def assert_same(batch, single, atol=0.0):
    assert len(batch) == len(single)
    for b, s in zip(batch, single, strict=True):
        for name in ("position", "temperature", "voltage", "martensite_fraction", "current"):
            got, want = getattr(b, name), getattr(s, name)
            if atol == 0.0:
                np.testing.assert_array_equal(got, want, err_msg=name)
            else:
                np.testing.assert_allclose(got, want, rtol=0, atol=atol, err_msg=name)
        np.testing.assert_array_equal(b.time, s.time)
        np.testing.assert_array_equal(b.reference, s.reference)
        assert np.array_equal(b.inner_reference, s.inner_reference, equal_nan=True) or \
            np.allclose(b.inner_reference, s.inner_reference, rtol=0, atol=atol)
        assert b.metrics_window == s.metrics_window and b.controller == s.controller


@pytest.mark.parametrize("kind", ["pid", "cascade"])
@pytest.mark.parametrize("noise", [{}, NOISE], ids=["quiet", "noisy"])
def test_casadi_kernel_equals_run_closed_loop_bit_for_bit(plants, kind, noise):
    controller = default_controller(kind, preset("paper"))
    settings = replace(SETTINGS, noise=noise)
    batch = run_closed_loop_batch(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                                  options=BatchOptions(kernel="casadi"))
    assert_same(batch, one_at_a_time(controller, plants, settings))
    if noise:  # the seeds matter: plant 0 with plant 1's seed differs
        other = run_closed_loop(controller, plants[0], Sine(0.3), replace(settings, seed=12))
        assert not np.array_equal(batch[0].position, other.position)


def test_default_seed_is_the_settings_seed(plants):
    controller = default_controller("pid", preset("paper"))
    settings = replace(SETTINGS, noise=NOISE, seed=3)
    batch = run_closed_loop_batch(controller, plants[:2], Sine(0.3), settings,
                                  options=BatchOptions(kernel="casadi"))
    assert_same(batch, one_at_a_time(controller, plants[:2], settings, seeds=[3, 3]))


def test_chunk_size_and_thread_map_do_not_change_results(plants):
    controller = default_controller("cascade", preset("paper"))
    settings = replace(SETTINGS, noise=NOISE)
    reference = run_closed_loop_batch(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                                      options=BatchOptions(kernel="casadi", chunk=100))
    for options in (BatchOptions(kernel="casadi", chunk=37),
                    BatchOptions(kernel="casadi", chunk=100, parallelization="thread")):
        assert_same(run_closed_loop_batch(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                                          options=options), reference)


def test_jit_chunk_matches_interpreted(plants):
    controller = default_controller("pid", preset("paper"))
    settings = replace(SETTINGS, noise=NOISE, duration=1.0)
    options = BatchOptions(kernel="casadi", chunk=10)
    interpreted = run_closed_loop_batch(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                                        options=options)
    jit = run_closed_loop_batch(controller, plants, Sine(0.3), replace(settings, jit=True),
                                seeds=SEEDS, options=options)
    assert_same(jit, interpreted, atol=1e-12)


@needs_kernel
@pytest.mark.parametrize("kind", ["cascade", pytest.param("pid", marks=pytest.mark.slow)])
@pytest.mark.parametrize("noise", [{}, NOISE], ids=["quiet", "noisy"])
def test_simd_kernel_within_1e12_of_run_closed_loop(plants, kind, noise):
    controller = default_controller(kind, preset("paper"))
    settings = replace(SETTINGS, noise=noise)
    # chunk=20: the SIMD kernel takes 200 samples per call, so 605 samples span 4 calls
    batch = run_closed_loop_batch(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                                  options=BatchOptions(kernel="simd", chunk=20))
    assert_same(batch, one_at_a_time(controller, plants, settings), atol=1e-12)


@pytest.mark.parametrize("kernel", ["casadi", pytest.param("simd", marks=needs_kernel)])
def test_metrics_only_path_matches_full_results(plants, kernel):
    controller = default_controller("cascade", preset("paper"))
    settings = replace(SETTINGS, noise=NOISE)
    metrics = batch_metrics(controller, plants, Sine(0.3), settings, seeds=SEEDS,
                            options=BatchOptions(kernel=kernel, chunk=20))
    for got, run in zip(metrics, one_at_a_time(controller, plants, settings), strict=True):
        want = run.metrics
        assert got.max_temperature_C == pytest.approx(want.max_temperature_C, rel=1e-12)
        assert got.max_abs_error_mm == pytest.approx(want.max_abs_error_mm, rel=1e-12)
        assert got.rmse_mm == pytest.approx(want.rmse_mm, rel=1e-12)
        assert got.energy_J == pytest.approx(want.energy_J, rel=1e-12)


def test_monte_carlo_rows(plants):
    params = preset("paper")
    limits = ControllerLimits.for_parameters(params)
    settings = ClosedLoopSettings(duration=5.0)
    rows = monte_carlo_rows("pid", None, limits, plants, [0.2, 0.5], settings,
                            options=BatchOptions(kernel="casadi"), model_params=params)
    assert [(r["freq_hz"], r["plant"]) for r in rows] == [(f, j) for f in (0.2, 0.5)
                                                          for j in range(3)]
    assert set(rows[0]) == {"controller", "freq_hz", "plant", "rmse_mm", "max_abs_error_mm",
                            "max_temperature_C", "energy_J"}
    controller = default_controller("pid", params, limits)
    single = run_closed_loop(controller, plants[2], Sine(0.5), settings).metrics.to_dict()
    for key, value in single.items():
        assert rows[5][key] == pytest.approx(value, rel=1e-12)
    assert rows[0]["rmse_mm"] != rows[1]["rmse_mm"]  # the plants differ
    exact = monte_carlo_rows("pid", None, limits, plants, [0.5], settings,
                             options=BatchOptions(kernel="casadi"), model_params=params,
                             exact=True, block=2)
    assert exact[2] == {"controller": "pid", "freq_hz": 0.5, "plant": 2, **single}


def test_bad_input(plants):
    controller = default_controller("pid", preset("paper"))
    with pytest.raises(InputError, match="kernel"):
        BatchOptions(kernel="gpu")
    with pytest.raises(InputError, match="chunk"):
        BatchOptions(chunk=0)
    with pytest.raises(InputError, match="parallelization"):
        BatchOptions(parallelization="mpi")
    with pytest.raises(InputError, match="seeds"):
        run_closed_loop_batch(controller, plants, Sine(0.3), SETTINGS, seeds=[1])
    with pytest.raises(InputError, match="at least one plant"):
        run_closed_loop_batch(controller, [], Sine(0.3), SETTINGS)
    with pytest.raises(InputError, match="symbolic"):
        run_closed_loop_batch(object(), plants, Sine(0.3), SETTINGS)
    with pytest.raises(InputError, match="vmax"):
        monte_carlo_rows("pid", None, ControllerLimits(vmax=5000.0), plants, [0.2],
                         SETTINGS)

"""Plant plug-ins: the model as a plant, sensor wrappers, one-line errors of bad plug-ins."""

from __future__ import annotations

import functools
import pickle
import textwrap

import numpy as np
import pytest

from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.errors import InputError
from sma_casadi.parameters import preset
from sma_casadi.plants import (
    CheckedPlant,
    Delayed,
    ModelPlant,
    Noisy,
    Plant,
    PlantError,
    Quantised,
    ThermalExpansion,
    compose,
    layer,
    load_plant,
    model_plant,
    run_with_plant,
)
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller

PARAMS = preset("paper")
REFERENCE = Sine(0.2)


@pytest.fixture(scope="module")
def cascade():
    return default_controller("cascade", PARAMS)


@pytest.fixture(scope="module")
def nominal(cascade):
    return run_with_plant(cascade, model_plant(PARAMS), REFERENCE, 0.01, duration=10)


def test_model_plant_reproduces_run_closed_loop(cascade, nominal):
    # Same plant function (SMAModel.discrete_step with the default substeps) and the
    # same controller step function; run_closed_loop evaluates both inside one
    # mapaccum, run_with_plant from Python. Measured: identical to the last bit;
    # the tolerance leaves room for CasADi's CSE reordering a sum.
    reference = run_closed_loop(cascade, PARAMS, REFERENCE, ClosedLoopSettings(duration=10))
    np.testing.assert_allclose(nominal.position, reference.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nominal.temperature, reference.temperature, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nominal.voltage, reference.voltage, rtol=0, atol=1e-9)
    assert nominal.metrics.rmse_mm == pytest.approx(reference.metrics.rmse_mm, abs=1e-9)
    # The energy differs slightly (measured 0.05 %): the plant reports the current
    # at the end of each sample, run_closed_loop uses the one at its start.
    assert nominal.metrics.energy_J == pytest.approx(reference.metrics.energy_J, rel=2e-3)


def test_exact_switch_differs_by_a_small_amount(cascade, nominal):
    exact = run_with_plant(cascade, model_plant(PARAMS, switch="exact"), REFERENCE, 0.01,
                           duration=10)
    difference = np.max(np.abs(exact.position - nominal.position))
    # Measured 1.1e-4 mm: the tanh switch's bias lives where |Ṫ| ≲ 0.01 °C/s.
    assert 1e-7 < difference < 1e-3
    assert exact.metrics.rmse_mm == pytest.approx(nominal.metrics.rmse_mm, abs=1e-4)


def test_one_sample_delay_stays_stable(cascade, nominal):
    run = run_with_plant(cascade, compose(model_plant(PARAMS), layer(Delayed, samples=1)),
                         REFERENCE, 0.01, duration=30)
    period = int(REFERENCE.period / 0.01)
    rmse = [np.sqrt(np.mean(run.error[k * period:(k + 1) * period] ** 2)) for k in (4, 5)]
    assert rmse[1] == pytest.approx(rmse[0], rel=0.01)  # periodic, not growing
    assert run.metrics.rmse_mm < 1.1 * nominal.metrics.rmse_mm  # measured 0.54 vs 0.53 mm
    assert run.metrics.max_temperature_C < cascade.limits.tmax


class _Ramp:
    """A fake plant: position = number of steps, temperature fixed."""

    def __init__(self, sample_time=0.01):
        self.k = 0
        self.voltages = []

    def reset(self):
        self.k = 0
        return {"position_mm": 0.0, "temperature_C": 30.0, "current_A": 0.0}

    def step(self, voltage_V):
        self.k += 1
        self.voltages.append(voltage_V)
        return {"position_mm": float(self.k), "temperature_C": 30.0, "current_A": 0.1}


def test_wrappers():
    assert isinstance(_Ramp(), Plant)
    delayed = Delayed(_Ramp(), 2)
    assert delayed.reset()["position_mm"] == 0.0
    assert [delayed.step(1.0)["position_mm"] for _ in range(4)] == [0.0, 0.0, 1.0, 2.0]

    noisy = Noisy(_Ramp(), {"position_mm": 0.01}, seed=3)
    first = [noisy.reset()] + [noisy.step(1.0) for _ in range(200)]
    again = [noisy.reset()] + [noisy.step(1.0) for _ in range(200)]
    assert first == again  # reseeded at reset
    error = np.array([m["position_mm"] - k for k, m in enumerate(first)])
    assert 0.008 < np.std(error) < 0.012
    assert all(m["temperature_C"] == 30.0 for m in first)

    quantised = Quantised(Noisy(_Ramp(), {"position_mm": 0.3}, seed=1), {"position_mm": 0.25})
    quantised.reset()
    values = [quantised.step(1.0)["position_mm"] for _ in range(20)]
    assert all(v / 0.25 == round(v / 0.25) for v in values)

    expanded = ThermalExpansion(_Ramp(), coefficient=1e-5, length=0.1, ambient=20.0)
    assert expanded.reset()["position_mm"] == pytest.approx(-1e3 * 1e-5 * 0.1 * 10.0)

    with pytest.raises(InputError):
        Delayed(_Ramp(), -1)
    with pytest.raises(InputError):
        Noisy(_Ramp(), {"position_mm": -1.0})


@pytest.mark.parametrize("wrapper, option", [(Noisy, "noise"), (Quantised, "quantisation")])
def test_noise_and_quantisation_refuse_keys_that_are_not_measurements(wrapper, option):
    # A misspelled key used to add no noise (round nothing) without a word.
    with pytest.raises(InputError, match=rf"^{option}: key 'postion_mm' is not a measurement "
                       r"name \(did you mean position_mm\?\); expected position_mm, "):
        wrapper(_Ramp(), {"postion_mm": 0.01})
    with pytest.raises(InputError, match="key 3 is not a measurement name; expected"):
        wrapper(_Ramp(), {3: 0.01})
    with pytest.raises(InputError, match="must be a finite number"):
        wrapper(_Ramp(), {"position_mm": True})


@pytest.mark.parametrize("sample_time", [0, -0.01, float("nan")])
def test_plants_refuse_a_sample_time_that_is_not_positive(sample_time):
    from sma_casadi.plants import PreisachPlant

    with pytest.raises(ValueError, match=r"^ModelPlant: sample time must be positive"):
        ModelPlant(PARAMS, sample_time)
    with pytest.raises(ValueError, match=r"^PreisachPlant: sample time must be positive"):
        PreisachPlant(PARAMS, sample_time, hysterons=16)


def _no_plant(sample_time):
    raise AssertionError("the plant is not made for a refused run")


@pytest.mark.parametrize("sample_time", [0, -0.01])
def test_run_with_plant_refuses_a_sample_time_that_is_not_positive(sample_time):
    # 0 was a ZeroDivisionError, -0.01 "duration 1 s is shorter than one sample".
    with pytest.raises(InputError, match=r"^run_with_plant: sample time must be positive"):
        run_with_plant(_Hold(), _no_plant, REFERENCE, sample_time, duration=1.0, vmax=5.0)


def test_run_with_plant_refuses_a_period_the_controller_was_not_built_for(cascade):
    # A cascade built for 10 ms run at 20 ms tracked silently worse (3.21 mm RMSE).
    with pytest.raises(InputError, match=r"^run_with_plant: sample_time 0.02 s, but the "
                       r"controller was built for limits.sample_time 0.01 s"):
        run_with_plant(cascade, _no_plant, REFERENCE, 0.02, duration=1.0)
    run = run_with_plant(cascade, model_plant(PARAMS), REFERENCE, 0.01 * (1 + 1e-12),
                         duration=0.05)
    assert len(run.time) == 5


def test_voltage_is_clipped_and_factories_pickle(cascade):
    class Bang:
        def reset(self, sample, time):
            pass

        def step(self, time, sample, preview):
            return 100.0 if sample["position_mm"] < 2 else -5.0

    plant = _Ramp()
    run = run_with_plant(Bang(), lambda ts: plant, REFERENCE, 0.01, duration=0.05, vmax=8.0)
    assert plant.voltages == [8.0, 8.0, 0.0, 0.0, 0.0]
    assert list(run.position) == [0.0, 1.0, 2.0, 3.0, 4.0]
    factory = compose(model_plant(PARAMS, switch="exact"), layer(Delayed, samples=1),
                      functools.partial(Noisy, std={"position_mm": 0.01}, seed=2))
    copy = pickle.loads(pickle.dumps(factory))
    a, b = factory(0.01), copy(0.01)
    assert a.reset() == b.reset() and a.step(3.0) == b.step(3.0)


PLUGINS = {
    "good": "return Good()",
    "raises": "return Raises()",
    "nan": "return NaN()",
    "missing": "return Missing()",
    "notdict": "return NotDict()",
    "nostep": "return object()",
    "badfactory": "raise RuntimeError('no rig\\nconnected')",
}


@pytest.fixture
def plugin_file(tmp_path):
    body = textwrap.dedent("""
        import math

        class Good:
            def reset(self):
                return {"position_mm": 0.0, "temperature_C": 25.0}
            def step(self, voltage_V):
                return {"position_mm": 0.1 * voltage_V, "temperature_C": 25.0}

        class Raises(Good):
            def step(self, voltage_V):
                raise OSError("serial port\\nclosed")

        class NaN(Good):
            def step(self, voltage_V):
                return {"position_mm": math.nan, "temperature_C": 25.0}

        class Missing(Good):
            def step(self, voltage_V):
                return {"position_mm": 1.0}

        class NotDict(Good):
            def step(self, voltage_V):
                return [1.0, 2.0]

        NOT_CALLABLE = 3
    """)
    for name, line in PLUGINS.items():
        body += f"\ndef {name}(sample_time):\n    {line}\n"
    path = tmp_path / "rig.py"
    path.write_text(body)
    return path


class _Hold:
    limits = None

    def reset(self, sample, time):
        pass

    def step(self, time, sample, preview):
        return 2.0


@pytest.mark.parametrize("factory, message", [
    ("raises", r"sample 1: step\(2\) raised OSError: serial port closed"),
    ("nan", r"sample 1: 'position_mm' is nan \(not finite\)"),
    ("missing", r"sample 1: step\(2\) returned no 'temperature_C'"),
    ("notdict", r"sample 1: step\(2\) returned a list"),
    ("nostep", r"plant \(type object\) has no reset\(\) and no step\(\)"),
    ("badfactory", r"the factory raised RuntimeError: no rig connected"),
])
def test_bad_plugin_is_one_plant_error(plugin_file, factory, message):
    spec = f"{plugin_file}:{factory}"
    with pytest.raises(PlantError, match=message) as err:
        run_with_plant(_Hold(), load_plant(spec, required=("position_mm", "temperature_C")),
                       REFERENCE, 0.01, duration=0.05, vmax=5.0)
    assert "\n" not in str(err.value) and str(err.value).startswith(f"plant {spec}:")


def test_good_plugin_and_bad_specs(plugin_file, tmp_path):
    factory = load_plant(f"{plugin_file}:good")
    run = run_with_plant(_Hold(), pickle.loads(pickle.dumps(factory)), REFERENCE, 0.01,
                         duration=0.05, vmax=5.0)
    assert list(run.position) == [0.0, 0.2, 0.2, 0.2, 0.2]
    assert np.all(np.isnan(run.current))  # the plug-in reports no current
    assert isinstance(load_plant("sma_casadi.plants:ModelPlant"), object)
    for spec, message in [
        ("rig.py", "expected FILE.py:FACTORY"),
        (f"{tmp_path}/none.py:make", "no file"),
        ("no_such_package.rig:make", "no module no_such_package"),
        (f"{plugin_file}:absent", "has no absent"),
        (f"{plugin_file}:NOT_CALLABLE", "is a int, not a callable"),
    ]:
        with pytest.raises(InputError, match=message) as err:
            load_plant(spec)
        assert "\n" not in str(err.value)


def test_checked_plant_passes_good_measurements():
    checked = CheckedPlant(ModelPlant(PARAMS, 0.01), "model")
    first = checked.reset()
    assert set(first) == {"position_mm", "temperature_C", "current_A"}
    assert checked.step(5.0)["current_A"] > 0


class _Reports:
    def __init__(self, value):
        self.value = value

    def reset(self):
        return {"position_mm": 0.0}

    def step(self, voltage_V):
        return {"position_mm": self.value}


@pytest.mark.parametrize("value", ["3.2", True, np.bool_(False), b"1", None])
def test_checked_plant_refuses_text_and_bools_float_would_take(value):
    checked = CheckedPlant(_Reports(value), "rig.py:make")
    checked.reset()
    with pytest.raises(PlantError) as err:
        checked.step(1.0)
    assert str(err.value) == (f"plant rig.py:make: sample 1: 'position_mm' is {value!r}, "
                              "not a number")


@pytest.mark.parametrize("value", [3, 3.2, np.float32(3.2), np.int64(3), np.array(3.2)])
def test_checked_plant_takes_numbers_as_floats(value):
    checked = CheckedPlant(_Reports(value), "rig")
    checked.reset()
    measured = checked.step(1.0)["position_mm"]
    assert type(measured) is float and measured == float(value)


def test_an_edited_plug_in_module_is_reloaded_and_fingerprinted_anew(tmp_path, monkeypatch):
    import os
    import sys

    from sma_casadi.plants import load_plant

    monkeypatch.syspath_prepend(str(tmp_path))
    module = tmp_path / "edited_rig_module.py"
    body = ("class P:\n    def __init__(self, t):\n        pass\n    def reset(self):\n"
            "        return {'position_mm': VALUE, 'temperature_C': 25.0}\n"
            "    def step(self, v):\n        return self.reset()\n\n"
            "def make(sample_time):\n    return P(sample_time)\n")
    module.write_text("VALUE = 1.0\n" + body)
    first = load_plant("edited_rig_module:make")
    assert first(0.01).reset()["position_mm"] == 1.0
    module.write_text("VALUE = 2.0\n" + body)
    os.utime(module, (1e9, 2e9))   # a new mtime: the import system's cache sees the edit
    second = load_plant("edited_rig_module:make")
    assert second.fingerprint != first.fingerprint
    assert second(0.01).reset()["position_mm"] == 2.0
    sys.modules.pop("edited_rig_module", None)

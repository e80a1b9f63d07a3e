"""Interop: DataFrames in and out, python-control and do-mpc adapters (optional libraries)."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from identification import load_logs
from sma_casadi import (
    ColumnWarning,
    DataError,
    ExperimentLog,
    SMAModel,
    preset,
    read_log,
    simulate,
)
from sma_casadi.bench import BenchResult, BenchRow, BenchSettings
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import KNOWN_COLUMNS
from sma_casadi.estimator import estimate_signals
from sma_casadi.frames import optional_import
from sma_casadi.interop import linearize, log_from_dataframe, operating_point, to_control
from sma_casadi.interop.python_control import BranchModel
from sma_casadi.model import OUTPUT_NAMES, ModelSettings
from sma_casadi.reference import Sine
from sma_casadi.simulator import step_profile
from sma_casadi.tuning_rules import default_controller

PAPER = preset("paper")


def test_core_imports_no_optional_library():
    code = ("import sys, sma_casadi, sma_casadi.interop, sma_casadi.frames, identification; "
            "bad = [m for m in ('pandas', 'control', 'do_mpc') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("module", ["pandas", "control", "do_mpc"])
def test_missing_library_is_one_line_naming_the_extra(monkeypatch, module):
    monkeypatch.setitem(sys.modules, module, None)      # makes the import fail
    with pytest.raises(ImportError) as err:
        optional_import(module, "feature()")
    assert str(err.value) == f"feature() needs {module}: pip install sma-casadi[interop]"


def test_adapters_without_their_library(monkeypatch):
    from sma_casadi.interop import to_dompc_model

    for module, call in [("control", lambda: to_control(PAPER, 0.01)),
                         ("do_mpc", lambda: to_dompc_model(PAPER)),
                         ("pandas", lambda: simulate(PAPER, [0, 1], [0, 0]).to_dataframe())]:
        monkeypatch.setitem(sys.modules, module, None)
        with pytest.raises(ImportError, match=r"sma-casadi\[interop\]"):
            call()


@pytest.mark.parametrize("module", ["sma_casadi.frames", "sma_casadi.interop.dataframes",
                                    "sma_casadi.interop.python_control",
                                    "sma_casadi.interop.dompc"])
def test_numpydoc_complete(module):
    from test_docs import gaps

    assert gaps(module) == []


# ----------------------------------------------------------------- DataFrames in
pd = pytest.importorskip("pandas")

CSV = ("# rig: bench 2\n"
       "time_s,voltage_V,temperature_C,position_mm,notes\n"
       "0.0,0,26.0,0.0,start\n"
       "0.01,5,,0.1,\n"
       "0.05,5,30.5,,late sample\n"
       "0.3,0,41.0,2.0,x\n")


def _same_log(a: ExperimentLog, b: ExperimentLog):
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a.voltage, b.voltage)
    assert list(a.channels) == list(b.channels)
    for name in a.channels:
        np.testing.assert_array_equal(a.channels[name], b.channels[name])
    assert a.meta == b.meta and a.ignored_columns == b.ignored_columns


def test_dataframe_gives_the_csv_readers_log(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text(CSV)
    frame = pd.read_csv(path, comment="#")
    frame.attrs["rig"] = "bench 2"
    with pytest.warns(ColumnWarning) as caught:     # its "notes" column, from both readers
        log = log_from_dataframe(frame, name="log")
        _same_log(log, read_log(path))
    assert [str(w.message).split(": ", 1)[1] for w in caught] == [
        "ignored column(s) notes; known: " + ", ".join(KNOWN_COLUMNS)] * 2
    assert log.name == "log"
    warnings.simplefilter("ignore", ColumnWarning)
    # the classmethod, read_log and fit's loader take DataFrames too
    _same_log(ExperimentLog.from_dataframe(frame), log)
    _same_log(read_log(frame), log)
    loaded = load_logs(frame)
    assert len(loaded) == 1
    _same_log(loaded[0], log)
    assert loaded[0].name == "dataframe"


def test_time_index_pd_na_and_duty_supply_from_attrs():
    frame = pd.DataFrame({"time_s": [0.0, 1.0, 2.0], "duty": [0.0, 0.25, 1.0],
                          "current_A": pd.array([None, 0.1, 0.2], dtype="Float64")})
    frame = frame.set_index("time_s")
    frame.attrs["supply_V"] = 24
    log = log_from_dataframe(frame)
    np.testing.assert_allclose(log.voltage, [0.0, 12.0, 24.0])
    assert math.isnan(log.channels["current_A"][0]) and log.channels["current_A"][2] == 0.2
    np.testing.assert_allclose(log_from_dataframe(frame, supply=10.0).voltage, [0, 5, 10])


# (csv text, DataFrame, expected message after the "where" part, row in the CSV, column)
BAD = [
    ("voltage_V\n1\n", pd.DataFrame({"voltage_V": [1.0]}),
     "required column missing (header has: voltage_V)", "time_s"),
    ("time_s\n0\n", pd.DataFrame({"time_s": [0.0]}),
     "required column missing (or give duty with a supply)", "voltage_V"),
    ("time_s,voltage_V\n0,1\n1,abc\n", pd.DataFrame({"time_s": [0.0, 1.0],
                                                     "voltage_V": [1, "abc"]}),
     "'abc' is not a number", "voltage_V"),
    ("time_s,voltage_V\n0,1\n0,2\n", pd.DataFrame({"time_s": [0.0, 0.0],
                                                   "voltage_V": [1.0, 2.0]}),
     "time must be strictly increasing (0.0 after 0.0)", "time_s"),
    ("time_s,voltage_V\n0,1\n1,\n", pd.DataFrame({"time_s": [0.0, 1.0],
                                                  "voltage_V": [1.0, None]}),
     "the input is required in every row", "voltage_V"),
    ("time_s,voltage_V\n0,1\n,2\n", pd.DataFrame({"time_s": [0.0, np.nan],
                                                  "voltage_V": [1.0, 2.0]}),
     "time is missing or NaN", "time_s"),
    ("time_s,voltage_V\n0,1\n1,inf\n", pd.DataFrame({"time_s": [0.0, 1.0],
                                                     "voltage_V": [1.0, np.inf]}),
     "'inf' is not a finite number", "voltage_V"),
    ("time_s,duty\n0,0.5\n1,1.5\n", pd.DataFrame({"time_s": [0.0, 1.0], "duty": [0.5, 1.5]}),
     "duty 1.5 outside [0, 1]", "duty"),
    ("time_s,voltage_V,voltage_V\n0,1,1\n",
     pd.DataFrame([[0.0, 1.0, 1.0]], columns=["time_s", "voltage_V", "voltage_V"]),
     "column appears twice", "voltage_V"),
    ("time_s,voltage_V\n", pd.DataFrame({"time_s": [], "voltage_V": []}),
     "header only: no data rows", None),
]


@pytest.mark.parametrize(("text", "frame", "message", "column"), BAD)
def test_dataframe_errors_are_the_csv_readers(tmp_path, text, frame, message, column):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError) as from_csv:
        read_log(path)
    with pytest.raises(DataError) as from_frame:
        log_from_dataframe(frame, name="rig")
    csv_message, frame_message = str(from_csv.value), str(from_frame.value)
    assert message in csv_message and message in frame_message
    # the same text after the location; the frame names its source and column too
    assert csv_message.split(": ", 1)[1] == frame_message.split(": ", 1)[1]
    assert frame_message.startswith("rig")
    if column is not None:
        assert f"column {column}" in csv_message and f"column {column}" in frame_message


def test_dataframe_errors_name_attrs_and_the_supply_argument_not_comment_lines():
    duty = pd.DataFrame({"time_s": [0.0, 1.0], "duty": [0.5, 1.0]})
    with pytest.raises(DataError) as err:
        log_from_dataframe(duty, name="rig")
    assert str(err.value) == ("rig, column duty: duty given but no supply voltage: set "
                              "frame.attrs['supply_V'] = 24 or pass supply=24")
    duty.attrs["supply_V"] = "24 V"
    with pytest.raises(DataError, match=r"^rig: attrs\['supply_V'\] '24 V': expected a "
                       r"positive finite number \[V\]$"):
        log_from_dataframe(duty, name="rig")
    both = pd.DataFrame({"time_s": [0.0], "voltage_V": [1.0], "duty": [0.5]})
    with pytest.raises(DataError, match=r"so the supply \(supply=\) would be unused"):
        log_from_dataframe(both, supply=12.0)
    cold = pd.DataFrame({"time_s": [0.0], "voltage_V": [1.0], "position_mm": [0.0]})
    cold.attrs["initial_temperature_C"] = "warm"
    with pytest.raises(DataError, match=r"^dataframe: attrs\['initial_temperature_C'\] "
                       r"'warm' is not a temperature"):
        log_from_dataframe(cold)


def test_dataframe_misspelled_column_is_warned_by_every_reader():
    # from_dataframe, read_log and the fit's loader silently dropped it.
    frame = pd.DataFrame({"time_s": [0.0, 1.0], "voltage_V": [0.0, 5.0],
                          "temperature_C": [25.0, 30.0], "postion_mm": [0.0, 0.2]})
    expected = ("rig: ignored column(s) postion_mm (did you mean position_mm?); known: "
                "time_s, voltage_V")
    frame.attrs["name"] = "rig"
    for read in (lambda: ExperimentLog.from_dataframe(frame), lambda: log_from_dataframe(frame),
                 lambda: read_log(frame), lambda: load_logs([frame])):   # load_logs: fit's
        with pytest.warns(ColumnWarning) as caught:
            read()
        assert len(caught) == 1 and str(caught[0].message).startswith(expected)


def test_dataframe_rows_are_named_by_index_label():
    frame = pd.DataFrame({"time_s": [0.0, 1.0, 0.5], "voltage_V": [1.0, 1.0, 1.0]},
                         index=[10, 20, 30])
    with pytest.raises(DataError, match=r"^dataframe, row 30, column time_s: time must be"):
        log_from_dataframe(frame)


def test_not_a_dataframe():
    with pytest.raises(Exception, match="expected a pandas DataFrame"):
        log_from_dataframe({"time_s": [0.0]})


# ----------------------------------------------------------------- DataFrames out
def test_simulation_round_trip_through_a_dataframe():
    time, voltage = step_profile([(0.0, 0.0), (0.1, 5.0)], 1.0, 0.01)
    sim = simulate(PAPER, time, voltage)
    frame = sim.to_dataframe()
    assert list(frame.columns) == list(sim.columns())
    log = log_from_dataframe(frame)
    np.testing.assert_array_equal(log.channels["position_mm"], sim.position)
    assert log.ignored_columns == []           # martensite_fraction is a known column


def test_closed_loop_and_estimation_frames():
    limits = ControllerLimits(ambient_temperature=PAPER.ambient_temperature)
    run = run_closed_loop(default_controller("pid", PAPER, limits), PAPER, Sine(0.2),
                          ClosedLoopSettings(duration=0.5))
    frame = run.to_dataframe()
    assert list(frame.columns) == list(run.columns())
    np.testing.assert_array_equal(frame["position_mm"], run.position)
    sim = simulate(PAPER, run.time, run.voltage)
    est = estimate_signals(PAPER, sim.time, sim.voltage, sim.current)
    frame = est.to_dataframe()
    assert list(frame.columns) == list(est.columns())
    assert "position_mm" in frame and len(frame) == len(sim.time)


def test_bench_rows_frame():
    row = BenchRow(controller="pid", freq_hz=0.1, rmse_mm=0.2, max_abs_error_mm=0.5,
                   max_temperature_C=80.0, energy_J=1.0,
                   solve_time_ms={"median": 0.1, "p99": 0.2, "max": 0.3})
    frame = BenchResult(settings=BenchSettings(), rows=[row, row], runs={}).to_dataframe()
    assert len(frame) == 2
    assert frame.loc[0, "solve_time_p99_ms"] == 0.2 and frame.loc[1, "rmse_mm"] == 0.2
    assert "solve_time_ms" not in frame


# ----------------------------------------------------------------- python-control
ct = pytest.importorskip("control")


def test_to_control_matches_simulate():
    dt = 0.02
    time, voltage = step_profile([(0.0, 0.0), (0.1, 6.0), (1.5, 0.0)], 3.0, dt)
    system = to_control(PAPER, dt)
    assert system.isdtime() and system.dt == dt
    assert system.input_labels == ["voltage_V"]
    assert system.state_labels == ["temperature_C", "martensite_fraction"]
    assert system.output_labels == ["position_mm", "temperature_C", "resistance_ohm"]
    response = ct.input_output_response(system, time, voltage,
                                        X0=SMAModel().initial_state(PAPER))
    sim = simulate(PAPER, time, voltage)
    assert np.max(sim.position) > 7.0           # went through the whole transformation
    # the same RK4 steps, composed symbolically instead of by mapaccum (1e-14 measured)
    np.testing.assert_allclose(response.outputs[0], sim.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(response.outputs[1], sim.temperature, rtol=0, atol=1e-11)
    np.testing.assert_allclose(response.outputs[2], sim.resistance, rtol=0, atol=1e-11)
    np.testing.assert_allclose(response.states[1], sim.martensite_fraction, rtol=0,
                               atol=1e-13)


@pytest.mark.parametrize("inside", [0.0, 0.05])
@pytest.mark.parametrize("branch", ["heating", "cooling"])
def test_linearisation_matches_finite_differences(branch, inside):
    dt = 0.02
    state, voltage = operating_point(PAPER, 4.0, branch)
    # an equilibrium: no temperature change over a sample at that voltage
    x_next = SMAModel().discrete_step(dt)(state, voltage, PAPER.to_vector())
    assert abs(float(x_next[0]) - state[0]) < 1e-9
    # on the major curve (inside = 0) or into the band, towards the other curve
    state = [state[0], state[1] + (-inside if branch == "heating" else inside)]
    lin = linearize(PAPER, dt, state, voltage, branch)
    assert lin.dt == dt and lin.state_labels == ["temperature_C", "martensite_fraction"]
    weight = 1.0 if branch == "heating" else 0.0
    step = BranchModel(weight, ModelSettings(project_to_band=False)).discrete_step(dt)
    theta = PAPER.to_vector()

    def f(x, v):
        return np.asarray(step(x, v, theta), dtype=float).ravel()

    a = np.empty((2, 2))
    for j, h in enumerate((1e-5, 1e-7)):
        dx = np.zeros(2)
        dx[j] = h
        a[:, j] = (f(np.add(state, dx), voltage) - f(np.subtract(state, dx), voltage)) / (2 * h)
    b = (f(state, voltage + 1e-5) - f(state, voltage - 1e-5)) / 2e-5
    # On a major curve the band's clamp has a kink (times Ṫ ≈ 0): the central
    # difference is then off by O(h), 1e-8 measured; inside the band it is smooth.
    atol = 1e-7 if inside == 0 else 1e-10
    np.testing.assert_allclose(lin.A, a, rtol=1e-7, atol=atol)
    np.testing.assert_allclose(lin.B.ravel(), b, rtol=1e-7, atol=atol)
    assert lin.C[0, 1] == pytest.approx(-1e3 * PAPER.stroke)      # position = stroke (1 − ξ)
    assert lin.C[1, 0] == 1.0 and np.all(lin.D == 0)


def test_branches_differ_and_bad_branch():
    state, voltage = operating_point(PAPER, 4.0, "heating")
    heating = linearize(PAPER, 0.02, state, voltage, "heating")
    cooling = linearize(PAPER, 0.02, state, voltage, "cooling")
    assert not np.allclose(heating.A, cooling.A)
    with pytest.raises(ValueError, match="branch"):
        linearize(PAPER, 0.02, state, voltage, "sideways")
    with pytest.raises(ValueError, match="position"):
        operating_point(PAPER, 9.0)


@pytest.mark.parametrize("sample_time", [0, 0.0, -0.01, math.nan, math.inf, "0.01", True])
def test_to_control_and_linearize_refuse_a_sample_time_that_is_not_positive(sample_time):
    # python-control reads dt=0 as continuous time, and raises its own errors for the rest.
    state, voltage = operating_point(PAPER, 4.0, "heating")
    with pytest.raises(ValueError, match=r"^to_control: sample time must be positive"):
        to_control(PAPER, sample_time)
    with pytest.raises(ValueError, match=r"^linearize: sample time must be positive"):
        linearize(PAPER, sample_time, state, voltage)


# ----------------------------------------------------------------- do-mpc
def test_dompc_simulator_matches_simulate():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        do_mpc = pytest.importorskip("do_mpc")
    from sma_casadi.interop import to_dompc_model

    dt = 0.02
    time, voltage = step_profile([(0.0, 0.0), (0.1, 6.0), (1.5, 0.0)], 3.0, dt)
    model = to_dompc_model(PAPER)
    assert model.x.keys()[:2] == ["temperature_C", "martensite_fraction"]
    assert "voltage_V" in model.u.keys() and "position_mm" in model.aux.keys()
    simulator = do_mpc.simulator.Simulator(model)
    simulator.set_param(t_step=dt)
    simulator.setup()
    simulator.x0 = np.array(SMAModel().initial_state(PAPER))
    states = [np.asarray(SMAModel().initial_state(PAPER))]
    for v in voltage[:-1]:
        states.append(np.asarray(simulator.make_step(np.array([[v]]))).ravel())
    states = np.array(states)
    sim = simulate(PAPER, time, voltage)
    position = 1e3 * PAPER.stroke * (1 - states[:, 1])
    np.testing.assert_allclose(simulator.data["_aux", "position_mm"].ravel(), position[:-1],
                               rtol=0, atol=1e-12)
    # CVODES on the ODE vs RK4 at 1 ms with the band projection: 2.2e-7 mm measured on
    # this profile, 7e-6 mm the worst over 4.5–24 V steps; a wrong term shows at > 1e-2 mm.
    assert np.max(np.abs(position - sim.position)) < 1e-5
    assert np.max(np.abs(states[:, 0] - sim.temperature)) < 1e-4


def test_operating_point_honours_thermal_expansion_and_the_load():
    wire = PAPER.replace(thermal_expansion=1e-5, bias_force=2.0, clausius_clapeyron=1e-7)
    state, voltage = operating_point(wire, 4.0, "heating")
    plain, _ = operating_point(PAPER, 4.0, "heating")
    model = SMAModel()
    outputs = np.asarray(model.outputs(state, voltage, wire.to_vector())).ravel()
    assert outputs[OUTPUT_NAMES.index("position_mm")] == pytest.approx(4.0, abs=1e-9)
    x_next = model.discrete_step(0.02)(state, voltage, wire.to_vector())
    assert abs(float(x_next[0]) - state[0]) < 1e-9            # still an equilibrium
    stress_shift = wire.clausius_clapeyron * wire.wire_stress(4e-3)
    assert state[0] - plain[0] == pytest.approx(stress_shift, rel=0.05)   # the load's shift
    # the expanded hot wire must transform further to read the same contraction
    expansion_mm = 1e3 * wire.thermal_expansion * wire.wire_length * (
        state[0] - wire.ambient_temperature)
    assert state[1] == pytest.approx(1 - (4.0 + expansion_mm) / (1e3 * wire.stroke), abs=1e-12)
    assert state[1] < plain[1]

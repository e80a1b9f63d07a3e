"""Fuzzing the bad-input contract with hypothesis: random malformed logs and option values
against the subcommands' parsers and the library's entry points.

Every case must end in one of two ways: exit status 0 with finite outputs, or exit
status 2 with one ``error: ...`` line on stderr and no file created or changed. Never a
traceback, never NaN/inf in an output file.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import sma_casadi as sma  # noqa: E402
from sma_casadi.cli import main  # noqa: E402

FUZZ = settings(max_examples=int(os.environ.get("SMA_FUZZ_EXAMPLES", "40")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow], derandomize=True)

COLUMNS = ["time_s", "voltage_V", "duty", "current_A", "temperature_C", "resistance_ohm",
           "position_mm", "volts", "", "time_s"]
CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.floats(min_value=0, max_value=20).map(lambda x: f"{x:.3f}"),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "abc", "1,2", "0x10", "1e-400",
                     "\"3\"", "5V", "1e7", "-5"]),
)


def snapshot(directory: Path) -> dict:
    """Every file under ``directory`` with its bytes."""
    return {p: p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def run(argv, directory: Path):
    """Run the CLI in-process; return (status, stdout, stderr, files before, files after)."""
    before = snapshot(directory)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main([str(a) for a in argv])
        except SystemExit as exc:  # --help and argparse exits
            status = exc.code
    return status, out.getvalue(), err.getvalue(), before, snapshot(directory)


def assert_contract(status, stdout, stderr, before, after):
    """The contract: 0 with finite new outputs, or 2 with one line and nothing changed.

    ``warning:`` and ``notice:`` lines (e.g. ignored columns) may precede the error."""
    assert "Traceback" not in stderr, stderr
    assert status in (0, 2), (status, stderr)
    if status == 2:
        lines = [line for line in stderr.splitlines()
                 if not line.startswith(("warning:", "notice:"))]
        assert len(lines) == 1 and lines[0].startswith("error: "), stderr
        assert after == before, "files changed on a failed command"
        return
    for path, data in after.items():
        if before.get(path) == data or path.suffix not in (".csv", ".json"):
            continue
        text = data.decode()
        if path.suffix == ".json":
            assert not any(c in text for c in ("NaN", "Infinity")), f"{path}: non-finite"
            json.loads(text)
        else:
            for line in text.splitlines():
                if line.startswith("#"):
                    continue
                cells = [c.strip().lower() for c in line.split(",")]
                assert not {"nan", "inf", "-inf"} & set(cells), f"{path}: {line}"


@st.composite
def logs(draw):
    """A CSV log text: a header drawn from real and bad names, rows of random cells."""
    comments = draw(st.lists(st.sampled_from(["# supply_V: 12", "# supply_V: nan",
                                              "# supply_V: inf", "# note", "#"]), max_size=2))
    names = draw(st.lists(st.sampled_from(COLUMNS), min_size=1, max_size=5))
    if draw(st.booleans()):
        names = ["time_s", "voltage_V"] + names
    n_rows = draw(st.integers(0, 12))
    time = np.cumsum(draw(st.lists(st.sampled_from([0.01, 0.01, 0.02, 0.0, -0.01, 1e5, 3.0]),
                                   min_size=n_rows, max_size=n_rows)))
    rows = []
    for k in range(n_rows):
        row = []
        for name in names:
            if name == "time_s" and draw(st.integers(0, 4)):
                row.append(f"{time[k]:.6g}")
            else:
                row.append(draw(CELLS))
        if draw(st.integers(0, 9)) == 0:
            row = row[:-1]
        rows.append(",".join(row))
    return "\n".join([*comments, ",".join(names), *rows]) + "\n"


@FUZZ
@given(text=logs())
def test_simulate_input_any_log_keeps_the_contract(text):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        (directory / "log.csv").write_text(text)
        result = run(["simulate", "--input", directory / "log.csv", "--out",
                      directory / "sim.csv"], directory)
        assert_contract(*result)


@FUZZ
@given(text=logs())
def test_estimate_any_log_keeps_the_contract(text):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        (directory / "log.csv").write_text(text)
        result = run(["estimate", directory / "log.csv", "--out", directory / "est.csv"],
                     directory)
        assert_contract(*result)


@settings(FUZZ, max_examples=max(5, FUZZ.max_examples // 4))
@given(text=logs())
def test_fit_any_log_keeps_the_contract(text):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        (directory / "log.csv").write_text(text)
        result = run(["fit", directory / "log.csv", "--estimate", "h0", "--no-jit",
                      "--max-iterations", "3", "--quiet", "--out", directory / "fit.json"],
                     directory)
        assert_contract(*result)


NUMBERS = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "0", "-1", "1e9", "1e-12", "1e308", "", "x",
                     "1e400", "-0"]),
    st.floats(min_value=1e-3, max_value=5).map(lambda x: f"{x:.4g}"),
)


@FUZZ
@given(duration=NUMBERS, dt=NUMBERS, volts=NUMBERS)
@example(duration="1e9", dt="0.01", volts="5")
@example(duration="inf", dt="0.01", volts="5")
@example(duration="10", dt="1e-10", volts="5")
@example(duration="60", dt="0.01", volts="800")
@example(duration="nan", dt="0.01", volts="5")
def test_simulate_options_keep_the_contract(duration, dt, volts):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        result = run(["simulate", "--steps", f"0:0,0.1:{volts}", "--duration", duration,
                      "--dt", dt, "--out", directory / "sim.csv"], directory)
        assert_contract(*result)


@FUZZ
@given(freq=NUMBERS, duration=NUMBERS, sample_time=NUMBERS, vmax=NUMBERS, tmax=NUMBERS)
@example(freq="1000", duration="2", sample_time="0.01", vmax="10", tmax="90")
@example(freq="1e-9", duration="2", sample_time="0.01", vmax="10", tmax="90")
@example(freq="0.5", duration="inf", sample_time="0.01", vmax="10", tmax="90")
@example(freq="0.5", duration="2", sample_time="100", vmax="10", tmax="90")
@example(freq="0.5", duration="2", sample_time="1e-9", vmax="10", tmax="90")
@example(freq="0.5", duration="2", sample_time="0.01", vmax="inf", tmax="90")
def test_bench_options_keep_the_contract(freq, duration, sample_time, vmax, tmax):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        result = run(["bench", "--controllers", "pid", "--freqs", freq, "--duration", duration,
                      "--sample-time", sample_time, "--vmax", vmax, "--tmax", tmax,
                      "--out", directory / "bench.json"], directory)
        assert_contract(*result)


@FUZZ
@given(name=st.sampled_from(sma.Parameters.names() + ["bogus", ""]), value=NUMBERS)
def test_parameter_overrides_keep_the_contract(name, value):
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        result = run(["simulate", "--steps", "0:0,0.1:3", "--duration", "0.5", "--set",
                      f"{name}={value}", "--out", directory / "sim.csv"], directory)
        assert_contract(*result)


@FUZZ
@given(time=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0,
                     max_size=8),
       voltage=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0,
                        max_size=8))
def test_library_simulate_raises_or_is_finite(time, voltage):
    params = sma.preset("paper")
    try:
        result = sma.simulate(params, np.array(time), np.array(voltage))
    except ValueError as err:  # InputError is a ValueError
        assert "\n" not in str(err)
        return
    assert np.all(np.isfinite(result.temperature)), (time, voltage)
    assert np.all((result.martensite_fraction >= 0) & (result.martensite_fraction <= 1))
    assert all(math.isfinite(t) for t in time)

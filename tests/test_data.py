"""The CSV data contract (``read_log``), ``write_csv`` and atomic writes."""

import math
import warnings

import numpy as np
import pytest

from sma_casadi.data import (
    KNOWN_COLUMNS,
    ColumnWarning,
    DataError,
    atomic_write_text,
    read_log,
    write_csv,
)


def write(tmp_path, text, name="log.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_happy_path(tmp_path):
    path = write(tmp_path, "# rig: bench 2\n"
                           "# operator: ana\n"
                           "\n"
                           "time_s,voltage_V,temperature_C,position_mm,notes\n"
                           "0.0,0,26.0,0.0,start\n"
                           "0.01,5,,0.1,\n"
                           "0.05,5,30.5,,late sample\n"
                           "0.3,0,41.0,2.0,x\n")
    with pytest.warns(ColumnWarning, match="ignored column"):
        log = read_log(path)
    assert log.path == path and log.name == "log"
    assert log.meta == {"rig": "bench 2", "operator": "ana"}
    np.testing.assert_array_equal(log.time, [0.0, 0.01, 0.05, 0.3])   # non-uniform kept
    np.testing.assert_array_equal(log.voltage, [0, 5, 5, 0])
    assert set(log.channels) == {"temperature_C", "position_mm"}
    temperature = log.channels["temperature_C"]
    assert math.isnan(temperature[1]) and temperature[2] == 30.5
    assert math.isnan(log.channels["position_mm"][2])
    assert log.ignored_columns == ["notes"]
    assert log.n_samples == 4


def test_misspelled_column_is_warned_once_with_the_name_it_meant(tmp_path):
    # Was silent in the library (only the CLI said so): position was not fitted.
    path = write(tmp_path, "time_s,voltage_V,postion_mm,notes\n0,0,0,a\n1,5,0.2,b\n")
    with pytest.warns(ColumnWarning) as caught:
        log = read_log(path)
    assert [str(w.message) for w in caught] == [
        f"{path}: ignored column(s) postion_mm (did you mean position_mm?), notes; "
        f"known: {', '.join(KNOWN_COLUMNS)}"]
    assert log.ignored_columns == ["postion_mm", "notes"] and log.channels == {}
    assert caught[0].filename == __file__       # it points at the line that read the log


def test_known_unused_column_and_bad_log_raise_no_column_warning(tmp_path):
    unused = write(tmp_path, "time_s,voltage_V,duty\n0,0,0\n1,5,1\n", "unused.csv")
    bad = write(tmp_path, "time_s,voltage_V,postion_mm\n0,0,0\n0,5,1\n", "bad.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ColumnWarning)
        assert read_log(unused).ignored_columns == ["duty"]
        with pytest.raises(DataError, match="strictly increasing"):
            read_log(bad)           # the one error line, no warning before it


def test_duty_with_supply_comment(tmp_path):
    path = write(tmp_path, "# supply_V: 24\ntime_s,duty,current_A\n0,0,\n1,0.25,0.1\n2,1,0.2\n")
    log = read_log(path)
    # Heating-equivalent voltage: same mean power, V·√duty (not V·duty).
    np.testing.assert_allclose(log.voltage, [0.0, 12.0, 24.0])
    np.testing.assert_allclose(read_log(path, supply=10.0).voltage, [0.0, 5.0, 10.0])
    assert math.isnan(log.channels["current_A"][0])


def test_duty_with_supply_argument(tmp_path):
    path = write(tmp_path, "time_s,duty\n0,0.04\n1,0.81\n")
    np.testing.assert_allclose(read_log(path, supply=5.0).voltage, [1.0, 4.5])


def test_windows_line_endings_and_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes("\ufefftime_s,voltage_V\r\n0,1\r\n1,2\r\n".encode())
    log = read_log(path)
    np.testing.assert_array_equal(log.voltage, [1, 2])


def test_require_measurement(tmp_path):
    path = write(tmp_path, "time_s,voltage_V,position_mm\n0,1,\n1,2,\n")
    assert read_log(path).channels["position_mm"].size == 2
    with pytest.raises(DataError, match="no measured channel"):
        read_log(path, require_measurement=True)


# (file text, row, column, words the message must contain); rows are file line numbers.
BAD = {
    "missing_time": ("# c\ntime,voltage_V\n0,1\n", 2, "time_s", "required column missing"),
    "missing_voltage": ("time_s,current_A\n0,1\n", 1, "voltage_V", "required column missing"),
    "non_numeric": ("time_s,voltage_V,temperature_C\n0,1,20\n1,2,hot\n", 3, "temperature_C",
                    "'hot' is not a number"),
    "infinite": ("time_s,voltage_V\n0,inf\n", 2, "voltage_V", "not a finite number"),
    "time_not_increasing": ("time_s,voltage_V\n0,1\n1,1\n1,1\n", 4, "time_s",
                            "strictly increasing"),
    "time_decreasing": ("time_s,voltage_V\n0,1\n2,1\n1,1\n", 4, "time_s", "strictly increasing"),
    "empty_time": ("time_s,voltage_V\n0,1\n,1\n", 3, "time_s", "time is missing"),
    "nan_time": ("time_s,voltage_V\n0,1\nnan,1\n", 3, "time_s", "time is missing or NaN"),
    "empty_voltage": ("time_s,voltage_V\n0,1\n1,\n", 3, "voltage_V", "required in every row"),
    "duty_without_supply": ("time_s,duty\n0,0.5\n", 1, "duty", "no supply voltage"),
    "duty_out_of_range": ("# supply_V: 5\ntime_s,duty\n0,1.5\n", 3, "duty", "outside [0, 1]"),
    "too_few_fields": ("time_s,voltage_V,position_mm\n0,1,0\n1,1\n", 3, "position_mm",
                       "expected 3 fields, found 2"),
    "too_many_fields": ("time_s,voltage_V\n0,1\n1,1,7\n", 3, "3", "expected 2 fields, found 3"),
    "duplicate_column": ("time_s,voltage_V,time_s\n0,1,0\n", 1, "time_s", "appears twice"),
    "header_only": ("# only a header\ntime_s,voltage_V\n", 3, None, "header only"),
    "empty_file": ("", None, None, "empty file"),
    "comments_only": ("# nothing\n\n", None, None, "empty file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input(tmp_path, case):
    text, row, column, words = BAD[case]
    path = write(tmp_path, text, f"{case}.csv")
    with pytest.raises(DataError) as info:
        read_log(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert words in message
    if row is not None:
        assert f"row {row}" in message
    if column is not None:
        assert f"column {column}" in message


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="file not found") as info:
        read_log(tmp_path / "nope.csv")
    assert str(tmp_path / "nope.csv") in str(info.value)


def test_binary_file(tmp_path):
    path = tmp_path / "binary.csv"
    path.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(DataError, match="not a text"):
        read_log(path)


def test_write_csv_round_trip(tmp_path):
    time = np.array([0.0, 0.1, 0.35])
    path = write_csv(tmp_path / "out" / "sim.csv",
                     {"time_s": time, "voltage_V": [1.0, 2.0, 1 / 3],
                      "position_mm": [0.5, math.nan, 0.1]}, comments={"supply_V": 12})
    text = path.read_text()
    assert text.startswith("# supply_V: 12\ntime_s,voltage_V,position_mm\n")
    log = read_log(path)
    np.testing.assert_array_equal(log.time, time)
    assert log.voltage[2] == 1 / 3   # repr keeps every digit
    assert math.isnan(log.channels["position_mm"][1])
    with pytest.raises(ValueError, match="different lengths"):
        write_csv(tmp_path / "bad.csv", {"a": [1, 2], "b": [1]})
    assert not (tmp_path / "bad.csv").exists()


def test_atomic_write_gives_ordinary_permissions(tmp_path):
    """mkstemp's owner-only mode must not leak into output files."""
    import os

    umask = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "new.txt", "x\n")
        assert path.stat().st_mode & 0o777 == 0o644
        path.chmod(0o600)
        atomic_write_text(path, "y\n")   # an existing file keeps its mode
        assert path.stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(umask)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    path = tmp_path / "f.txt"
    atomic_write_text(path, "old\n")


    with pytest.raises(TypeError):
        atomic_write_text(path, 12345)   # handle.write fails midway
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]

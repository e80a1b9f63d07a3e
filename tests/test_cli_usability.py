"""Usability traps of the command line found by a new-user trial: repeated list options,
output options without their parent, ignored columns, message wording."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sma_casadi.cli import build_parser
from sma_casadi.data import ColumnWarning


def parse(*argv):
    return build_parser(argv[0]).parse_args([str(a) for a in argv])


@pytest.mark.parametrize("argv", [
    ("--validate", "B.csv", "--validate", "C.csv"),
    ("--validate", "B.csv", "C.csv"),
])
def test_fit_validate_repeated_or_listed_keeps_every_log(argv):
    args = parse("fit", "A.csv", "--estimate", "h0", "--out", "f.json", *argv)
    assert args.validate == ["B.csv", "C.csv"]
    assert args.logs == ["A.csv"]


@pytest.mark.parametrize("option", ["--estimate", "--channels", "--offsets", "--profile"])
def test_fit_name_list_options_repeated_keep_every_name(option):
    from identification.inputs import parse_names

    extra = [] if option == "--estimate" else ["--estimate", "h0"]
    args = parse("fit", "A.csv", "--out", "f.json", *extra, option, "h0,h2", option, "mu_plus")
    assert parse_names(getattr(args, option[2:])) == ["h0", "h2", "mu_plus"]


def test_simulate_steps_repeated_joins_the_breakpoints():
    args = parse("simulate", "--steps", "0:0,1:5", "--steps", "6:0", "--duration", "8",
                 "--out", "s.csv")
    from sma_casadi.cli.simulate import _profile

    time, voltage, _ = _profile(args, 0.01)
    assert voltage[time.searchsorted(3.0)] == 5.0 and voltage[-1] == 0.0


def test_bench_lists_repeated_keep_every_controller_and_frequency(tmp_path, capsys,
                                                                   monkeypatch):
    monkeypatch.chdir(tmp_path)
    status, out, err = run_cli(capsys, "bench", "--controllers", "pid", "--controllers",
                               "cascade", "--freqs", "0.5", "--freqs", "1", "--duration", "1",
                               "--jobs", "1", "--out", "b.json")
    assert status == 0, err
    import json

    rows = json.loads((tmp_path / "b.json").read_text())["rows"]
    assert sorted((r["controller"], r["freq_hz"]) for r in rows) == [
        ("cascade", 0.5), ("cascade", 1.0), ("pid", 0.5), ("pid", 1.0)]


@pytest.mark.parametrize("argv, message", [
    (["--controllers", "pid", "--controllers", "pid,cascade"],
     "--controllers: pid given twice (each runs once)"),
    (["--freqs", "0.5,0.50"], "--freqs: 0.5 Hz given twice (each runs once)"),
])
def test_bench_list_given_twice_is_one_line_error(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    status, out, err = run_cli(capsys, "bench", *argv, "--duration", "1", "--out", "b.json")
    assert (status, err) == (2, f"error: {message}\n")
    assert list(tmp_path.iterdir()) == []


def write_log(path, header="time_s,voltage_V,temperature_C"):
    extra = "".join(f",{20.0 + k}" for k in range(header.count(",") - 2))
    rows = [f"{0.1 * k:g},{5.0 if k > 2 else 0.0},{25.0 + k}{extra}" for k in range(20)]
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return str(path)


def run_cli(capsys, *argv):
    from sma_casadi.cli import main

    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize("argv, message", [
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--profile-plot", "p.png"],
     "--profile-plot needs --profile"),
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--validate-plot", "p.png"],
     "--validate-plot needs --validate"),
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--validate-offsets", "fit"],
     "--validate-offsets needs --validate"),
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--table", "t.csv"],
     "--table needs --each"),
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--initial-temperature-bounds", "20:60"],
     "--initial-temperature-bounds needs --fit-initial-temperature or "
     "--shared-initial-temperature"),
    (["simulate", "--input", "LOG", "--out", "OUT", "--duration", "5"],
     "--duration needs --steps"),
    (["simulate", "--input", "LOG", "--out", "OUT", "--dt", "0.1"], "--dt needs --steps"),
    (["simulate", "--steps", "0:1", "--duration", "1", "--out", "OUT", "--supply", "12"],
     "--supply needs --input"),
    (["simulate", "--input", "LOG", "--out", "OUT", "--out-compare", "c.json"],
     "--out-compare needs --compare"),
    (["bench", "--out", "OUT", "--spread", "h0=10%"], "--spread needs --monte-carlo"),
    (["bench", "--out", "OUT", "--seed", "3"], "--seed needs --monte-carlo"),
    (["fit", "LOG", "--estimate", "h0", "--out", "OUT", "--seed", "3"], "--seed needs --starts"),
])
def test_output_option_without_its_parent_is_one_line_error_and_writes_nothing(
        tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    log = write_log(tmp_path / "log.csv")
    argv = [log if a == "LOG" else "out.json" if a == "OUT" else a for a in argv]
    status, out, err = run_cli(capsys, *argv)
    assert status == 2
    assert err == f"error: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]


def test_unknown_column_is_warned_even_with_quiet_and_suggests_the_name(tmp_path, capsys):
    from sma_casadi.cli.options import notice_ignored_columns
    from sma_casadi.data import read_log

    path = write_log(tmp_path / "log.csv", "time_s,voltage_V,postion_mm")
    with pytest.warns(ColumnWarning):           # the library's own warning, same line
        log = read_log(path)
    notice_ignored_columns(log, quiet=True)
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {path}: ignored column(s) postion_mm "
                          "(did you mean position_mm?); known: time_s, voltage_V")
    assert err.count("\n") == 1


def test_unknown_column_is_printed_once_by_a_real_cli_process_even_with_quiet(tmp_path):
    # The library warns too (ColumnWarning); the command prints its own line once, with
    # --quiet, before the error. A real process: pytest records warnings instead of
    # printing them, so a duplicate from the warning would not show in capsys.
    typo = write_log(tmp_path / "b.csv", "time_s,voltage_V,temperature_C,postion_mm")
    done = subprocess.run([sys.executable, "-m", "sma_casadi.cli", "fit", typo, "--estimate",
                           "h0", "--offsets", "position_mm", "--out", str(tmp_path / "f.json"),
                           "--quiet"], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 2 and lines[1].startswith("error: --offsets: position_mm"), lines
    assert lines[0].startswith(f"warning: {typo}: ignored column(s) postion_mm (did you mean "
                               "position_mm?); known: time_s")


def test_known_but_unused_column_is_a_notice_quiet_hides(tmp_path, capsys):
    from sma_casadi.cli.options import notice_ignored_columns
    from sma_casadi.data import read_log

    path = write_log(tmp_path / "log.csv", "time_s,voltage_V,duty")
    notice_ignored_columns(read_log(path), quiet=True)
    assert capsys.readouterr().err == ""
    notice_ignored_columns(read_log(path))
    assert capsys.readouterr().err == f"notice: {path}: ignored column(s) duty\n"


def test_offsets_on_a_channel_no_log_has_names_the_logs_and_their_ignored_columns(
        tmp_path, capsys):
    good = write_log(tmp_path / "a.csv", "time_s,voltage_V,temperature_C")
    typo = write_log(tmp_path / "b.csv", "time_s,voltage_V,temperature_C,postion_mm")
    status, _, err = run_cli(capsys, "fit", good, typo, "--estimate", "h0", "--offsets",
                             "position_mm", "--out", tmp_path / "f.json", "--quiet")
    assert status == 2
    assert err.splitlines()[-1] == (
        f"error: --offsets: position_mm is not a fitted channel (not measured in {good}, "
        f"{typo}; ignored column(s) there: postion_mm)")
    assert "did you mean position_mm?" in err


def _command_lines(text: str):
    """The lines of the fenced and indented code blocks of a Markdown file."""
    fenced = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif fenced or line.startswith("    "):
            yield line


def test_documented_commands_write_under_out_not_into_the_tracked_figures():
    from pathlib import Path

    root = Path(__file__).parents[1]
    offenders = [f"{path.name}: {line.strip()}"
                 for path in [root / "README.md", *sorted((root / "docs").glob("*.md"))]
                 for line in _command_lines(path.read_text(encoding="utf-8"))
                 if "docs/img" in line]
    assert not offenders, offenders


def test_simulate_starts_a_log_with_temperature_where_fit_starts_it(tmp_path, capsys):
    import numpy as np

    from identification.validation import initial_state
    from sma_casadi.data import read_log
    from sma_casadi.parameters import preset

    path = tmp_path / "warm.csv"
    rows = ["0,0,", "0.1,0,41.5"] + [f"{0.1 * k:g},3,{41.5 + k}" for k in range(2, 30)]
    path.write_text("time_s,voltage_V,temperature_C\n" + "\n".join(rows) + "\n")
    status, out, err = run_cli(capsys, "simulate", "--input", path, "--compare",
                               "--out", tmp_path / "sim.csv")
    assert status == 0, err
    assert f"initial temperature 41.5 °C (from {path} first temperature_C sample)" in out
    sim = np.genfromtxt(tmp_path / "sim.csv", delimiter=",", names=True)
    t0, xi0 = initial_state(preset("paper"), read_log(path))
    assert (sim["temperature_C"][0], sim["martensite_fraction"][0]) == pytest.approx((t0, xi0))


def test_output_that_is_the_positional_input_names_the_input_file(tmp_path, capsys,
                                                                  monkeypatch):
    (tmp_path / "mis").mkdir()
    monkeypatch.chdir(tmp_path / "mis")
    log = write_log(tmp_path / "steps.csv", "time_s,voltage_V,current_A")
    status, _, err = run_cli(capsys, "estimate", "../steps.csv", "--out", log)
    assert status == 2
    assert err == (f"error: --out {log}: is also an input (the input file ../steps.csv); "
                   "choose another output path\n")


def test_fit_each_warns_of_an_unknown_column_before_fitting(tmp_path, capsys):
    typo = write_log(tmp_path / "b.csv", "time_s,voltage_V,temperature_C,postion_mm")
    status, _, err = run_cli(capsys, "fit", typo, "--each", "--estimate", "h0", "--offsets",
                             "position_mm", "--out", tmp_path / "w.json", "--quiet")
    assert f"warning: {typo}: ignored column(s) postion_mm (did you mean position_mm?)" in err


def _fit_json(path, initial_temperatures):
    import json

    path.write_text(json.dumps({"parameters": {"h0": {"value": 50.0, "std": 0.1}},
                                "initial_temperatures": initial_temperatures}))
    return path


def test_simulate_starts_a_fitted_log_at_the_fits_estimated_temperature(tmp_path, capsys):
    import numpy as np

    fit = _fit_json(tmp_path / "fit.json", {"heldout": {"value": 55.0, "std": 0.03}})
    log = tmp_path / "heldout.csv"
    log.write_text("time_s,voltage_V,position_mm\n" + "".join(
        f"{0.1 * k:g},{3 if k > 2 else 0},0\n" for k in range(30)))
    sim = tmp_path / "sim.csv"
    status, out, err = run_cli(capsys, "simulate", "--params", fit, "--input", log,
                               "--out", sim)
    assert status == 0, err
    assert f"initial temperature 55 °C (from {fit}: the fit's estimate for heldout)" in out
    assert np.genfromtxt(sim, delimiter=",", names=True)["temperature_C"][0] == 55.0
    # an explicit option still wins; a comment too (validation's order)
    status, out, _ = run_cli(capsys, "simulate", "--params", fit, "--input", log,
                             "--initial-temperature", "41", "--out", sim)
    assert "initial temperature 41 °C (from --initial-temperature)" in out
    commented = tmp_path / "c" / "heldout.csv"
    commented.parent.mkdir()
    commented.write_text("# initial_temperature_C: 30\n" + log.read_text())
    status, out, _ = run_cli(capsys, "simulate", "--params", fit, "--input", commented,
                             "--out", sim)
    assert f"initial temperature 30 °C (from {commented} initial_temperature_C)" in out
    # another log name: the ambient, and the summary says so
    other = tmp_path / "other.csv"
    other.write_text(log.read_text())
    status, out, _ = run_cli(capsys, "simulate", "--params", fit, "--input", other,
                             "--out", sim)
    assert status == 0 and "initial temperature 26 °C (the model's ambient" in out


def test_a_fit_json_with_a_bad_initial_temperature_is_one_line_error(tmp_path, capsys):
    fit = _fit_json(tmp_path / "fit.json", {"heldout": {"value": "hot"}})
    log = tmp_path / "heldout.csv"
    log.write_text("time_s,voltage_V\n0,0\n0.1,1\n")
    status, _, err = run_cli(capsys, "simulate", "--params", fit, "--input", log,
                             "--out", tmp_path / "sim.csv")
    assert status == 2 and "initial_temperatures.heldout" in err and err.count("\n") == 1
    assert not (tmp_path / "sim.csv").exists()


def test_simulate_dt_longer_than_duration_is_one_line_error(tmp_path, capsys):
    out = tmp_path / "sim.csv"
    status, _, err = run_cli(capsys, "simulate", "--steps", "0:0,1:5", "--duration", "3",
                             "--dt", "10", "--out", out)
    assert status == 2 and "--dt 10 s: longer than --duration 3 s" in err
    assert err.count("\n") == 1 and not out.exists()


def test_simulate_warns_of_a_breakpoint_past_the_duration(tmp_path, capsys):
    status, out, err = run_cli(capsys, "simulate", "--steps", "0:0,1:5,6:0", "--duration", "5",
                               "--out", tmp_path / "sim.csv")
    assert status == 0 and "simulated 5 s" in out
    assert err == "warning: --steps breakpoint(s) at 6 s: past --duration 5 s, not simulated\n"
    status, _, err = run_cli(capsys, "simulate", "--steps", "0:0,1:5,5:0", "--duration", "5",
                             "--out", tmp_path / "sim.csv")
    assert status == 0 and err == ""


@pytest.mark.parametrize("key, values", [("initial_temperature_C", ("31.5", "40")),
                                         ("supply_V", ("24", "12"))])
def test_a_comment_the_reader_uses_given_twice_is_one_line_error(tmp_path, key, values):
    from sma_casadi.data import DataError, read_log

    path = tmp_path / "two.csv"
    path.write_text(f"# {key}: {values[0]}\n# note: a\n# {key}: {values[1]}\n# note: b\n"
                    "time_s,voltage_V,temperature_C\n0,0,26\n0.1,1,26\n")
    with pytest.raises(DataError, match=rf"two.csv, row 3: a second '# {key}:' comment "
                                        rf"\('{values[1]}'; line 1 gives '{values[0]}'\)"):
        read_log(path)


@pytest.mark.parametrize("argv, message", [
    (["--initial-temperature", "steps=40", "--initial-temperature", "steps=41"],
     "--initial-temperature 'steps=41': steps given twice (also =40)"),
    (["--sigma", "position_mm=0.01,position_mm=0.02"], "position_mm given twice"),
    (["--bounds", "h0=10:100", "--bounds", "h0=20:90"], "--bounds 'h0=20:90': h0 given twice"),
    (["LOGDIR/./steps.csv"], "given twice (as LOGDIR/steps.csv); the fit would weigh it twice"),
    (["--validate", "LOGDIR/steps.csv"], "--validate LOGDIR/steps.csv: also a fitted log"),
])
def test_fit_input_given_twice_is_one_line_error(tmp_path, capsys, argv, message):
    log = tmp_path / "steps.csv"
    log.write_text("time_s,voltage_V,position_mm\n" + "".join(
        f"{0.1 * k:g},{3 if k > 2 else 0},0\n" for k in range(20)))
    argv = [a.replace("LOGDIR", str(tmp_path)) for a in argv]
    out = tmp_path / "fit.json"
    status, _, err = run_cli(capsys, "fit", log, *argv, "--estimate", "h0", "--quiet",
                             "--out", out)
    assert status == 2 and message.replace("LOGDIR", str(tmp_path)) in err
    assert err.count("\n") == 1 and not out.exists()


def test_plot_suffix_picks_the_format_and_must_be_a_figure_format(tmp_path, capsys):
    argv = ["simulate", "--steps", "0:0,1:5", "--duration", "2", "--out", tmp_path / "s.csv"]
    status, _, err = run_cli(capsys, *argv, "--plot", tmp_path / "s.txt")
    assert status == 2 and "--plot" in err and "not '.txt'" in err and err.count("\n") == 1
    assert not (tmp_path / "s.txt").exists() and not (tmp_path / "s.csv").exists()
    assert run_cli(capsys, *argv, "--plot", tmp_path / "s.svg")[0] == 0
    assert b"<svg" in (tmp_path / "s.svg").read_bytes()[:400]
    assert run_cli(capsys, *argv, "--plot", tmp_path / "s.PNG")[0] == 0
    assert (tmp_path / "s.PNG").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("make, argv, message", [
    (lambda d: (d / "bin.jsonl").write_bytes(b"\xff\xfe"), ["--checkpoint", "bin.jsonl",
     "--resume"], "bin.jsonl: not a text file (UTF-8); is this a checkpoint of run_tasks?"),
    (lambda d: (d / "ckdir").mkdir(), ["--checkpoint", "ckdir"],
     "ckdir: is a directory, not a checkpoint file"),
    (lambda d: (d / "old.json").write_text('{"rows": []}\n'), ["--checkpoint", "old.json"],
     "old.json: exists and is not a checkpoint of run_tasks: not overwritten (remove it or "
     "choose another checkpoint file)"),
    (None, ["--plant", ""], "--plant: empty (an unset variable?); expected FILE.py:FACTORY "
     "or package.module:FACTORY"),
    (None, ["--plant-params", " "], "--plant-params: empty (an unset variable?); expected a "
     "parameter file"),
    (None, ["--scheduler", ""], "--scheduler: empty; expected a Dask scheduler address "
     "tcp://HOST:PORT"),
    (None, ["--plant", "rig.py:make:extra"],
     "plant 'rig.py:make:extra': expected FILE.py:FACTORY or package.module:FACTORY"),
    (lambda d: (d / "steps.csv").write_text("time_s\n"), ["--plant", "steps.csv:make"],
     "plant steps.csv:make: steps.csv is not a Python file (.py)"),
])
def test_bench_bad_checkpoint_or_plant_is_one_line_and_leaves_files_alone(
        tmp_path, capsys, monkeypatch, make, argv, message):
    monkeypatch.chdir(tmp_path)
    if make:
        make(tmp_path)
    before = {p.name: (p.read_bytes() if p.is_file() else None) for p in tmp_path.iterdir()}
    status, out, err = run_cli(capsys, "bench", "--controllers", "pid", "--freqs", "2",
                               "--duration", "1", "--jobs", "1", "--quiet", "--out", "b.json",
                               *argv)
    assert (status, err) == (2, f"error: {message}\n")
    after = {p.name: (p.read_bytes() if p.is_file() else None) for p in tmp_path.iterdir()}
    assert after == before


def test_bench_duration_shorter_than_a_period_warns_that_the_whole_run_is_scored(
        tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status, out, err = run_cli(capsys, "bench", "--controllers", "pid", "--freqs", "0.5,2",
                               "--duration", "1", "--jobs", "1", "--quiet", "--out", "b.json")
    assert status == 0
    assert err == ("warning: --duration 1 s is shorter than one period at 0.5 Hz: those rows "
                   "score the whole run, the start transient included\n")

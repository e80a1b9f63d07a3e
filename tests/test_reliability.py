"""Issue 13's reproductions as tests: no lost or half-written output, no traceback, no NaN.

Each failure must give exit status 2 (bad input), 130 (Ctrl-C) or 143 (SIGTERM),
one line on stderr, and leave every earlier output exactly as it was.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sma_casadi.cli import main
from sma_casadi.cli.outputs import OutputError, Outputs
from sma_casadi.data import write_csv, write_json
from sma_casadi.errors import InputError

OLD = "OLD\n"


def run_cli(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def assert_refused(capsys, *argv, words=None, status=2):
    code, out, err = run_cli(capsys, *argv)
    assert code == status, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    if words:
        assert words in lines[0], lines[0]
    return lines[0]


def no_temporaries(directory):
    return [p.name for p in Path(directory).rglob(".*")]


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "log.csv"
    t = np.arange(0, 2.0, 0.01)
    write_csv(path, {"time_s": t, "voltage_V": np.where(t > 0.5, 5.0, 0.0),
                     "current_A": np.where(t > 0.5, 0.2, 0.0),
                     "temperature_C": np.full_like(t, 26.0)})
    return path


# ----------------------------------------------------------------------------- 1. aliases


@pytest.mark.parametrize("command", ["simulate", "estimate", "fit"])
def test_an_output_that_is_an_input_is_refused(tmp_path, capsys, log, command):
    before = log.read_bytes()
    argv = {"simulate": ["simulate", "--input", log, "--out", log],
            "estimate": ["estimate", log, "--out", log],
            "fit": ["fit", log, "--estimate", "h0", "--out", log]}[command]
    assert_refused(capsys, *argv, words="is also an input")
    assert log.read_bytes() == before


def test_an_alias_through_a_link_is_refused(tmp_path, capsys, log):
    link = tmp_path / "link.csv"
    os.link(log, link)   # same inode, another name
    assert_refused(capsys, "simulate", "--input", log, "--out", link, words="is also an input")


PLUGIN = """from sma_casadi import preset
from sma_casadi.plants import ModelPlant


def make(sample_time):
    return ModelPlant(preset("paper"), sample_time)
"""


@pytest.mark.parametrize("option", ["--out", "--checkpoint"])
def test_bench_never_writes_onto_its_plant_plugin(tmp_path, capsys, option):
    plugin = tmp_path / "plant.py"
    plugin.write_text(PLUGIN)
    out = tmp_path / "b.json"
    argv = ["bench", "--controllers", "pid", "--freqs", "0.5", "--duration", "2",
            "--plant", f"{plugin}:make", "--jobs", "1"]
    argv += ["--out", plugin] if option == "--out" else ["--out", out, "--checkpoint", plugin]
    assert_refused(capsys, *argv, words="is also an input (--plant")
    assert plugin.read_text() == PLUGIN and not out.exists()


def test_two_outputs_on_one_path_are_refused(tmp_path, capsys):
    out = tmp_path / "x"
    out.write_text(OLD)
    assert_refused(capsys, "simulate", "--steps", "0:5", "--duration", "1", "--out", out,
                   "--plot", out, words="also given as --out")
    assert out.read_text() == OLD


def test_a_device_node_is_not_replaced(capsys):
    assert_refused(capsys, "simulate", "--steps", "0:5", "--duration", "1", "--out",
                   os.devnull, words="not a regular file")
    assert Path(os.devnull).is_char_device()


def test_a_legal_long_file_name_is_written(tmp_path, capsys):
    out = tmp_path / ("s" * 246 + ".csv")   # 250 characters
    code, _, err = run_cli(capsys, "simulate", "--steps", "0:5", "--duration", "0.2",
                           "--out", out)
    assert code == 0, err
    assert out.is_file() and not no_temporaries(tmp_path)


# ----------------------------------------------------------------------------- 2-3. output sets


def test_a_failed_plot_keeps_the_earlier_output(tmp_path, capsys):
    out = tmp_path / "sim.csv"
    out.write_text(OLD)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert_refused(capsys, "simulate", "--steps", "0:0,1:5", "--duration", "2", "--out", out,
                   "--plot", blocker / "s.png", words="cannot write")
    assert out.read_text() == OLD and not no_temporaries(tmp_path)


def _disk_full(*args, **kwargs):
    raise OSError(28, "No space left on device", str(args[-1]))


def test_an_unwritable_second_output_leaves_nothing_new(tmp_path, capsys, monkeypatch):
    import sma_casadi.graphics

    out, plot = tmp_path / "sim.csv", tmp_path / "sim.png"
    out.write_text(OLD)
    monkeypatch.setattr(sma_casadi.graphics, "save_figure", _disk_full)
    line = assert_refused(capsys, "simulate", "--steps", "0:0,1:5", "--duration", "1",
                          "--out", out, "--plot", plot, words="No space left")
    assert "sim.png" in line                     # the target, not the staging name
    assert out.read_text() == OLD and not plot.exists() and not no_temporaries(tmp_path)


def test_bench_plot_failure_leaves_no_trajectories(tmp_path, capsys, monkeypatch):
    from sma_casadi.bench import BenchResult

    out, trajectories = tmp_path / "B.json", tmp_path / "traj"
    monkeypatch.setattr(BenchResult, "plot", lambda self, d: _disk_full(d))
    assert_refused(capsys, "bench", "--controllers", "pid", "--freqs", "0.5", "--duration",
                   "2", "--out", out, "--trajectories", trajectories, "--plot-dir",
                   tmp_path / "fig", "--quiet", words="cannot write")
    assert not out.exists() and not trajectories.exists() and not (tmp_path / "fig").exists()
    assert not no_temporaries(tmp_path)


def test_directory_output_keeps_other_files_and_commits_all(tmp_path, capsys):
    trajectories = tmp_path / "traj"
    trajectories.mkdir()
    (trajectories / "mine.txt").write_text("keep\n")
    code, _, err = run_cli(capsys, "bench", "--controllers", "pid", "--freqs", "0.5",
                           "--duration", "2", "--out", tmp_path / "B.json", "--trajectories",
                           trajectories, "--quiet")
    assert code == 0, err
    assert sorted(p.name for p in trajectories.iterdir()) == ["mine.txt", "pid_0.5.csv"]
    assert not no_temporaries(tmp_path)


def test_the_transaction_is_all_or_nothing(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.json"
    a.write_text(OLD)
    with pytest.raises(RuntimeError), Outputs() as outputs:
        outputs.file(a).write_text("new\n")
        outputs.file(b, "--b").write_text("{}")
        raise RuntimeError("failure before the commit")
    assert a.read_text() == OLD and not b.exists() and not no_temporaries(tmp_path)
    with Outputs() as outputs:
        outputs.file(a).write_text("new\n")
        outputs.file(b, "--b").write_text("{}")
        outputs.commit()
    assert a.read_text() == "new\n" and b.read_text() == "{}"
    assert not no_temporaries(tmp_path)


# ----------------------------------------------------------------------------- 4. NaN / inf


def test_non_finite_values_are_never_written(tmp_path):
    with pytest.raises(InputError, match=r"rows\[0\]\.rmse"):
        write_json(tmp_path / "x.json", {"rows": [{"rmse": float("nan")}]})
    with pytest.raises(InputError, match="column v"):
        write_csv(tmp_path / "x.csv", {"t": [0.0, 1.0], "v": [1.0, float("inf")]})
    target = tmp_path / "y.json"
    target.write_text(OLD)
    with pytest.raises(OutputError, match="vmax"), Outputs() as outputs:
        outputs.file(target).write_text('{"vmax": Infinity}')
        outputs.commit()
    assert target.read_text() == OLD and not no_temporaries(tmp_path)


# ----------------------------------------------------------------------------- numbers


BAD_NUMBERS = [
    (["simulate", "--steps", "0:5", "--duration", "1e9"], "--duration"),
    (["simulate", "--steps", "0:5", "--duration", "inf"], "--duration"),
    (["simulate", "--steps", "0:5", "--duration", "nan"], "--duration"),
    (["simulate", "--steps", "0:5", "--duration", "1", "--dt", "1e-10"], "--dt"),
    (["simulate", "--steps", "0:0,1:1e6", "--duration", "2"], "--steps"),
    (["simulate", "--input", "{log}", "--supply", "nan"], "--supply"),
    (["bench", "--freqs", "1000"], "Nyquist"),
    (["bench", "--freqs", "1e-9"], "--freqs"),
    (["bench", "--duration", "inf"], "--duration"),
    (["bench", "--sample-time", "100"], "--sample-time"),
    (["bench", "--sample-time", "1e-9"], "--sample-time"),
    (["bench", "--vmax", "inf"], "--vmax"),
    (["tune", "--controller", "pid", "--duration", "1e9"], "--duration"),
    (["tune", "--controller", "pid", "--vmax", "nan"], "--vmax"),
    (["estimate", "{log}", "--initial-temperature", "nan"], "--initial-temperature"),
    (["fit", "{log}", "--estimate", "h0", "--supply", "inf"], "--supply"),
    (["fit", "{log}", "--estimate", "h0", "--supply", "nan"], "--supply"),
    (["simulate", "--steps", "0:5", "--duration", "1", "--set", "h0=nan"], "--set"),
    (["fit", "{log}", "--estimate", "h0", "--starts", "0"], "--starts"),
    (["codegen", "--controller", "pid", "--sample-time", "0"], "--sample-time"),
    (["simulate", "--preset", "", "--steps", "0:5", "--duration", "1"], "--preset"),
]


@pytest.mark.parametrize("argv, option", BAD_NUMBERS, ids=[" ".join(a) for a, _ in BAD_NUMBERS])
def test_invalid_numbers_are_refused_up_front(tmp_path, capsys, log, argv, option):
    out = tmp_path / "out.json"
    argv = [a.format(log=log) for a in argv]
    out_option = [] if argv[0] != "codegen" else []
    line = assert_refused(capsys, *argv, *out_option, "--out", out, words=option)
    assert not out.exists()
    assert line.count("\n") == 0


def test_a_log_with_a_huge_gap_is_refused(tmp_path, capsys):
    gap = tmp_path / "gap.csv"
    write_csv(gap, {"time_s": [0, 1, 2, 1e7, 1e7 + 1], "voltage_V": [0, 1, 1, 1, 0]})
    assert_refused(capsys, "simulate", "--input", gap, "--out", tmp_path / "s.csv",
                   words="SMA_CASADI_MAX_SAMPLES")


# ----------------------------------------------------------------------------- parameters


PARAMETER_FILES = {
    "fit_without_value.json": ('{"parameters": {"h0": {"value": 40.0}, "h2": {"std": 1.0}}}',
                               'parameter h2 has no "value"'),
    "nan.json": ('{"h0": NaN}', "parameter h0 must be finite"),
    "nan.toml": ("h0 = nan\n", "parameter h0 must be finite"),
    "fixed_list.json": ('{"parameters": {}, "fixed": [1]}', '"fixed" must be a table'),
}


@pytest.mark.parametrize("name", sorted(PARAMETER_FILES))
def test_a_bad_parameter_file_is_named_in_one_line(tmp_path, capsys, name):
    text, words = PARAMETER_FILES[name]
    params = tmp_path / name
    params.write_text(text)
    line = assert_refused(capsys, "simulate", "--steps", "0:5", "--duration", "1", "--params",
                          params, "--out", tmp_path / "s.csv", words=words)
    assert str(params) in line and not (tmp_path / "s.csv").exists()


@pytest.mark.parametrize("assignment, words", [
    ("ambient_temperature=-300", "above absolute zero"),
    ("ambient_temperature=5000", "below the melting point"),
    ("mu_minus=-280", "above absolute zero"),
])
def test_unphysical_parameters_are_refused(tmp_path, capsys, assignment, words):
    assert_refused(capsys, "simulate", "--steps", "0:5", "--duration", "1", "--set", assignment,
                   "--out", tmp_path / "s.csv", words=words)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_names_the_file(tmp_path, capsys, monkeypatch):
    import builtins

    import sma_casadi.data

    out = tmp_path / "sim.csv"
    out.write_text(OLD)
    # Every text write of the package goes to /dev/full: the write fails with ENOSPC.
    monkeypatch.setattr(sma_casadi.data, "open", lambda path, mode="r", *a, **k:
                        builtins.open("/dev/full", mode), raising=False)
    assert_refused(capsys, "simulate", "--steps", "0:5", "--duration", "1", "--out", out,
                   words=f"cannot write {out}: No space left on device")
    assert out.read_text() == OLD and not no_temporaries(tmp_path)


# ----------------------------------------------------------------------------- 7. notices


def test_bench_refuses_gains_no_controller_uses(tmp_path, capsys):
    gains = tmp_path / "pid_gains.json"
    gains.write_text(json.dumps({"controller": "pid",
                                 "gains": {"kp": 1.0, "ki": 0.1, "kd": 0.0}}))
    assert_refused(capsys, "bench", "--controllers", "cascade", "--gains", gains,
                   "--out", tmp_path / "B.json", words="no controller")


def test_simulate_notices_ignored_columns(tmp_path, capsys):
    source = tmp_path / "rig.csv"
    source.write_text("time_s,voltage_V,extra\n0,0,a\n0.1,1,b\n")
    code, _, err = run_cli(capsys, "simulate", "--input", source, "--out", tmp_path / "s.csv")
    assert code == 0 and "ignored column(s) extra" in err


def test_help_shows_defaults_choices_examples(capsys):
    for command in ("simulate", "bench", "fit", "tune", "estimate", "codegen"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert "examples:" in text and "(default: paper)" in text, command
        assert "{flexinol_381um,paper}" in text.replace(" ", "") or "paper" in text
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = capsys.readouterr().out
    assert "--max-iter" in text and "--max-iterations" not in text
    from sma_casadi.cli import build_parser

    args = build_parser("fit").parse_args(["fit", "x.csv", "--estimate", "h0", "--out", "o",
                                           "--max-iterations", "5"])   # the old spelling
    assert args.max_iter == 5


def test_simulate_does_not_load_the_optimal_control_packages(tmp_path):
    code = ("import sys; from sma_casadi.cli import main; "
            f"rc = main(['simulate', '--steps', '0:5', '--duration', '0.1', '--out', "
            f"{str(tmp_path / 's.csv')!r}]); "
            "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in "
            "('mpc', 'identification')))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=_env(tmp_path))
    assert done.stdout.split("\n")[-2] == "0 []", done.stdout + done.stderr


# ----------------------------------------------------------------------------- signals


def _env(tmp_path):
    return {**os.environ, "PYTHONUNBUFFERED": "1", "TMPDIR": str(tmp_path),
            "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                           os.environ.get("PYTHONPATH", "")])}


def _start(tmp_path, *argv):
    return subprocess.Popen([sys.executable, "-m", "sma_casadi.cli", *map(str, argv)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(tmp_path), start_new_session=True)


@pytest.mark.parametrize("signum, status, word", [(signal.SIGINT, 130, "interrupted"),
                                                  (signal.SIGTERM, 143, "terminated")])
def test_a_signal_during_a_run_keeps_the_old_outputs(tmp_path, signum, status, word):
    out, trajectories = tmp_path / "B.json", tmp_path / "traj"
    out.write_text(OLD)
    proc = _start(tmp_path, "bench", "--controllers", "pid", "--freqs", "0.2", "--duration",
                  "3000", "--out", out, "--trajectories", trajectories)
    assert proc.stdout.readline().startswith("bench:")   # running
    time.sleep(0.3)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == word and "Traceback" not in err
    assert out.read_text() == OLD and not trajectories.exists()
    assert not [p for p in tmp_path.glob(".*")]


def test_ctrl_c_during_the_c_compilation_is_an_interrupt(tmp_path, log):
    """The group's SIGINT kills gcc; the fit must not carry on uncompiled and write."""
    out = tmp_path / "fit.json"
    out.write_text(OLD)
    proc = _start(tmp_path, "fit", log, "--estimate", "h0,h2", "--out", out, "--quiet")
    jit = tmp_path / f"sma_casadi_jit_{os.getuid()}"
    deadline = time.monotonic() + 60
    while not list(jit.glob("*.c")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "finished before compiling"
    time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)   # what Ctrl-C at a terminal does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert out.read_text() == OLD


def test_an_interrupt_lost_in_a_c_extension_is_still_reported():
    # CasADi's bindings turn a KeyboardInterrupt raised while they convert arguments
    # into NotImplementedError; the CLI asks interrupt_received() on every error.
    from sma_casadi.cli import signals

    with signals.handling():
        assert signals.interrupt_received() is None
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except KeyboardInterrupt:
            pass   # swallowed, as the bindings do
        assert signals.interrupt_received() == signal.SIGINT

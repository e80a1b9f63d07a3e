"""The ``sma-casadi simulate`` and ``bench`` subcommands: outputs and the bad-input contract
(exit status 2, one line on stderr, no traceback, no output file)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sma_casadi.cli import main
from sma_casadi.data import read_log

SIM_COLUMNS = ["time_s", "voltage_V", "current_A", "temperature_C", "resistance_ohm",
               "position_mm", "martensite_fraction"]
TRAJECTORY_COLUMNS = ["time_s", "reference_mm", "position_mm", "temperature_C", "voltage_V"]
CONSOLE_SCRIPT = Path(sys.executable).parent / "sma-casadi"


def header(path):
    lines = [line for line in Path(path).read_text().splitlines() if not line.startswith("#")]
    return lines[0].split(",")


def run_cli(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def assert_bad_input(capsys, outputs, *argv, words=None):
    status, out, err = run_cli(capsys, *argv)
    assert status == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in err
    if words:
        assert words in lines[0], lines[0]
    for path in outputs:
        assert not Path(path).exists(), f"{path} written despite the error"
        leftovers = list(Path(path).parent.glob(f".{Path(path).stem}*"))
        assert not leftovers, leftovers


def test_simulate_steps(tmp_path, capsys):
    out = tmp_path / "sim.csv"
    status, stdout, err = run_cli(capsys, "simulate", "--steps", "0:0,0.5:5,1.5:0",
                                  "--duration", "3", "--dt", "0.02", "--out", out)
    assert status == 0, err
    assert "simulated" in stdout and str(out) in stdout
    assert header(out) == SIM_COLUMNS
    log = read_log(out)
    np.testing.assert_allclose(log.time, np.arange(151) * 0.02)
    assert log.voltage[int(0.5 / 0.02)] == 5.0 and log.voltage[0] == 0.0
    assert np.nanmax(log.channels["position_mm"]) > 7.5


def test_simulate_input_replays_log_grid(tmp_path, capsys):
    source = tmp_path / "rig.csv"
    source.write_text("# supply_V: 10\ntime_s,duty,position_mm,extra\n"
                      "0,0,0.0,a\n0.1,0.25,,b\n0.13,0.25,0.5,c\n0.7,0,1.0,d\n2.0,0,,e\n")
    out = tmp_path / "replay.csv"
    plot = tmp_path / "fig" / "replay.png"
    status, _, err = run_cli(capsys, "simulate", "--input", source, "--out", out, "--plot", plot)
    assert status == 0, err
    replay = read_log(out)
    np.testing.assert_array_equal(replay.time, [0, 0.1, 0.13, 0.7, 2.0])
    np.testing.assert_allclose(replay.voltage, [0, 5, 5, 0, 0])   # 10 V · √0.25
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Same states as the library on the same grid.
    from sma_casadi.parameters import preset
    from sma_casadi.simulator import simulate

    direct = simulate(preset("paper"), replay.time, replay.voltage)
    np.testing.assert_allclose(replay.channels["temperature_C"], direct.temperature, rtol=1e-12)


def test_simulate_uses_parameter_options(tmp_path, capsys):
    params = tmp_path / "wire.toml"
    params.write_text("stroke = 0.004\n")
    out = tmp_path / "sim.csv"
    status, _, err = run_cli(capsys, "simulate", "--steps", "0:6", "--duration", "2",
                             "--params", params, "--set", "h0=45", "--out", out)
    assert status == 0, err
    assert np.nanmax(read_log(out).channels["position_mm"]) == pytest.approx(4.0, abs=0.05)


BAD_SIMULATE = {
    "missing input": (["--input", "{tmp}/none.csv"], "file not found"),
    "bad csv": (["--input", "{tmp}/bad.csv"], "row 3, column voltage_V"),
    "bad steps": (["--steps", "0:0,1", "--duration", "2"], "--steps"),
    "decreasing steps": (["--steps", "1:0,0:1", "--duration", "2"], "strictly increasing"),
    "steps without duration": (["--steps", "0:5"], "--duration"),
    "negative duration": (["--steps", "0:5", "--duration", "-1"], "positive"),
    "zero dt": (["--steps", "0:5", "--duration", "1", "--dt", "0"], "positive"),
    "input and steps": (["--steps", "0:5", "--input", "{tmp}/bad.csv"], "not allowed"),
    "unknown preset": (["--steps", "0:5", "--duration", "1", "--preset", "nope"], "nope"),
    "bad override": (["--steps", "0:5", "--duration", "1", "--set", "h0=x"], "not a number"),
    "unknown override": (["--steps", "0:5", "--duration", "1", "--set", "foo=1"], "foo"),
    "invalid value": (["--steps", "0:5", "--duration", "1", "--set", "volume=0"], "positive"),
    "missing params": (["--steps", "0:5", "--duration", "1", "--params", "{tmp}/p.toml"],
                       "not found"),
    "non-numeric dt": (["--steps", "0:5", "--duration", "1", "--dt", "fast"], "--dt"),
}


@pytest.mark.parametrize("case", sorted(BAD_SIMULATE))
def test_simulate_bad_input(tmp_path, capsys, case):
    (tmp_path / "bad.csv").write_text("time_s,voltage_V\n0,1\n1,volts\n")
    args, words = BAD_SIMULATE[case]
    out, plot = tmp_path / "sim.csv", tmp_path / "sim.png"
    argv = ["simulate", *[a.format(tmp=tmp_path) for a in args], "--out", out, "--plot", plot]
    assert_bad_input(capsys, [out, plot], *argv, words=words)


def test_missing_subcommand_and_out(tmp_path, capsys):
    assert_bad_input(capsys, [], "frobnicate")
    assert_bad_input(capsys, [], "simulate", "--steps", "0:5", "--duration", "1")


def test_console_script(tmp_path):
    """The installed entry point: success, then the error contract across a real process."""
    out = tmp_path / "sim.csv"
    good = subprocess.run([str(CONSOLE_SCRIPT), "simulate", "--steps", "0:5", "--duration",
                           "0.5", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert good.returncode == 0, good.stderr
    assert header(out) == SIM_COLUMNS
    bad_out = tmp_path / "bad.csv"
    bad = subprocess.run([str(CONSOLE_SCRIPT), "simulate", "--input", str(tmp_path / "no.csv"),
                          "--out", str(bad_out)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("error: ")
    assert "Traceback" not in bad.stderr
    assert not bad_out.exists()


def test_bench_writes_json_and_trajectories(tmp_path, capsys):
    out, trajectories = tmp_path / "B.json", tmp_path / "traj"
    status, stdout, err = run_cli(capsys, "bench", "--controllers", "pid,cascade", "--freqs",
                                  "0.2", "--duration", "5", "--out", out,
                                  "--trajectories", trajectories, "--quiet")
    assert status == 0, err
    bench = json.loads(out.read_text())
    assert set(bench) >= {"settings", "machine", "rows"}
    assert set(bench["machine"]) >= {"cpu", "python", "casadi"}
    assert [(r["controller"], r["freq_hz"]) for r in bench["rows"]] == [("pid", 0.2),
                                                                         ("cascade", 0.2)]
    for row in bench["rows"]:
        assert set(row) >= {"controller", "freq_hz", "rmse_mm", "max_abs_error_mm",
                            "max_temperature_C", "energy_J", "solve_time_ms"}
        assert set(row["solve_time_ms"]) >= {"median", "p99", "max"}
        assert all(np.isfinite(row[k]) for k in ("rmse_mm", "max_abs_error_mm",
                                                 "max_temperature_C", "energy_J"))
        assert row["energy_J"] > 0
    for name in ("pid", "cascade"):
        path = trajectories / f"{name}_0.2.csv"
        assert header(path) == TRAJECTORY_COLUMNS
        columns = np.genfromtxt(path, delimiter=",", names=True)
        assert len(columns) == 500   # 5 s at 10 ms
        np.testing.assert_allclose(columns["time_s"][:3], [0.0, 0.01, 0.02])
        np.testing.assert_allclose(columns["reference_mm"],
                                   4 + 3 * np.sin(2 * np.pi * 0.2 * columns["time_s"]),
                                   atol=1e-12)
        assert columns["voltage_V"].min() >= 0 and columns["voltage_V"].max() <= 10
    cascade = np.genfromtxt(trajectories / "cascade_0.2.csv", delimiter=",", names=True)
    assert cascade["temperature_C"].max() <= 90 + 2.0


BAD_BENCH = {
    "unknown controller": (["--controllers", "pid,magic"], "magic"),
    "negative frequency": (["--freqs", "-0.2"], "positive"),
    "non-numeric frequency": (["--freqs", "0.2,fast"], "--freqs"),
    "tmax below ambient": (["--tmax", "20"], "ambient"),
    "missing gains file": (["--gains", "{tmp}/GAINS.json"], "not found"),
    "bad gains file": (["--gains", "{tmp}/broken.json"], "kp"),
    "zero vmax": (["--vmax", "0"], "--vmax"),
}


@pytest.mark.parametrize("case", sorted(BAD_BENCH))
def test_bench_bad_input(tmp_path, capsys, case):
    (tmp_path / "broken.json").write_text(json.dumps({"controller": "pid", "gains": {"ki": 1}}))
    args, words = BAD_BENCH[case]
    out, trajectories = tmp_path / "B.json", tmp_path / "traj"
    argv = ["bench", "--freqs", "0.2", "--duration", "2", *[a.format(tmp=tmp_path) for a in args],
            "--out", out, "--trajectories", trajectories, "--quiet"]
    assert_bad_input(capsys, [out], *argv, words=words)
    assert not trajectories.exists()


def test_unwritable_outputs(tmp_path, capsys):
    """An output path the file system refuses: exit 2, one line, no other output left."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory\n")
    out, plot = tmp_path / "sim.csv", blocker / "sim.png"
    assert_bad_input(capsys, [out], "simulate", "--steps", "0:5", "--duration", "0.5",
                     "--out", blocker / "sim.csv", words="cannot write")
    assert_bad_input(capsys, [out], "simulate", "--steps", "0:5", "--duration", "0.5",
                     "--out", out, "--plot", plot, words="cannot write")
    bench_out = tmp_path / "B.json"
    assert_bad_input(capsys, [bench_out], "bench", "--controllers", "pid", "--freqs", "0.2",
                     "--duration", "1", "--out", bench_out, "--trajectories", blocker / "traj",
                     "--quiet", words="cannot write")


def test_bench_help_shows_the_sweep_options(capsys):
    with pytest.raises(SystemExit) as done:
        main(["bench", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for option in ("--plant", "--plant-params", "--monte-carlo", "--spread", "--seed",
                   "--jobs", "--scheduler", "--checkpoint", "--resume", "--quiet"):
        assert option in text, option
    assert "--monte-carlo 100 --spread" in text          # an example in the epilog


def test_bench_records_the_worker_count(tmp_path, capsys):
    out = tmp_path / "B.json"
    status, stdout, err = run_cli(capsys, "bench", "--controllers", "pid", "--freqs", "0.5",
                                  "--duration", "2", "--out", out, "--quiet", "--jobs", "1")
    assert status == 0, err
    assert json.loads(out.read_text())["settings"]["workers"] == 1
    assert "1 worker(s)" in stdout and "alone on its core" in stdout
    assert not (tmp_path / "B.json.jsonl").exists()


def test_the_command_line_runs_blas_on_one_thread_unless_told_otherwise():
    # set before numpy loads (BLAS reads it once): the package's names load lazily
    import os

    code = ("import os, sys; import sma_casadi.cli; import numpy; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert run.stdout.split() == ["1", "1"], run.stderr
    told = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**env, "OPENBLAS_NUM_THREADS": "2"})
    assert told.stdout.split()[0] == "2", told.stderr
    lazy = subprocess.run([sys.executable, "-c", "import sys, sma_casadi; "
                           "print('numpy' in sys.modules, sma_casadi.preset('paper').h0 > 0)"],
                          capture_output=True, text=True, env=env)
    assert lazy.stdout.split() == ["False", "True"], lazy.stderr


def test_bench_json_records_the_gains_given_and_the_controllers_model(tmp_path):
    # tuned and SIMC rows of the same controller must be told apart from the file alone
    from sma_casadi.controllers import CascadeGains, PIDGains, save_gains
    from sma_casadi.parameters import preset, save_parameters

    gains = CascadeGains(outer=PIDGains(8.0, 40.0), inner=PIDGains(0.5, 100.0))
    save_gains(tmp_path / "g.json", "cascade", gains)
    save_parameters(preset("paper").replace(h0=45.0), tmp_path / "model.toml")
    for name, extra in (("simc", []), ("tuned", ["--gains", str(tmp_path / "g.json"),
                                                 "--params", str(tmp_path / "model.toml")])):
        assert main(["bench", "--controllers", "cascade", "--freqs", "0.5", "--duration", "4",
                     "--jobs", "1", "--quiet", "--out", str(tmp_path / f"{name}.json"),
                     *extra]) == 0
    simc = json.loads((tmp_path / "simc.json").read_text())["settings"]
    tuned = json.loads((tmp_path / "tuned.json").read_text())["settings"]
    assert simc["gains"] == {} and "parameters_file" not in simc["model"]
    assert tuned["gains"]["cascade"] == gains.to_dict()
    assert tuned["model"]["parameters_file"] == str(tmp_path / "model.toml")
    assert tuned["model"]["parameters"]["h0"] == 45.0 != simc["model"]["parameters"]["h0"]

"""``bench`` as a sweep: executors give identical rows, resume, plug-in plants, Monte-Carlo,
the oracle started from the best run."""

import json
from pathlib import Path

import numpy as np
import pytest

from sma_casadi.bench import BenchSettings, run_benchmark, run_monte_carlo
from sma_casadi.cli import main
from sma_casadi.parallel import make_executor, read_checkpoint
from sma_casadi.parameters import preset

PARAMS = preset("paper")
SMALL = BenchSettings(controllers=("pid", "cascade"), freqs=(0.5, 1.0), duration=2.0,
                      timing_samples=20)

GOOD_PLANT = '''
from sma_casadi.parameters import preset
from sma_casadi.plants import ModelPlant


class Coarse:
    """The paper's wire with a position sensor of 0.25 mm resolution."""

    def __init__(self, sample_time):
        self.plant = ModelPlant(preset("paper"), sample_time)

    def reset(self):
        return self.coarse(self.plant.reset())

    def step(self, voltage_V):
        return self.coarse(self.plant.step(voltage_V))

    @staticmethod
    def coarse(m):
        return dict(m, position_mm=0.25 * round(m["position_mm"] / 0.25))


def make(sample_time):
    return Coarse(sample_time)


class Broken(Coarse):
    def step(self, voltage_V):
        if self.plant.state[0] > 40:
            raise OSError("serial port closed")
        return super().step(voltage_V)


def broken(sample_time):
    return Broken(sample_time)


class Blind(Coarse):
    def step(self, voltage_V):
        m = super().step(voltage_V)
        m["temperature_C"] = float("nan")
        return m


def blind(sample_time):
    return Blind(sample_time)
'''


def rmse(result):
    return [(r.controller, r.freq_hz, r.rmse_mm, r.max_temperature_C) for r in result.rows]


@pytest.fixture(scope="module")
def serial():
    return run_benchmark(SMALL, PARAMS, progress=None, keep_runs=False)


def test_process_pool_and_dask_give_identical_rows(serial):
    with make_executor(jobs=2) as executor:
        pooled = run_benchmark(SMALL, PARAMS, progress=None, executor=executor,
                               keep_runs=False, workers=2)
    assert rmse(pooled) == rmse(serial)          # bit for bit
    assert pooled.to_json()["settings"]["workers"] == 2
    assert serial.to_json()["settings"]["workers"] == 1
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with make_executor(scheduler=cluster.scheduler_address) as executor:
            dask = run_benchmark(SMALL, PARAMS, progress=None, executor=executor,
                                 keep_runs=False)
    assert rmse(dask) == rmse(serial)
    assert dask.workers == 2


def test_resume_after_an_interruption_gives_one_runs_result(tmp_path, serial):
    checkpoint = tmp_path / "run.jsonl"
    run_benchmark(SMALL, PARAMS, progress=None, checkpoint=checkpoint, keep_runs=False)
    lines = checkpoint.read_text().splitlines()
    assert len(lines) == 4 and len(read_checkpoint(checkpoint)) == 4
    # A crash after two tasks, in the middle of writing the third line.
    checkpoint.write_text("\n".join(lines[:2]) + "\n" + lines[2][:25])
    kept = read_checkpoint(checkpoint)
    resumed = run_benchmark(SMALL, PARAMS, progress=None, checkpoint=checkpoint, resume=True,
                            keep_runs=False)
    assert rmse(resumed) == rmse(serial)
    done = read_checkpoint(checkpoint)
    assert len(done) == 4 and all(done[k] == v for k, v in kept.items())
    # Other settings are other tasks: nothing of the checkpoint is reused.
    other = run_benchmark(BenchSettings(controllers=("pid",), freqs=(0.5,), duration=3.0,
                                        timing_samples=20), PARAMS, progress=None,
                          checkpoint=checkpoint, resume=True, keep_runs=False)
    assert other.rows[0].rmse_mm != serial.rows[0].rmse_mm


def run_cli(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def assert_refused(capsys, argv, words, absent):
    status, out, err = run_cli(capsys, *argv)
    assert status == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert words in lines[0], lines[0]
    for path in absent:
        assert not Path(path).exists(), path
    return lines[0]


@pytest.fixture
def plugin(tmp_path):
    path = tmp_path / "rig.py"
    path.write_text(GOOD_PLANT)
    return path


def test_plugin_plant_trajectories_hold_what_it_reported(tmp_path, capsys, plugin):
    out, traj = tmp_path / "B.json", tmp_path / "traj"
    status, _, err = run_cli(capsys, "bench", "--controllers", "cascade", "--freqs", "0.5",
                             "--duration", "2", "--plant", f"{plugin}:make", "--out", out,
                             "--trajectories", traj, "--quiet", "--jobs", "1")
    assert status == 0, err
    bench = json.loads(out.read_text())
    assert bench["settings"]["plant"] == {"plugin": f"{plugin}:make"}
    position = np.genfromtxt(traj / "cascade_0.5.csv", delimiter=",", names=True)["position_mm"]
    np.testing.assert_array_equal(position, 0.25 * np.round(position / 0.25))
    assert len(set(position.tolist())) > 3
    assert not (tmp_path / "B.json.jsonl").exists()     # the default checkpoint is removed


@pytest.mark.parametrize("factory, words", [("broken", "raised OSError: serial port closed"),
                                            ("blind", "'temperature_C' is nan"),
                                            ("nothing", "has no nothing")])
def test_bad_plugin_is_one_line(tmp_path, capsys, plugin, factory, words):
    out, traj = tmp_path / "B.json", tmp_path / "traj"
    line = assert_refused(capsys, ["bench", "--controllers", "cascade", "--freqs", "0.5",
                                   "--duration", "2", "--plant", f"{plugin}:{factory}",
                                   "--out", out, "--trajectories", traj, "--quiet",
                                   "--jobs", "1"], words, [out, traj, f"{out}.jsonl"])
    assert str(plugin) in line


def test_plant_params_is_the_plant_and_the_controllers_keep_their_model(tmp_path, capsys):
    plant = tmp_path / "plant.toml"
    plant.write_text(f"h0 = {0.85 * PARAMS.h0}\n")
    nominal, shifted = tmp_path / "A.json", tmp_path / "B.json"
    common = ["bench", "--controllers", "cascade", "--freqs", "0.5", "--duration", "2",
              "--quiet", "--jobs", "1"]
    assert run_cli(capsys, *common, "--out", nominal)[0] == 0
    assert run_cli(capsys, *common, "--plant-params", plant, "--out", shifted)[0] == 0
    a, b = (json.loads(p.read_text()) for p in (nominal, shifted))
    assert b["settings"]["plant"]["parameters"]["h0"] == pytest.approx(0.85 * PARAMS.h0)
    assert b["rows"][0]["rmse_mm"] != a["rows"][0]["rmse_mm"]
    # The same as the library with the shifted plant and the nominal model:
    library = run_benchmark(BenchSettings(controllers=("cascade",), freqs=(0.5,), duration=2.0),
                            PARAMS.replace(h0=0.85 * PARAMS.h0), PARAMS, progress=None)
    assert library.rows[0].rmse_mm == b["rows"][0]["rmse_mm"]


BAD = {
    "jobs zero": (["--jobs", "0"], "--jobs"),
    "malformed spread": (["--monte-carlo", "3", "--spread", "h0=ten%"], "not a number"),
    "unknown spread name": (["--monte-carlo", "3", "--spread", "hzero=10%"], "hzero"),
    "spread without monte-carlo": (["--spread", "h0=10%"], "--monte-carlo"),
    "plant and plant-params": (["--plant", "x.py:make", "--plant-params", "p.toml"], "one plant"),
    "missing plug-in file": (["--plant", "nowhere.py:make"], "no file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweep_input(tmp_path, capsys, case):
    args, words = BAD[case]
    out = tmp_path / "B.json"
    assert_refused(capsys, ["bench", "--freqs", "0.5", "--duration", "2", *args, "--out", out,
                            "--quiet"], words, [out, f"{out}.jsonl"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_unreachable_scheduler(tmp_path, capsys, monkeypatch):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "B.json"
    assert_refused(capsys, ["bench", "--freqs", "0.5", "--duration", "2", "--scheduler",
                            "tcp://127.0.0.1:9", "--out", out, "--quiet"], "cannot reach",
                   [out, f"{out}.jsonl"])
    assert list(tmp_path.iterdir()) == []


def test_monte_carlo_rows_summary_table_and_figure(tmp_path, capsys):
    out = tmp_path / "mc.json"
    status, stdout, err = run_cli(capsys, "bench", "--controllers", "pid,cascade", "--freqs",
                                  "0.5", "--duration", "2", "--monte-carlo", "3", "--spread",
                                  "h0=15%,mu_plus=3", "--seed", "4", "--out", out, "--quiet",
                                  "--jobs", "1")
    assert status == 0, err
    bench = json.loads(out.read_text())
    rows = bench["rows"]
    assert [(r["controller"], r["plant"]) for r in rows] == [
        ("pid", 0), ("pid", 1), ("pid", 2), ("cascade", 0), ("cascade", 1), ("cascade", 2)]
    assert len({r["rmse_mm"] for r in rows if r["controller"] == "pid"}) == 3   # 3 wires
    mc = bench["monte_carlo"]
    assert mc["plants"] == 3 and mc["seed"] == 4
    assert [s["name"] for s in mc["spreads"]] == ["h0", "mu_plus"]
    assert all(abs(d["h0"] / PARAMS.h0 - 1) <= 0.15 for d in mc["drawn"])
    summary = {(s["controller"], s["freq_hz"]): s for s in mc["summary"]}
    pid = [r["rmse_mm"] for r in rows if r["controller"] == "pid"]
    assert summary[("pid", 0.5)]["rmse_mm"]["p50"] == pytest.approx(np.median(pid))
    assert 0 <= summary[("cascade", 0.5)]["overheated_fraction"] <= 1
    table = (tmp_path / "mc_montecarlo.md").read_text()
    assert "| pid | 0.5 | 3 |" in table and "worker" in table
    assert (tmp_path / "mc_montecarlo.png").stat().st_size > 1000
    # The library gives the same rows.
    library = run_monte_carlo(BenchSettings(controllers=("pid", "cascade"), freqs=(0.5,),
                                            duration=2.0), PARAMS, "h0=15%,mu_plus=3", 3,
                              seed=4, progress=None)
    assert [r.rmse_mm for r in library.rows] == [r["rmse_mm"] for r in rows]


@pytest.mark.slow
def test_oracle_is_no_worse_than_the_nmpc(tmp_path, capsys):
    out = tmp_path / "B.json"
    status, _, err = run_cli(capsys, "bench", "--controllers", "nmpc,oracle", "--freqs", "1",
                             "--duration", "2", "--out", out, "--quiet", "--jobs", "1")
    assert status == 0, err
    rows = {r["controller"]: r for r in json.loads(out.read_text())["rows"]}
    oracle = rows["oracle"]
    assert oracle["guess_controller"] == "nmpc"
    assert oracle["guess_rmse_mm"] == pytest.approx(rows["nmpc"]["rmse_mm"], rel=1e-6)
    if oracle["improved"]:
        assert oracle["rmse_mm"] < rows["nmpc"]["rmse_mm"]
    else:
        assert "did not improve" in oracle["note"]
        assert oracle["rmse_mm"] <= rows["nmpc"]["rmse_mm"] + 1e-9


def test_several_named_plants_in_one_sweep(tmp_path):
    from sma_casadi.bench import BenchPlant
    from sma_casadi.plants import Delayed, compose, layer, model_plant

    shifted = PARAMS.replace(h0=0.9 * PARAMS.h0)
    plants = [BenchPlant("nominal", PARAMS),
              BenchPlant("delayed", shifted, compose(model_plant(shifted),
                                                     layer(Delayed, samples=1)))]
    settings = BenchSettings(controllers=("cascade",), freqs=(0.5,), duration=2.0,
                             timing_samples=20)
    result = run_benchmark(settings, PARAMS, progress=None, plants=plants)
    assert [r.to_dict()["plant"] for r in result.rows] == ["nominal", "delayed"]
    assert result.rows[0].rmse_mm != result.rows[1].rmse_mm
    names = sorted(p.name for p in result.write_trajectories(tmp_path))
    assert names == ["cascade_0.5_delayed.csv", "cascade_0.5_nominal.csv"]
    # The delayed plant's trajectory is what it reported: the position one sample late.
    delayed = np.genfromtxt(tmp_path / "cascade_0.5_delayed.csv", delimiter=",", names=True)
    assert delayed["position_mm"][0] == delayed["position_mm"][1]

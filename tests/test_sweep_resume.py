"""Resuming a sweep that grew, and checkpoints in strict JSON.

A bench task's key holds only what defines its run, so a sweep resumed with one
more controller or frequency runs only the new tasks (an oracle again only when
its initial guess changed); checkpoint lines parse with strict JSON parsers and
give NaN back where NaN was.
"""

from __future__ import annotations

import json
import math

import pytest

import sma_casadi.bench as bench
from sma_casadi.bench import BenchPlant, BenchSettings, run_benchmark
from sma_casadi.errors import InputError
from sma_casadi.parallel import decode_line, encode_line, read_checkpoint, run_tasks
from sma_casadi.parameters import preset

PARAMS = preset("paper")


def strict(line: str):
    """``json.loads`` as a strict parser (jq, JavaScript) reads it: no NaN, no Infinity."""
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(line, parse_constant=refuse)


def same(a, b) -> bool:
    """Equal, NaN equal to NaN (at the same place)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@pytest.fixture
def ran(monkeypatch):
    """The keys of the bench tasks that actually ran (serial executor: in this process)."""
    keys = []
    real = bench.run_bench_task

    def counted(task):
        keys.append(task.key)
        return real(task)

    monkeypatch.setattr(bench, "run_bench_task", counted)
    return keys


def sweep(controllers, freqs, checkpoint, resume, **options):
    settings = BenchSettings(controllers=controllers, freqs=freqs, duration=2.0,
                             timing_samples=20)
    return run_benchmark(settings, PARAMS, progress=None, checkpoint=checkpoint,
                         resume=resume, keep_runs=options.pop("keep_runs", False), **options)


def rows(result):
    return {(r.controller, r.freq_hz): r.to_dict() for r in result.rows}


def test_grown_sweep_resumed_runs_only_the_new_tasks(tmp_path, ran):
    checkpoint = tmp_path / "sweep.jsonl"
    first = sweep(("pid",), (0.5, 1.0), checkpoint, False)
    assert len(ran) == 2
    ran.clear()
    grown = sweep(("pid", "cascade"), (0.5, 1.0, 2.0), checkpoint, True)
    assert sorted(k.split(" #")[0] for k in ran) == [
        "cascade@0.5Hz", "cascade@1.0Hz", "cascade@2.0Hz", "pid@2.0Hz"]
    # The reused rows are the old records as they were, timing columns included.
    for where, row in rows(first).items():
        assert rows(grown)[where] == row
    # A fresh run of the grown sweep gives the same numbers (not the same step times).
    fresh = sweep(("pid", "cascade"), (0.5, 1.0, 2.0), tmp_path / "fresh.jsonl", False)
    for where, row in rows(fresh).items():
        assert rows(grown)[where]["rmse_mm"] == row["rmse_mm"]
        assert rows(grown)[where]["max_temperature_C"] == row["max_temperature_C"]
    ran.clear()
    again = sweep(("pid", "cascade"), (0.5, 1.0, 2.0), checkpoint, True)
    assert ran == []                                    # an unchanged sweep runs nothing
    assert rows(again) == rows(grown)
    # Order of the lists and a shrunk sweep do not matter either.
    assert rows(sweep(("cascade", "pid"), (2.0, 0.5), checkpoint, True)) == {
        w: r for w, r in rows(grown).items() if w[1] in (0.5, 2.0)}
    assert ran == []


def test_a_setting_of_the_run_still_reruns_every_task(tmp_path, ran):
    checkpoint = tmp_path / "sweep.jsonl"
    sweep(("pid",), (0.5,), checkpoint, False)
    ran.clear()
    settings = BenchSettings(controllers=("pid",), freqs=(0.5,), duration=2.0,
                             timing_samples=20, tmax=80.0)
    run_benchmark(settings, PARAMS, progress=None, checkpoint=checkpoint, resume=True,
                  keep_runs=False)
    assert len(ran) == 1
    ran.clear()
    sweep(("pid",), (0.5,), checkpoint, True, model_params=PARAMS.replace(h0=50.0))
    assert len(ran) == 1                                # another model: another task


def test_a_record_without_the_runs_signals_is_rerun_for_trajectories(tmp_path, ran):
    checkpoint = tmp_path / "sweep.jsonl"
    sweep(("pid",), (0.5, 1.0), checkpoint, False)            # rows only
    ran.clear()
    kept = sweep(("pid",), (0.5, 1.0), checkpoint, True, keep_runs=True)
    assert len(ran) == 2 and len(kept.runs) == 2           # the records lacked the signals
    ran.clear()
    again = sweep(("pid",), (0.5, 1.0), checkpoint, True)      # rows only: records with runs do
    assert ran == [] and rows(again) == rows(kept)
    assert len(read_checkpoint(checkpoint)) == 2


RIG = """
import math


class Wire:
    def __init__(self, sample_time):
        self.decay = math.exp(-sample_time / 0.8)

    def reset(self):
        self.temperature = 25.0
        return self.measure()

    def step(self, voltage_V):
        target = 25.0 + GAIN * voltage_V ** 2
        self.temperature = target + (self.temperature - target) * self.decay
        return self.measure()

    def measure(self):
        fraction = 1 / (1 + math.exp(-(self.temperature - 70.0) / 5.0))
        return {"position_mm": 8.0 * fraction, "temperature_C": self.temperature}


def make(sample_time):
    return Wire(sample_time)
"""


def test_an_edited_plug_in_is_another_plant_to_resume(tmp_path, ran, monkeypatch):
    from sma_casadi.plants import load_plant

    monkeypatch.chdir(tmp_path)
    (tmp_path / "rig.py").write_text("GAIN = 6.0\n" + RIG)
    checkpoint = tmp_path / "sweep.jsonl"
    first = sweep(("pid",), (0.5,), checkpoint, False, plant=load_plant("rig.py:make"))
    # the same file again: resumed from the checkpoint, nothing runs
    ran.clear()
    again = sweep(("pid",), (0.5,), checkpoint, True, plant=load_plant("rig.py:make"))
    assert ran == [] and rows(again) == rows(first)
    # the file edited (another wire behind the same spec): its task runs again
    (tmp_path / "rig.py").write_text("GAIN = 2.0\n" + RIG)
    edited = sweep(("pid",), (0.5,), checkpoint, True, plant=load_plant("rig.py:make"))
    assert len(ran) == 1
    assert rows(edited)[("pid", 0.5)]["rmse_mm"] != rows(first)[("pid", 0.5)]["rmse_mm"]


def test_an_oracles_key_holds_its_initial_guess():
    settings = BenchSettings(controllers=("pid", "oracle"), freqs=(0.5,), duration=2.0)
    plants = [BenchPlant("nominal", PARAMS)]

    def oracle_key(guesses):
        tasks = bench._tasks(settings, plants, PARAMS, None, False, {}, None, guesses=guesses)
        return tasks[0].key

    guess = {("nominal", 0.5): (0.1, "pid", [1.0, 2.0, 3.0])}
    assert oracle_key(guess) == oracle_key({("nominal", 0.5): (0.1, "pid", [1.0, 2.0, 3.0])})
    assert oracle_key(guess) != oracle_key({("nominal", 0.5): (0.1, "pid", [1.0, 2.0, 3.5])})
    assert oracle_key(guess) != oracle_key({("nominal", 0.5): (0.1, "cascade", [1.0, 2.0, 3.0])})
    assert oracle_key(guess) != oracle_key({})
    # The other stage's keys do not move with the sweep's list of controllers.
    alone = bench._tasks(BenchSettings(controllers=("pid",), freqs=(0.5,), duration=2.0),
                         plants, PARAMS, None, False, {}, None)
    both = bench._tasks(settings, plants, PARAMS, None, False, {}, None)
    assert [t.key for t in alone] == [t.key for t in both]
    assert [t.seed for t in alone] == [t.seed for t in both]


@pytest.fixture
def quick_oracle(monkeypatch):
    """The registry's oracle replaced by a PID that only notes its guess (no Ipopt): the
    bench's staging and keys are under test here, not the oracle."""
    from types import SimpleNamespace

    mpc_oracle = pytest.importorskip("mpc.oracle")
    guesses = []

    def factory(name, model_params, limits, gains=None, guess_voltage=None, reference=None):
        guesses.append(None if guess_voltage is None else list(guess_voltage))
        controller = bench.pid_factory("pid", model_params, limits)
        controller.solution = SimpleNamespace(status="quick", improved=False, guess_rmse_mm=0.0)
        return controller

    monkeypatch.setattr(mpc_oracle, "bench_factory", factory)
    return guesses


def test_oracle_reruns_only_when_its_guess_changed(tmp_path, ran, quick_oracle):
    checkpoint = tmp_path / "sweep.jsonl"

    def run(controllers, freqs):
        settings = BenchSettings(controllers=controllers, freqs=freqs, duration=2.0,
                                 timing_samples=20)
        return rows(run_benchmark(settings, PARAMS, progress=None, checkpoint=checkpoint,
                                  resume=True, keep_runs=False))

    def names():
        done = sorted(k.split(" #")[0] for k in ran)
        ran.clear()
        return done

    first = run(("pid", "oracle"), (0.5,))
    assert names() == ["oracle@0.5Hz", "pid@0.5Hz"]
    assert first[("oracle", 0.5)]["guess_controller"] == "pid"
    more = run(("pid", "oracle"), (0.5, 0.05))                 # one more frequency
    assert names() == ["oracle@0.05Hz", "pid@0.05Hz"]
    assert more[("oracle", 0.5)] == first[("oracle", 0.5)]
    # One more controller: in these 2 s runs the cascade beats the PID at 0.05 Hz (1.46
    # against 1.72 mm) and not at 0.5 Hz (2.05 against 1.52 mm), so only the oracle at
    # 0.05 Hz has another guess.
    grown = run(("pid", "cascade", "oracle"), (0.5, 0.05))
    assert grown[("oracle", 0.05)]["guess_controller"] == "cascade"
    assert grown[("oracle", 0.5)]["guess_controller"] == "pid"
    assert names() == ["cascade@0.05Hz", "cascade@0.5Hz", "oracle@0.05Hz"]
    assert grown[("oracle", 0.5)] == more[("oracle", 0.5)]
    assert run(("pid", "cascade", "oracle"), (0.5, 0.05)) == grown and names() == []
    # Each oracle got the best run's voltage, and a fresh run of the grown sweep the same.
    resumed = quick_oracle[-1]
    quick_oracle.clear()
    settings = BenchSettings(controllers=("pid", "cascade", "oracle"), freqs=(0.5, 0.05),
                             duration=2.0, timing_samples=20)
    fresh = rows(run_benchmark(settings, PARAMS, progress=None, keep_runs=False))
    assert quick_oracle[-1] == resumed
    assert {w: r["rmse_mm"] for w, r in fresh.items()} == {
        w: r["rmse_mm"] for w, r in grown.items()}


NON_FINITE = {"key": "k", "result": {
    "row": {"rmse_mm": math.nan, "energy_J": math.inf, "guess_controller": None},
    "signal": [math.nan] * 4, "mixed": [1.0, math.nan, -math.inf, None],
    "nested": [[math.nan, 2.0], {"a/b": math.inf, "c~d": [math.nan]}], "none": None}}


def test_checkpoint_line_is_strict_json_and_round_trips_non_finite_numbers():
    line = encode_line(NON_FINITE)
    document = strict(line)                               # jq and JavaScript read it
    assert document["result"]["row"] == {"rmse_mm": None, "energy_J": None,
                                         "guess_controller": None}
    assert same(decode_line(line), NON_FINITE)            # NaN where NaN was, None where None
    for bare in (math.nan, [math.nan, math.inf], -math.inf, [], {}, None, "NaN"):
        assert same(decode_line(encode_line({"key": "k", "result": bare}))["result"], bare)
    assert "nonfinite" not in encode_line({"key": "k", "result": {"x": 1.0}})


def nan_task(task):
    """A task whose result holds NaN and infinity (a failed run's metrics)."""
    return {"rmse_mm": math.nan if task["x"] else 1.0, "peak": math.inf,
            "signal": [math.nan, float(task["x"])], "note": None}


def test_run_tasks_checkpoint_with_nan_resumes_to_the_same_results(tmp_path):
    path = tmp_path / "run.jsonl"
    tasks = [{"key": f"x={x}", "x": x} for x in (0, 1, 2)]
    fresh = run_tasks(tasks, nan_task, checkpoint=path, progress=False)
    for line in path.read_text().splitlines():
        strict(line)
    resumed = run_tasks(tasks, lambda task: pytest.fail("nothing to rerun"), checkpoint=path,
                        resume=True, progress=False)
    assert same(resumed, fresh) and math.isnan(fresh[1]["rmse_mm"])
    assert same(list(read_checkpoint(path).values()), fresh)


def test_old_checkpoint_with_nan_tokens_is_read_and_rewritten_strict(tmp_path):
    path = tmp_path / "old.jsonl"
    path.write_text('{"key": "x=1", "result": {"rmse_mm": NaN, "peak": Infinity, '
                    '"signal": [NaN, 1.0], "note": null}}\n')
    done = read_checkpoint(path)
    assert same(done["x=1"], nan_task({"x": 1}))
    tasks = [{"key": f"x={x}", "x": x} for x in (1, 2)]
    results = run_tasks(tasks, nan_task, checkpoint=path, resume=True, progress=False)
    assert same(results, [nan_task(t) for t in tasks])
    for line in path.read_text().splitlines():
        strict(line)                                      # the resume rewrote it strict


def test_bad_nonfinite_notes_are_one_line(tmp_path):
    path = tmp_path / "bad.jsonl"
    path.write_text('{"key": "a", "result": {"x": 1.0}, '
                    '"nonfinite": [{"pointer": "/y", "value": "NaN"}]}\n'
                    '{"key": "b", "result": 2}\n')
    with pytest.raises(InputError, match=r"bad.jsonl:1: bad nonfinite notes"):
        read_checkpoint(path)


def test_bench_checkpoint_with_nan_signals_is_strict(tmp_path):
    checkpoint = tmp_path / "sweep.jsonl"
    first = sweep(("pid",), (0.5,), checkpoint, False, keep_runs=True)
    (line,) = checkpoint.read_text().splitlines()
    document = strict(line)
    assert set(document["result"]["run"]["inner_reference"]) == {None}  # pid: no inner loop
    record = read_checkpoint(checkpoint)[document["key"]]
    assert all(math.isnan(v) for v in record["run"]["inner_reference"])
    resumed = sweep(("pid",), (0.5,), checkpoint, True, keep_runs=True)
    run, again = first.runs[("pid", 0.5)], resumed.runs[("pid", 0.5)]
    assert same(run.inner_reference.tolist(), again.inner_reference.tolist())
    assert rows(resumed) == rows(first)

"""The executor seam: serial, process pool and Dask give identical results; checkpoint/resume."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from sma_casadi.errors import InputError
from sma_casadi.parallel import (
    SerialExecutor,
    TaskError,
    TaskFailure,
    make_executor,
    read_checkpoint,
    run_tasks,
    worker_cache,
)
from sma_casadi.parameters import preset
from sma_casadi.plants import ModelPlant

TASKS = [{"key": f"h0={h0}", "h0": h0} for h0 in (40.0, 55.0, 70.0, 85.0, 100.0)]
CALLS = []


def simulate(task):
    """A short open-loop step of the paper's wire with the task's h0 (deterministic)."""
    params = preset("paper").replace(h0=task["h0"])
    plant = worker_cache(("plant", task["h0"]), lambda: ModelPlant(params, 0.01))
    plant.reset()
    positions = [plant.step(4.0)["position_mm"] for _ in range(40)]
    return {"h0": task["h0"], "final_mm": positions[-1], "mean_mm": sum(positions) / 40}


def counted(task):
    CALLS.append(task["key"])
    if task.get("interrupt"):
        raise KeyboardInterrupt
    return simulate(task)


def dies(task):
    if task["h0"] == 70.0:
        os._exit(3)
    return simulate(task)


def fragile(task):
    if task["h0"] == 70.0:
        raise RuntimeError("the wire snapped\nsecond line")
    return simulate(task)


@pytest.fixture(scope="module")
def serial():
    return run_tasks(TASKS, simulate, SerialExecutor(), progress=False)


def test_serial_and_two_processes_identical(serial):
    with make_executor(jobs=2) as executor:
        parallel = run_tasks(TASKS, simulate, executor, progress=False)
    assert parallel == serial
    assert [r["h0"] for r in serial] == [t["h0"] for t in TASKS]  # task order


def test_checkpoint_lines_and_plain_progress(tmp_path, serial, capsys):
    path = tmp_path / "run.jsonl"
    results = run_tasks(TASKS, simulate, checkpoint=path, progress=True, desc="sweep")
    assert results == serial
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [line["key"] for line in lines] == [t["key"] for t in TASKS]
    err = capsys.readouterr().err.splitlines()  # not a terminal: one line per task
    assert len(err) == len(TASKS) and err[0].startswith("sweep: 1/5 h0=40.0 done")


def test_resume_after_interrupt_skips_finished_tasks(tmp_path, serial):
    path = tmp_path / "run.jsonl"
    interrupted = [dict(t) for t in TASKS]
    interrupted[2]["interrupt"] = True
    CALLS.clear()
    with pytest.raises(KeyboardInterrupt):
        run_tasks(interrupted, counted, checkpoint=path, progress=False)
    assert sorted(read_checkpoint(path)) == ["h0=40.0", "h0=55.0"]
    with open(path, "a") as stream:  # a crash in the middle of writing a line
        stream.write('{"key": "h0=70.0", "res')
    CALLS.clear()
    resumed = run_tasks(TASKS, counted, checkpoint=path, resume=True, progress=False)
    assert resumed == serial
    assert CALLS == ["h0=70.0", "h0=85.0", "h0=100.0"]
    assert list(read_checkpoint(path)) == [t["key"] for t in TASKS]
    CALLS.clear()
    assert run_tasks(TASKS, counted, checkpoint=path, resume=True, progress=False) == serial
    assert CALLS == []


def test_failing_task_is_retried_then_reported(tmp_path):
    path = tmp_path / "run.jsonl"
    with pytest.raises(TaskError, match=r"1 task\(s\) failed.*h0=70.0.*snapped second line"):
        run_tasks(TASKS, fragile, checkpoint=path, progress=False)
    assert "h0=70.0" not in read_checkpoint(path)
    assert any('"error"' in line for line in path.read_text().splitlines())
    results = run_tasks(TASKS, fragile, progress=False, raise_on_failure=False)
    assert isinstance(results[2], TaskFailure) and "RuntimeError" in results[2].error
    assert all(isinstance(r, dict) for i, r in enumerate(results) if i != 2)


def test_dead_worker_is_reported_not_missing():
    with make_executor(jobs=2) as executor:
        results = run_tasks(TASKS, dies, executor, progress=False, raise_on_failure=False)
    assert len(results) == len(TASKS)
    assert isinstance(results[2], TaskFailure) and "BrokenProcessPool" in results[2].error
    assert all(isinstance(r, dict | TaskFailure) for r in results)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def as_numpy(task):
    return {"h0": np.float64(task["h0"]), "values": np.arange(2.0)}


def test_numpy_results_and_progress_bar():
    pytest.importorskip("tqdm")
    terminal = _Terminal()
    results = run_tasks(TASKS, as_numpy, progress=True, stream=terminal, desc="bar")
    assert results[0] == {"h0": 40.0, "values": [0.0, 1.0]}
    assert "bar: 100%" in terminal.getvalue() and "5/5" in terminal.getvalue()
    results = run_tasks(TASKS, unserialisable, progress=False, raise_on_failure=False)
    assert all("not JSON" in r.error for r in results)


def unserialisable(task):
    return {"plant": object()}


def test_input_errors():
    for jobs in (0, -3, 1.5):
        with pytest.raises(InputError, match="--jobs"):
            make_executor(jobs=jobs)
    assert isinstance(make_executor(jobs=1), SerialExecutor)
    with pytest.raises(InputError, match="two tasks have the key"):
        run_tasks([{"key": "a"}, {"key": "a"}], simulate, progress=False)
    with pytest.raises(InputError, match="no key"):
        run_tasks([{"h0": 1.0}], simulate, progress=False)


def test_unreachable_scheduler_is_one_line():
    pytest.importorskip("dask.distributed")
    with pytest.raises(InputError, match="cannot reach") as err:
        make_executor(scheduler="tcp://127.0.0.1:9", timeout=1)
    assert "\n" not in str(err.value)


def test_dask_cluster_identical(serial):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with make_executor(scheduler=cluster.scheduler_address) as executor:
            results = run_tasks(TASKS, simulate, executor, progress=False)
    assert results == serial

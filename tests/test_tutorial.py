"""The tutorial (docs/tutorial.py, a jupytext percent script) runs end to end."""

import runpy
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.py"


def test_tutorial_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("SMA_TUTORIAL_OUT", str(tmp_path))
    namespace = runpy.run_path(str(TUTORIAL), run_name="__main__")
    assert (tmp_path / "steps.csv").is_file()
    assert (tmp_path / "pid_c" / "sma_pid.c").is_file()
    assert namespace["result"].status == "converged"
    rows = {row.controller: row for row in namespace["bench"].rows}
    assert set(rows) == {"pid", "cascade"} and rows["pid"].rmse_mm < 1.0

"""The benchmark and experiment scripts still import and parse, and the do-mpc one runs.

A script that only runs by hand rots silently when the package it drives changes
(``benchmarks/dompc_comparison.py`` read an NMPC setting that had moved); these
checks catch that without running the long measurements.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted([*ROOT.glob("benchmarks/*.py"), *ROOT.glob("experiments/*.py")])


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"script_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("path", SCRIPTS, ids=[f"{p.parent.name}/{p.name}" for p in SCRIPTS])
def test_script_imports_and_prints_its_help(path, capsys):
    module = _load(path)
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_dompc_comparison_runs_all_three_controllers(tmp_path):
    pytest.importorskip("do_mpc")
    module = _load(ROOT / "benchmarks" / "dompc_comparison.py")
    out = tmp_path / "dompc.json"
    module.main(["--duration", "0.2", "--horizon", "3", "--out", str(out)])
    doc = json.loads(out.read_text())
    for name in ("nmpc", "nmpc_rti", "do_mpc"):
        assert doc[name]["solve_time_ms"]["median"] > 0
    assert doc["ratio_do_mpc_over_nmpc_rti"]["step_median"] > 0


@pytest.mark.parametrize("script", ["nmpc_switch_width.py", "nmpc_robustness.py"])
@pytest.mark.parametrize("item", ["branch_constraints=False", "bogus=1", "rate_weight=oops"])
def test_a_bad_set_stops_before_any_run_with_one_line(script, item, tmp_path, capsys):
    module = _load(ROOT / "experiments" / script)
    out = tmp_path / "out.json"
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--set", item, "--out", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert ": error: --set" in err[-1] and not out.exists()


def test_parse_overrides_builds_the_aliases():
    from mpc.nmpc.settings import parse_overrides

    got = parse_overrides(["max_substeps=8", "switch_smoothing=0.05", 'solver="rti"'])
    assert got["transcription"].max_substeps == 8
    assert got["model"].switch_smoothing == 0.05 and got["solver"] == "rti"


def test_the_scipy_baseline_of_fit_vs_scipy_simulates_the_project_s_model():
    # the baseline is written by hand; at the truth its simulation must leave the
    # synthetic logs' noise (normalised RMS ≈ 1), or the benchmark compares two models
    # (it had broken silently when the parameter vector grew)
    import math

    import numpy as np

    pytest.importorskip("scipy")
    module = _load(ROOT / "benchmarks" / "fit_vs_scipy.py")
    log = module._logs(300)[0]
    theta = np.asarray(module.TRUTH.to_vector(), dtype=float)
    t0 = float(log.channels["temperature_C"][0])
    xi0 = 1 - 0.5 * (1 + math.erf((t0 - module.TRUTH.mu_plus)
                                 / (module.TRUTH.sigma_plus * np.sqrt(2))))
    temperature, xi = module.simulate_rk45(module.make_rhs(theta, log.time, log.voltage),
                                           log, [t0, xi0])
    for model, channel in ((temperature, "temperature_C"),
                           (1e3 * module.TRUTH.stroke * (1 - xi), "position_mm")):
        rms = np.sqrt(np.mean(((model - log.channels[channel]) / module.SIGMA[channel]) ** 2))
        assert 0.7 < rms < 1.5, (channel, rms)

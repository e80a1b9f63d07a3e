"""JSON files of scripts and parameter files hold no NaN or Infinity tokens."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sma_casadi.data import finite_document, json_text
from sma_casadi.parameters import ParameterError, preset, save_parameters

ROOT = Path(__file__).resolve().parent.parent


def strict(text: str):
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def test_json_text_writes_non_finite_numbers_as_null():
    document = {"rmse_mm": math.nan, "std": [1.0, math.inf, -math.inf], "n": np.int64(3),
                "x": np.float64(np.nan), "a": np.array([0.5, np.nan]), "t": (1, None),
                "ok": np.bool_(True), "name": "NaN"}
    assert strict(json_text(document)) == {"rmse_mm": None, "std": [1.0, None, None], "n": 3,
                                           "x": None, "a": [0.5, None], "t": [1, None],
                                           "ok": True, "name": "NaN"}
    assert json_text([1.0], indent=None) == "[1.0]\n"
    assert finite_document(document)["std"] == [1.0, None, None]


def test_full_benchmark_json_with_a_failed_run_is_strict(tmp_path):
    spec = importlib.util.spec_from_file_location("full_benchmark",
                                                  ROOT / "experiments" / "full_benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    row = {"preset": "paper", "scenario": "nominal", "controller": "pid", "freq_hz": 0.5,
           "rmse_mm": math.nan, "max_abs_error_mm": math.nan, "max_temperature_C": 80.0,
           "energy_J": math.inf, "solve_time_ms": {"median": math.nan, "p99": math.nan,
                                                   "max": math.nan},
           "failures": 3, "build_time_s": 0.1, "cold_solve_ms": 0.2}
    record = {"settings": {"presets": ["paper"], "workers": 1, "expansion_per_K": math.nan},
              "machine": {}, "rows": [row]}
    module.write(record, tmp_path)
    document = strict((tmp_path / "full_benchmark.json").read_text())
    assert document["rows"][0]["rmse_mm"] is None and document["rows"][0]["energy_J"] is None


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_parameter_file_refuses_a_non_finite_value(tmp_path, suffix):
    path = tmp_path / f"p{suffix}"
    with pytest.raises(ParameterError, match="parameter h0 must be finite, got nan"):
        save_parameters(preset("paper").replace(h0=math.nan), path)
    assert not path.exists()
    save_parameters(preset("paper"), path)
    if suffix == ".json":
        strict(path.read_text())

"""Files the benchmarks write keep what earlier invocations wrote."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _benchmark(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_optimality_rows_merge_by_setting_algorithm_and_seed(tmp_path):
    write_rows = _benchmark("optimality").write_rows
    path = tmp_path / "optimality.csv"
    write_rows(path, [{"setting": "M_T2", "algo": "d3ql", "seed": s, "ratio": 0.5} for s in (0, 1)])
    # Another scenario, and a rerun of one seed with a new column: nothing else is lost.
    write_rows(path, [{"setting": "M_T1", "algo": "d3ql", "seed": 0, "ratio": 0.7}])
    write_rows(path, [{"setting": "M_T2", "algo": "d3ql", "seed": 1, "ratio": 0.9, "slots": 5}])
    with open(path, newline="") as f:
        rows = {(r["setting"], r["seed"]): r for r in csv.DictReader(f)}
    assert set(rows) == {("M_T2", "0"), ("M_T2", "1"), ("M_T1", "0")}
    assert rows[("M_T2", "0")]["ratio"] == "0.5" and rows[("M_T2", "0")]["slots"] == ""
    assert rows[("M_T2", "1")]["ratio"] == "0.9" and rows[("M_T2", "1")]["slots"] == "5"
    assert rows[("M_T1", "0")]["ratio"] == "0.7"
    assert not list(tmp_path.glob("*.tmp*"))

"""The committed results are what their commands write: each Markdown and CSV summary of
``docs/results`` is regenerated from the committed run records and compared byte for byte, and
the README's main-job table is the committed output of ``sb3-d3ql evaluate``."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from sb3_d3ql.experiments import reproduce
from sb3_d3ql.experiments.presets import PRESETS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _table(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("| ")]


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment", ["convergence", "policy", "discount", "t_b", "v_r", "p3", "E"]
)
def test_a_summary_is_regenerated_from_the_committed_records(tmp_path, experiment):
    shutil.copytree(RESULTS / "runs", tmp_path / "runs")
    result = reproduce.run_experiment(
        experiment, PRESETS["paper"], tmp_path, progress=False, report_only=True
    )
    assert result["pending"] == []
    written = [p for p in result["files"] if p.suffix in (".md", ".csv")]
    assert written
    for path in written:
        assert path.read_text() == (RESULTS / path.name).read_text(), path.name


def test_the_readmes_main_job_table_is_the_committed_output():
    readme = _table((ROOT / "README.md").read_text())
    evaluate = _table((RESULTS / "evaluate.md").read_text())
    assert evaluate and all(row in readme for row in evaluate)

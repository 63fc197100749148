"""End to end: ``sb3-d3ql transfer --quick`` writes its curves, plot and metric table."""

from __future__ import annotations

import csv

from sb3_d3ql.cli import main
from sb3_d3ql.experiments.transfer import SCENARIOS, d3ql_hyperparameters


def test_quick_scenario_2_writes_its_files(tmp_path):
    out = tmp_path / "tl"
    assert (
        main(["transfer", "--scenario", "2", "--quick", "--out", str(out), "--gamma", "0.8"]) == 0
    )
    with (out / "scenario2_curves.csv").open() as f:
        rows = list(csv.DictReader(f))
    names = {r["variant"] for r in rows}
    assert names == {"no transfer", "ET-100", "PT", "hybrid-100"}  # quick: a tenth of 1000
    assert (out / "scenario2_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "scenario2_metrics.md").read_text()
    assert all(f"| {name} |" in table for name in names)
    # Policy transfer starts from the source's greedy policy: PT and hybrid share step 0.
    start = {r["variant"]: r["average_reward"] for r in rows if r["timesteps"] == "0"}
    assert start["PT"] == start["hybrid-100"]
    source_files = sorted(p.name for p in out.glob("source_seed0*"))
    assert source_files == [
        "source_seed0.json",
        "source_seed0.zip",
        "source_seed0_eval.json",
        "source_seed0_experiences.npz",
    ]


def test_hyperparameters_default_to_the_paper_and_accept_overrides():
    defaults = d3ql_hyperparameters()
    params = d3ql_hyperparameters({"gamma": 0.5, "batch_size": None})
    assert defaults["gamma"] != 0.5 and params["gamma"] == 0.5  # an override applies
    assert params.get("batch_size") == defaults.get("batch_size")  # None keeps the default
    assert d3ql_hyperparameters({"batch_size": 64})["batch_size"] == 64
    assert set(SCENARIOS) == {1, 2}

"""Fig. 11 (``sb3-d3ql transfer``): every scheme is a grid run of the zoo entry, from the
Fig. 6a D3QL run of the same seed on M_S; the metrics compare each scheme with D3QL."""

from __future__ import annotations

import math

import pandas as pd
import pytest

import envs
from sb3_d3ql.cli import main
from sb3_d3ql.experiments import grid, runners, transfer
from sb3_d3ql.experiments.presets import PRESETS
from sb3_d3ql.experiments.reproduce import run_experiment
from sb3_d3ql.experiments.runners import RunContext

QUICK = PRESETS["quick"]


@pytest.mark.slow
def test_quick_scenario_2_reuses_the_fig_6a_source_and_writes_its_files(tmp_path, monkeypatch):
    run_experiment("convergence", QUICK, tmp_path, algorithms=["d3ql"], progress=False)
    trained = []
    real = runners.train

    def train(run):  # runners.train(Training) -> (model path, seconds)
        if not run.model_path.is_file():
            trained.append(run.folder)
        return real(run)

    monkeypatch.setattr(runners, "train", train)
    assert main(["transfer", "--scenario", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    runs = pd.read_csv(tmp_path / "transfer2.csv")
    assert len(runs) == len(transfer.SCHEMES) * len(QUICK.seeds)
    assert set(runs["setting"]) == {"M_T2"} and set(runs["scenario"]) == {"M_T2"}
    # The source (Fig. 6a's D3QL on M_S, seed 0) is loaded, not trained: one training per scheme.
    assert len(trained) == len(set(trained)) == len(transfer.SCHEMES)
    curves = pd.read_csv(tmp_path / "transfer2_curves.csv")
    start = curves[curves["point"] == 0].set_index("algorithm")["average_reward"]
    # PT and hybrid start from the source's Q-network: the source's greedy policy on M_T2.
    spec = transfer.build_grid(2, QUICK)["PT"][0]
    source_path = runners.model_path(runners.transfer_source(spec), RunContext(tmp_path / "models"))
    source = runners.load_model("d3ql", source_path)
    target = envs.UAVConfig.scenario("M_T2")
    seed = spec.seed + runners.EVAL_SEED_OFFSET
    expected = envs.evaluate(source, target, QUICK.curve_eval_slots, seed=seed).average_reward
    assert start["PT"] == pytest.approx(expected) and start["hybrid-50"] == pytest.approx(expected)
    assert (tmp_path / "fig11_transfer2.png").read_bytes()[:4] == b"\x89PNG"
    table = (tmp_path / "transfer2.md").read_text()
    assert all(f"| {name} | 1 |" in table for name, _, _ in transfer.SCHEMES)
    counts = ", ".join(f"{name} {n}" for name, _, n in transfer.schemes(QUICK) if n)
    assert f"experience counts scaled by {QUICK.experience_scale} (" in table and counts in table
    # The quick source learned: its network was trained (PT copies a trained network).
    assert source._n_updates > 0
    # A rerun recomputes nothing.
    trained.clear()
    assert main(["transfer", "--scenario", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    assert trained == []


def test_scheme_metrics_compare_each_seed_with_d3ql_of_that_seed():
    def record(scheme, seed, values):
        return {
            "scheme": scheme,
            "seed": seed,
            "curve": [[100 * i, v] for i, v in enumerate(values)],
        }

    records = [
        record("D3QL", 0, [0.1, 0.2, 0.3, 0.4, 0.5]),
        record("D3QL", 1, [0.0, 0.0, 0.1, 0.1, 0.1]),
        record("PT", 0, [0.5, 0.5, 0.6, 0.6, 0.6]),
        record("PT", 1, [0.2, 0.3, 0.3, 0.3, 0.3]),
    ]
    metrics = transfer.scheme_metrics(records, optimum=0.6).set_index(["scheme", "seed"])
    assert metrics.loc[("PT", 0), "jump_start"] == pytest.approx(0.4)
    assert metrics.loc[("PT", 1), "jump_start"] == pytest.approx(0.2)
    assert metrics.loc[("PT", 0), "asymptotic_gain"] == pytest.approx(0.6 - 0.4)
    assert metrics.loc[("PT", 0), "final_ratio"] == pytest.approx(1.0)
    # Threshold 0.9 x 0.6 = 0.54: PT seed 0 reaches it at 200 slots, D3QL never.
    assert metrics.loc[("PT", 0), "slots_to_threshold"] == 200
    assert math.isinf(metrics.loc[("D3QL", 0), "slots_to_threshold"])
    table = transfer.markdown(1, metrics.reset_index(), 0.6, [])
    assert "| PT | 2 |" in table and "1/2 reach it, median 200" in table


def test_the_ratio_at_the_papers_budget_is_the_last_point_at_or_before_it(monkeypatch):
    monkeypatch.setattr(transfer, "EARLY_SLOTS", 200)
    curve = [[0, 0.1], [100, 0.2], [200, 0.3], [300, 0.6]]
    (row,) = transfer.scheme_metrics(
        [{"scheme": "D3QL", "seed": 0, "curve": curve}], optimum=0.6
    ).to_dict("records")
    assert row["early_ratio"] == pytest.approx(0.3 / 0.6)


def test_the_paired_matrix_gives_row_minus_column_seed_by_seed():
    rows = [
        {"scheme": scheme, "seed": seed, "final_ratio": value}
        for scheme, values in (("D3QL", (0.60, 0.62, 0.64)), ("PT", (0.90, 0.93, 0.94)))
        for seed, value in enumerate(values)
    ]
    rows.append({"scheme": "ET-50", "seed": 0, "final_ratio": 0.7})  # one shared seed
    lines = transfer.paired_matrix(pd.DataFrame(rows), "final_ratio").splitlines()
    assert lines[0] == "| row minus column | D3QL | ET-50 | PT |"  # in the order of SCHEMES
    cells = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in lines[2:]}
    pt_minus_d3ql = cells["PT"][0].strip()
    assert pt_minus_d3ql.startswith("+0.303 [+0.") and pt_minus_d3ql.endswith("]")
    assert cells["D3QL"][2].strip().startswith("-0.303 [")
    assert cells["ET-50"][0].strip() == "+0.100"  # n = 1: no interval
    assert cells["PT"][2].strip() == ""  # the diagonal
    # One scheme (a run of some schemes only) has nothing to pair: no matrix.
    alone = pd.DataFrame([r for r in rows if r["scheme"] == "PT"])
    assert transfer.paired_matrix(alone, "final_ratio") == ""


def test_slots_to_threshold_are_paired_over_the_seeds_that_reach_it():
    inf = math.inf
    rows = [
        {"scheme": scheme, "seed": seed, "slots_to_threshold": value}
        for scheme, values in (("D3QL", (80000, inf, 90000)), ("PT", (20000, 30000, 40000)))
        for seed, value in enumerate(values)
    ]
    lines = transfer.paired_matrix(pd.DataFrame(rows), "slots_to_threshold", 0).splitlines()
    cells = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in lines[2:]}
    # Seeds 0 and 2 reach it in both: PT - D3QL = -60000 and -50000.
    assert cells["PT"][0].strip().startswith("-55000 [")
    assert cells["PT"][0].strip().endswith("] (n=2 of 3)")
    table = transfer.markdown(
        1,
        pd.DataFrame(rows).assign(
            initial=0.0,
            final=0.5,
            final_ratio=0.9,
            jump_start=0.0,
            asymptotic_gain=0.0,
            early_ratio=0.8,
        ),
        0.6,
        [],
    )
    assert "## slots to threshold: each scheme minus another, seed by seed" in table


def test_a_scenario_of_some_schemes_states_only_what_they_use(tmp_path):
    result = transfer.run_scenario(1, QUICK, tmp_path, progress=False, algorithms=["d3ql"])
    assert {r["algorithm"] for r in result["records"].values()} == {"d3ql"}
    summary = (tmp_path / "transfer1.md").read_text()
    assert "| D3QL | 1 |" in summary and "| PT |" not in summary
    # No source and no experience counts: no transfer scheme ran.
    assert "source" not in summary and "experience counts" not in summary
    assert "each scheme minus another" not in summary  # one scheme: nothing to pair


def test_bad_scenarios_are_refused():
    with pytest.raises(ValueError, match=r"scenario must be one of \[1, 2\]"):
        transfer.build_grid(3, QUICK)
    with pytest.raises(SystemExit):
        main(["transfer", "--scenario", "3"])


def test_pending_runs_give_exit_code_1(tmp_path, monkeypatch, capsys):
    def partial(scenario, *args, **kwargs):
        return {"records": {}, "pending": ["a", "b"] if scenario == 2 else [], "files": []}

    monkeypatch.setattr(transfer, "run_scenario", partial)
    argv = ["transfer", "--out", str(tmp_path), "--no-progress"]
    assert main([*argv, "--scenario", "1"]) == 0
    assert main([*argv, "--scenario", "1", "2"]) == 1
    err = capsys.readouterr().err
    assert "[transfer2] 2 run(s) pending: the same command resumes them" in err
    assert f"no heartbeat for {grid.GRACE_PERIOD} s" in err


def test_the_final_models_table_gives_each_schemes_scored_ratio():
    records = [
        {"setting": "M_T1", "scheme": scheme, "seed": seed, "average_reward": reward,
         "training_slots": 1000, "train_seconds": 2.0}
        for scheme, rewards in (("D3QL", (0.3, 0.5, 0.55)), ("PT", (0.57, 0.58, 0.6)))
        for seed, reward in enumerate(rewards)
    ]  # fmt: skip
    rows = {
        line.split("|")[2].strip(): [c.strip() for c in line.split("|")[3:-1]]
        for line in transfer.final_models_table(records, optimum=0.6).splitlines()[2:]
        if line.startswith("| ")
    }
    assert rows["D3QL"][:4] == ["3", "0.833", "0.500", "1"]  # median 0.5/0.6; 0.55 >= 0.9 x 0.6
    assert rows["PT"][:4] == ["3", "0.967", "0.950", "3"]
    assert (rows["D3QL"][-1], rows["PT"][-1]) == ("no", "yes")  # median >= 0.95, seeds >= 0.9
    assert transfer.final_models_table([], optimum=0.6) == ""

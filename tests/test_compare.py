"""``sb3-d3ql evaluate``'s pieces: per-slot evaluation envs, table rows."""

from __future__ import annotations

import numpy as np

from envs import evaluate, fixed_speed_policies
from sb3_d3ql.experiments.compare import HEADER, table_row
from sb3_d3ql.zoo import per_slot_hyperparams


def test_evaluation_envs_drop_the_decision_wrappers():
    wrappers = [
        {"envs.wrappers.DecisionWrapper": {"segment": 15, "gamma": 0.99}},
        "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
    ]
    hyperparams = {"env_wrapper": wrappers, "gamma": 0.99}
    per_slot = per_slot_hyperparams(hyperparams)
    assert per_slot == {"env_wrapper": ["sb3_d3ql.zoo.PerSlotEpisodeStatistics"], "gamma": 0.99}
    assert hyperparams["env_wrapper"] == wrappers  # the training entry is untouched
    plain = {"env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics"}
    assert per_slot_hyperparams(plain)["env_wrapper"] == [plain["env_wrapper"]]
    assert per_slot_hyperparams({"gamma": 0.9}) == {"gamma": 0.9}


def test_table_row_reports_the_ratio_to_the_optimum():
    result = evaluate(fixed_speed_policies()["lowest"], n_slots=2_000)
    row = table_row("lowest", result, optimum=0.5)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == HEADER.splitlines()[0].count("|") - 1
    assert float(cells[2]) == np.round(result.average_reward / 0.5, 3)


def test_evaluate_prints_every_policy_against_the_exact_optimum(tmp_path, capsys):
    from envs import UAVDataCollectionEnv
    from sb3_d3ql import D3QL
    from sb3_d3ql.experiments.compare import evaluate_main

    D3QL("MlpPolicy", UAVDataCollectionEnv(), learning_starts=0).learn(50).save(tmp_path / "m")
    assert (
        evaluate_main(
            [
                "--d3ql-model",
                str(tmp_path / "m.zip"),
                "--budget",
                "300",
                "--n-slots",
                "3000",
                "--no-progress",
                "--log-folder",
                str(tmp_path / "logs"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "[exact solutions: " in out and "[Q-learning training: " in out  # phase times
    assert "[D3QL model scored: " in out and "D3QL training" not in out  # loaded, not trained
    lines = [line for line in out.splitlines() if line.startswith("| ")]
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in lines[1:]}
    assert len(rows) == 8 and any(name.startswith("D3QL (") for name in rows)
    assert any(name.startswith("Q-learning (300 slots)") for name in rows)
    optimum = float(rows["exact optimum (average reward)"][1])
    assert abs(optimum - 1.0) < 0.03  # the optimal policy scores its own gain
    for name, cells in rows.items():  # nothing beats the optimum beyond sampling noise
        assert float(cells[1]) < 1.03, name
    assert float(rows["always lowest speed"][0]) > float(rows["always highest speed"][0])


def test_evaluate_labels_a_learner_with_the_slots_it_trained(tmp_path, capsys):
    import re

    from sb3_d3ql.experiments.compare import evaluate_main

    argv = ["--budget", "1", "--n-slots", "500", "--no-progress", "--log-folder", str(tmp_path)]
    assert evaluate_main(argv) == 0
    out = capsys.readouterr().out
    # One decision of 15 m lasts >= 3 slots: more than the 1-slot budget.
    (slots,) = re.findall(r"\| D3QL \((\d+) slots, 1 decisions\) \|", out)
    assert int(slots) >= 3 and "[D3QL training: " in out
    assert "| Q-learning (1 slots) |" in out

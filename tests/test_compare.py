"""``sb3-d3ql evaluate``'s pieces: per-slot policies of zoo runs, table rows."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import yaml

from envs import UAVConfig, evaluate, fixed_speed_policies
from envs.wrappers import HoldPolicy
from sb3_d3ql.compare import HEADER, per_slot_policy, table_row


def write_config(folder, hyperparams):
    folder.mkdir(parents=True)
    with open(folder / "config.yml", "w") as f:
        yaml.dump(OrderedDict(hyperparams), f)  # the way rl-zoo3 saves it


def test_a_run_trained_through_the_decision_wrapper_is_replayed_per_slot(tmp_path):
    model = fixed_speed_policies()["middle"]
    wrappers = [
        {"envs.wrappers.DecisionWrapper": {"segment": 15, "gamma": 0.99}},
        "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
    ]
    write_config(tmp_path / "run", {"env_wrapper": wrappers, "gamma": 0.99})
    policy = per_slot_policy(model, tmp_path / "run", UAVConfig())
    assert isinstance(policy, HoldPolicy) and policy.segment == 15 and policy.policy is model
    write_config(tmp_path / "plain", {"env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics"})
    assert per_slot_policy(model, tmp_path / "plain", UAVConfig()) is model
    assert per_slot_policy(model, tmp_path / "missing", UAVConfig()) is model


def test_table_row_reports_the_ratio_to_the_optimum():
    result = evaluate(fixed_speed_policies()["lowest"], n_slots=2_000)
    row = table_row("lowest", result, optimum=0.5)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == HEADER.splitlines()[0].count("|") - 1
    assert float(cells[2]) == np.round(result.average_reward / 0.5, 3)


def test_evaluate_prints_every_policy_against_the_exact_optimum(tmp_path, capsys):
    from envs import UAVDataCollectionEnv
    from sb3_d3ql import D3QL
    from sb3_d3ql.compare import evaluate_main

    D3QL("MlpPolicy", UAVDataCollectionEnv(), learning_starts=0).learn(50).save(tmp_path / "m")
    assert (
        evaluate_main(
            ["--d3ql-model", str(tmp_path / "m.zip"), "--budget", "300", "--n-slots", "3000"]
        )
        == 0
    )
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in lines[1:]}
    assert len(rows) == 8 and any(name.startswith("D3QL (") for name in rows)
    assert any(name.startswith("Q-learning (300 steps)") for name in rows)
    optimum = float(rows["exact optimum (average reward)"][1])
    assert abs(optimum - 1.0) < 0.03  # the optimal policy scores its own gain
    for name, cells in rows.items():  # nothing beats the optimum beyond sampling noise
        assert float(cells[1]) < 1.03, name
    assert float(rows["always lowest speed"][0]) > float(rows["always highest speed"][0])

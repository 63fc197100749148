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


def test_screen_rows_are_added_whole_keeping_the_earlier_ones_byte_for_byte(tmp_path):
    screen = _benchmark("screen")
    path = tmp_path / "robust.csv"
    first = {name: f"a{i}" for i, name in enumerate(screen.FIELDS)}
    screen.append_row(path, first)
    before = path.read_bytes()
    screen.append_row(path, {**first, "seed": "7"})
    assert path.read_bytes().startswith(before)  # \r\n line ends kept as the csv module wrote
    rows = screen.read_rows(path)
    assert [r["seed"] for r in rows] == [first["seed"], "7"]
    assert not [p for p in tmp_path.iterdir() if p != path]  # no temporary left
    # a run's scores carry more than the columns (execute's eval_slots): those are left out
    screen.append_row(path, {**first, "seed": "8", "eval_slots": 50_000})
    assert [r["seed"] for r in screen.read_rows(path)] == [first["seed"], "7", "8"]


def test_a_scored_screen_run_is_read_back_not_trained_again(tmp_path, monkeypatch):
    import json

    import sb3_d3ql.zoo.train

    screen = _benchmark("screen")
    folder = tmp_path / "run" / "d3ql" / "UAVDataCollection-v0_1"
    folder.mkdir(parents=True)
    scores = {"average_reward": 0.5, "training_slots": 150000, "decisions": 9000}
    (folder / "result.json").write_text(json.dumps(scores))

    def train_model(**kwargs):
        raise AssertionError("a scored run must not be trained again")

    monkeypatch.setattr(sb3_d3ql.zoo.train, "train_model", train_model)
    run = {"folder": str(tmp_path / "run"), "algo": "d3ql", "env_id": "UAVDataCollection-v0"}
    assert screen.execute(run, None, 100) == scores
    assert (folder / "result.json").is_file()


def test_a_scored_screen_run_asked_for_other_eval_slots_is_scored_again(tmp_path, monkeypatch):
    import json

    import envs
    import sb3_d3ql.zoo.train
    from sb3_d3ql import D3QL

    screen = _benchmark("screen")
    folder = tmp_path / "run" / "d3ql" / "UAVDataCollection-v0_1"
    folder.mkdir(parents=True)
    D3QL("MlpPolicy", envs.UAVDataCollectionEnv(), seed=0).save(folder / "UAVDataCollection-v0")
    scores = {"average_reward": 9.0, "training_slots": 150000, "decisions": 9000,
              "eval_slots": 100}  # fmt: skip
    (folder / "result.json").write_text(json.dumps(scores))
    monkeypatch.setattr(sb3_d3ql.zoo.train, "train_model", lambda **kwargs: 1 / 0)
    run = {"folder": str(tmp_path / "run"), "algo": "d3ql", "env_id": "UAVDataCollection-v0",
           "seed": 0}  # fmt: skip
    assert screen.execute(run, envs.UAVConfig.source(), 100) == scores  # as scored
    again = screen.execute(run, envs.UAVConfig.source(), 300)
    assert again["eval_slots"] == 300 and again["average_reward"] < 1.0  # a real score
    assert again["training_slots"] == 150000  # the training's count is kept
    assert json.loads((folder / "result.json").read_text()) == again


def test_the_returns_log_counts_what_the_evaluation_counts():
    """``benchmarks/returns.py`` logs each return with its place: as many chosen and forced
    returns, and the same reward, as ``envs.evaluate`` over the same episode; a fixed speed
    never chooses to return, and the optimum of ``M_S`` returns by choice at the station."""
    import envs
    from envs.baselines import FixedSpeedPolicy
    from envs.solver_policy import OptimalPolicy

    returns = _benchmark("returns")
    config = envs.UAVConfig()
    solution = envs.solve(config)
    for policy in (FixedSpeedPolicy(1, config), OptimalPolicy(solution.actions, config)):
        found = returns.returns_of(policy, config, 3_000, seed=5)
        expected = envs.evaluate(policy, config, n_slots=3_000, seed=5)
        assert len(found["chosen"]) == expected.voluntary_returns
        assert len(found["forced"]) == expected.forced_returns
        assert abs(found["average_reward"] - expected.average_reward) < 1e-12
    fixed = returns.returns_of(FixedSpeedPolicy(1, config), config, 3_000, seed=5)
    assert not fixed["chosen"] and fixed["forced"]
    optimum = returns.returns_of(OptimalPolicy(solution.actions, config), config, 3_000, seed=5)
    assert optimum["chosen"] and all(d == 0.0 for _, d in optimum["chosen"])
    assert all(e > 0 for e, _ in optimum["chosen"])


def test_two_sets_of_runs_are_paired_seed_by_seed_with_their_runs_without_a_chosen_return(
    tmp_path,
):
    import pandas as pd

    paired = _benchmark("paired_sets").paired

    def write(folder, rewards, voluntary, seeds=(10, 11)):
        rows = [
            dict(setting="p3=0.1", value=0.1, algorithm="d3ql", seed=s, average_reward=r,
                 voluntary_returns=v, exact_gain=None)
            for s, r, v in zip(seeds, rewards, voluntary, strict=True)
        ]  # fmt: skip
        rows.append(dict(setting="p3=0.1", value=0.1, algorithm="optimum", seed=10,
                         average_reward=0.5, voluntary_returns=390, exact_gain=0.5))  # fmt: skip
        folder.mkdir()
        pd.DataFrame(rows).to_csv(folder / "p3.csv", index=False)

    write(tmp_path / "best", [0.475, 0.49], [400, 410])
    write(tmp_path / "last", [0.45, 0.49, 0.2], [0, 410, 0], seeds=(10, 11, 12))
    text = paired("p3", tmp_path / "best", tmp_path / "last")
    # ratios 0.95, 0.98 against 0.90, 0.98 (seed 12 has no pair): mean difference +0.025
    assert "| p3=0.1 | 2 | " in text and "| +0.025 [" in text
    assert "| d3ql (best) | 2 | 0 |" in text and "| d3ql (last) | 2 | 1 |" in text

"""The one runner: a zoo entry + overrides + seed + slot budget -> a scored record."""

from __future__ import annotations

import math

import pytest
from stable_baselines3.common.callbacks import BaseCallback

import envs
from sb3_d3ql.experiments.zoo_run import ZooRun, execute, load_model, run_many


class CountSteps(BaseCallback):
    """A Python object in the overrides (a command line could not carry it)."""

    calls = 0

    def _on_step(self):
        CountSteps.calls += 1
        return True


def _run(tmp_path, **kwargs):
    kwargs = {
        "hyperparams": {"learning_starts": 50, "gradient_steps": 1},
        "max_slots": 1_500,
        "eval_slots": 1_000,
        "progress": False,
        **kwargs,
    }
    return ZooRun("d3ql", "UAVDataCollection-v0", seed=3, folder=tmp_path / "run", **kwargs)


def test_a_run_trains_within_its_slot_budget_and_is_scored_per_slot(tmp_path):
    callback = CountSteps()
    run = _run(
        tmp_path,
        hyperparams={
            "learning_starts": 50,
            "gradient_steps": 1,
            "callback": ["sb3_d3ql.common.callbacks.UAVMetricsCallback", callback],
        },
    )
    record = execute(run)
    assert run.model_path.is_file()
    model = load_model("d3ql", run.model_path)
    assert model.decision_format is not None  # the entry trains on decisions
    assert model.learning_starts == 50 and model.gradient_steps == 1  # overrides applied
    assert CountSteps.calls == record["model_steps"] > 0
    # 1 500 slots of 15-m decisions (3-130 slots each): far fewer model steps than slots.
    assert record["model_steps"] < 1_500 / 3
    # Scored per slot from s = 0, e = E with seed 1000 + seed.
    expected = envs.evaluate(model, "M_S", n_slots=1_000, seed=1_003)
    assert record["average_reward"] == expected.average_reward
    assert record["forced_returns"] == expected.forced_returns and record["train_seconds"] > 0
    assert record["peak_memory_mib"] > 50
    # A finished run is not trained again, scores the same and reports its training's time.
    saved = run.model_path.stat().st_mtime_ns
    again = execute(run)
    assert run.model_path.stat().st_mtime_ns == saved
    assert again["train_seconds"] == record["train_seconds"]
    assert again["average_reward"] == record["average_reward"]
    # A model trained elsewhere (no recorded time) reports nan.
    (run.run_folder / "train_seconds.txt").unlink()
    assert math.isnan(execute(run)["train_seconds"])


def test_runs_in_child_processes_give_the_records_of_this_process(tmp_path):
    run = _run(tmp_path)
    (child,) = run_many([run], jobs=1)
    here = execute(run)  # the model the child trained, scored here
    assert child["average_reward"] == here["average_reward"]
    assert child["model_steps"] == here["model_steps"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"algo": "ppo"}, "algo must be one of"),
        ({"max_slots": 0}, "max_slots must be None or an integer >= 1"),
        ({"eval_slots": -1}, "eval_slots must be an integer >= 0"),
    ],
)
def test_bad_runs_are_refused(tmp_path, kwargs, message):
    base = {"algo": "d3ql", "env_id": "UAVDataCollection-v0", "seed": 0, "folder": tmp_path}
    with pytest.raises(ValueError, match=message):
        ZooRun(**{**base, **kwargs})

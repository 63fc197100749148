"""LearningCurveCallback: greedy evaluations every k steps, CSV and logger, order with transfer."""

from __future__ import annotations

import csv

import gymnasium as gym
import pytest
from stable_baselines3 import DQN
from stable_baselines3.common.logger import configure

import envs
from sb3_d3ql import LearningCurveCallback, TransferCallback


def _dqn(scenario="M_S", seed=0):
    env = gym.wrappers.TimeLimit(envs.UAVDataCollectionEnv(scenario), 200)
    return DQN(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [16]},
        buffer_size=1000,
        learning_starts=20,
        train_freq=1,
        seed=seed,
    )


def test_curve_points_are_the_greedy_evaluations(tmp_path):
    model = _dqn()
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    path = tmp_path / "curve.csv"
    callback = LearningCurveCallback("M_S", eval_freq=50, n_slots=300, seed=3, log_path=path)
    model.learn(200, callback=callback)
    assert callback.steps == [0, 50, 100, 150, 200]
    # The last point is the final greedy policy, evaluated exactly like envs.evaluate does.
    final = envs.evaluate(model, "M_S", n_slots=300, seed=3)
    assert callback.results[-1] == final
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["timesteps"]) for r in rows] == callback.steps
    assert float(rows[-1]["average_reward"]) == pytest.approx(final.average_reward)
    assert float(rows[-1]["throughput"]) == pytest.approx(final.throughput)
    with (tmp_path / "log" / "progress.csv").open() as f:
        logged = [r for r in csv.DictReader(f) if r.get("eval/average_reward")]
    assert [float(r["eval/average_reward"]) for r in logged] == pytest.approx(
        list(callback.curve.values)
    )
    assert not list(tmp_path.glob(".curve.csv*"))  # atomic writes leave no temporary


def test_start_point_sees_the_transferred_policy():
    source = _dqn()
    source.learn(100)
    target = _dqn("M_T1", seed=7)
    curve = LearningCurveCallback("M_T1", eval_freq=1000, n_slots=300)
    target.learn(1, callback=[TransferCallback(source, mode="policy"), curve])
    assert curve.steps == [0]
    assert curve.results[0] == envs.evaluate(source, "M_T1", n_slots=300, seed=0)


def test_bad_parameters():
    with pytest.raises(ValueError, match="eval_freq"):
        LearningCurveCallback("M_S", eval_freq=0)
    with pytest.raises(ValueError, match="n_slots"):
        LearningCurveCallback("M_S", eval_freq=10, n_slots=0)
    with pytest.raises(ValueError, match="log_path"):
        LearningCurveCallback("M_S", eval_freq=10, log_path="curve.txt")
    with pytest.raises(ValueError, match="eval_config_or_env: unknown scenario 'bogus'"):
        LearningCurveCallback("bogus", eval_freq=10)
    with pytest.raises(ValueError, match="eval_config_or_env: config must be a UAVConfig"):
        LearningCurveCallback(3, eval_freq=10)

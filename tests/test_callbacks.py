"""UAVMetricsCallback: what each logger dump holds, against the env's own infos."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger

import envs  # noqa: F401  (registers the env ids)
from envs.wrappers import DecisionWrapper
from sb3_d3ql import D3QL, StopTrainingOnSlotBudget, UAVMetricsCallback

UAV_TAGS = {
    "uav/average_reward",
    "uav/throughput",
    "uav/energy_per_slot",
    "uav/voluntary_returns",
    "uav/forced_returns",
    "uav/slots",
}


class Collector(BaseCallback):
    """Keeps every step's infos and rewards (runs before the callback under test)."""

    def __init__(self):
        super().__init__()
        self.steps: list[tuple[list[dict], np.ndarray]] = []

    def _on_step(self) -> bool:
        self.steps.append((list(self.locals["infos"]), np.array(self.locals["rewards"])))
        return True


class Dumps(KVWriter):
    """Each dump's values, with the number of steps collected at that time."""

    def __init__(self, collector: Collector):
        self.collector = collector
        self.dumps: list[tuple[int, dict]] = []

    def write(self, key_values, key_excluded, step=0):
        self.dumps.append((len(self.collector.steps), dict(key_values)))


def run(model, steps: int, log_interval: int = 1) -> tuple[Collector, list[tuple[int, dict]]]:
    collector = Collector()
    dumps = Dumps(collector)
    model.set_logger(Logger(folder=None, output_formats=[dumps]))
    model.learn(steps, callback=CallbackList([collector, UAVMetricsCallback()]), log_interval=1)
    return collector, dumps.dumps


def expected_window(steps) -> dict[str, float]:
    infos = [info for step_infos, _ in steps for info in step_infos]
    rewards = np.concatenate([r for _, r in steps])
    voluntary = [info for info in infos if info["voluntary_return"]]
    expected = {
        "uav/slots": len(infos),
        "uav/average_reward": rewards.mean(),
        "uav/throughput": np.mean([info["packets"] for info in infos]),
        "uav/energy_per_slot": np.mean([info["energy_used"] for info in infos]),
        "uav/voluntary_returns": len(voluntary),
        "uav/forced_returns": sum(info["forced_return"] for info in infos),
    }
    if voluntary:
        expected["uav/energy_at_return"] = np.mean([info["energy_at_return"] for info in voluntary])
    return expected


def check_windows(collector, dumps) -> int:
    """Every dump holding uav/ values holds those of the slots since the previous such dump."""
    checked, start = 0, 0
    for n_steps, values in dumps:
        if "uav/slots" not in values:
            continue
        expected = expected_window(collector.steps[start:n_steps])
        assert set(values) >= set(expected)
        for key, value in expected.items():
            assert values[key] == pytest.approx(value), key
        if "uav/energy_at_return" not in expected:
            assert "uav/energy_at_return" not in values
        start, checked = n_steps, checked + 1
    return checked


def test_off_policy_windows_with_several_envs():
    env = make_vec_env(
        "UAVDataCollection-v0", n_envs=2, seed=0, env_kwargs=dict(max_episode_steps=150)
    )
    # exploration only (no training): random actions, so returns of both kinds occur
    model = D3QL("MlpPolicy", env, learning_starts=10_000, seed=0)
    collector, dumps = run(model, 1500)
    assert check_windows(collector, dumps) >= 4
    totals = expected_window(collector.steps)
    assert totals["uav/slots"] == model.num_timesteps >= 1500
    assert totals["uav/voluntary_returns"] > 0 and totals["uav/throughput"] > 0


def test_on_policy_window_is_the_rollout():
    env = make_vec_env("UAVDataCollection-v0", n_envs=2, seed=0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    collector, dumps = run(model, 256)
    assert check_windows(collector, dumps) == 2
    assert [values["uav/slots"] for _, values in dumps if "uav/slots" in values] == [128, 128]


def test_non_uav_env_records_nothing():
    model = D3QL("MlpPolicy", "CartPole-v1", learning_starts=10_000, seed=0)
    _, dumps = run(model, 300)
    assert len(dumps) > 3
    assert all(not key.startswith("uav/") for _, values in dumps for key in values)


def test_tensorboard_gets_the_uav_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    env = make_vec_env("UAVDataCollection-v0", n_envs=1, env_kwargs=dict(max_episode_steps=100))
    model = D3QL("MlpPolicy", env, learning_starts=10_000, tensorboard_log=str(tmp_path))
    model.learn(300, callback=UAVMetricsCallback(), log_interval=1)
    events = EventAccumulator(str(tmp_path / "D3QL_1"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert tags >= UAV_TAGS
    assert [e.value for e in events.Scalars("uav/slots")] == [100, 100, 100]


def test_slot_budget_counts_slots_not_decisions():
    env = DecisionWrapper(gym.make("UAVDataCollection-v0"), segment=15, gamma=0.99)
    seen = []

    class Slots(BaseCallback):
        def _on_step(self) -> bool:
            seen.extend(int(info["slots"]) for info in self.locals["infos"])
            return True

    budget = StopTrainingOnSlotBudget(max_slots=400)
    model = D3QL("MlpPolicy", env, learning_starts=10_000, seed=0)
    model.learn(10_000, callback=CallbackList([Slots(), budget]))
    # Stopped at the first decision that reached 400 slots, long before 10 000 decisions.
    assert budget.slots == sum(seen)
    assert 400 <= sum(seen) < 400 + max(seen)
    assert sum(seen[:-1]) < 400
    assert model.num_timesteps == len(seen) < 400


def test_slot_budget_per_slot_env_is_a_step_budget():
    budget = StopTrainingOnSlotBudget(max_slots=120)
    model = D3QL(
        "MlpPolicy", make_vec_env("UAVDataCollection-v0", n_envs=2), learning_starts=10_000
    )
    model.learn(1_000, callback=budget)
    # Two envs: 2 slots per step, so the budget is reached after 60 steps.
    assert budget.slots == 120
    assert model.num_timesteps == 120


@pytest.mark.parametrize("max_slots", [0, -5, 2.5, True, "300"])
def test_slot_budget_rejects_bad_budgets(max_slots):
    with pytest.raises(ValueError, match="max_slots must be an integer >= 1"):
        StopTrainingOnSlotBudget(max_slots=max_slots)


def test_slot_progress_bar_counts_slots_of_the_budget_and_shows_the_evaluation(capsys):
    import gymnasium as gym
    from stable_baselines3.common.callbacks import EvalCallback

    from envs.wrappers import DecisionWrapper
    from sb3_d3ql import D3QL, SlotProgressBar, StopTrainingOnSlotBudget

    env = DecisionWrapper(gym.make("UAVDataCollection-v0", max_episode_steps=300), segment=15)
    model = D3QL("MlpPolicy", env, learning_starts=10_000, seed=0)
    bar, budget = SlotProgressBar(), StopTrainingOnSlotBudget(2_000)
    evaluation = EvalCallback(
        gym.make("UAVDataCollection-v0", max_episode_steps=500), eval_freq=40, n_eval_episodes=1
    )
    model.learn(10_000, callback=[budget, evaluation, bar])
    assert bar.total == 2_000  # the budget's, not learn's 10 000 steps
    assert bar.slots == budget.slots >= 2_000  # slots, not decisions
    assert model.num_timesteps < bar.slots / 3
    err = capsys.readouterr().err
    assert f"last evaluation {evaluation.last_mean_reward:.4f}" in err
    # The last decision passes the budget; the bar ends full, at the budget.
    assert budget.slots > 2_000 and "2000/2000" in err and f"{budget.slots}slot" not in err


def test_slot_budget_takes_an_integral_float_as_yaml_writes_it():
    assert StopTrainingOnSlotBudget(max_slots=1.5e5).max_slots == 150_000
    assert isinstance(StopTrainingOnSlotBudget(max_slots=1.5e5).max_slots, int)
    with pytest.raises(ValueError, match="max_slots must be an integer >= 1"):
        StopTrainingOnSlotBudget(max_slots=float("inf"))

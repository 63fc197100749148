"""D3QL's options for the optimality-gap work: ``semi_mdp`` and ``exploration_weights``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from envs import UAVDataCollectionEnv
from envs.wrappers import DecisionWrapper
from sb3_d3ql import D3QL
from sb3_d3ql.exploration import WeightedDiscrete
from sb3_d3ql.semi_mdp import SemiMDPReplayBuffer


def test_semi_mdp_uses_the_duration_buffer_with_the_algorithms_gamma():
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15)
    model = D3QL("MlpPolicy", env, gamma=0.97, semi_mdp=True, learning_starts=10, buffer_size=500)
    assert isinstance(model.replay_buffer, SemiMDPReplayBuffer)
    assert model.replay_buffer.gamma == 0.97
    model.learn(60)
    slots = model.replay_buffer.slots[: model.replay_buffer.size(), 0]
    assert len(np.unique(slots)) > 1 and slots.min() >= 3  # 15 m segments: 3, 5 or 15 slots
    data = model.replay_buffer.sample(32)
    assert data.discounts.max() <= 0.97**3 + 1e-6


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"semi_mdp": 1}, "semi_mdp must be True or False"),
        ({"semi_mdp": True, "n_steps": 3}, "semi_mdp=True needs n_steps=1"),
        ({"exploration_weights": (1, 1)}, "exploration weights must be 4 finite non-negative"),
        ({"exploration_weights": (0, 0, 0, 0)}, "not all 0"),
    ],
)
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        D3QL("MlpPolicy", UAVDataCollectionEnv(), **kwargs)


def test_exploration_weights_shape_random_actions_and_survive_save_load(tmp_path):
    model = D3QL(
        "MlpPolicy",
        UAVDataCollectionEnv(),
        exploration_weights=(0.02, 1, 1, 1),
        learning_starts=2_000,
        seed=3,
    )
    assert isinstance(model.action_space, WeightedDiscrete)
    model.learn(2_000)  # all warm-up: every action is a weighted random draw
    actions = model.replay_buffer.actions[: model.replay_buffer.size(), 0, 0].astype(int)
    share = np.bincount(actions, minlength=4) / len(actions)
    assert share[0] < 0.02 and min(share[1:]) > 0.28  # uniform would give 0.25 each
    model.save(tmp_path / "m")
    loaded = D3QL.load(tmp_path / "m", env=UAVDataCollectionEnv())
    assert loaded.exploration_weights == (0.02, 1.0, 1.0, 1.0)
    assert isinstance(loaded.action_space, WeightedDiscrete)
    assert loaded.action_space == gym.spaces.Discrete(4)


def test_uav_metrics_count_slots_not_decisions_under_the_decision_wrapper():
    from stable_baselines3.common.logger import configure

    from sb3_d3ql import UAVMetricsCallback

    slot_env = gym.make("UAVDataCollection-v0", max_episode_steps=100_000)
    env = DecisionWrapper(slot_env, segment=15, gamma=0.9, reward_offset=0.5)
    model = D3QL(
        "MlpPolicy",
        env,
        learning_starts=10_000,
        semi_mdp=True,
        gamma=0.9,
        exploration_weights=(0, 1, 0, 0),
    )  # warm-up draws: always the lowest speed
    model.set_logger(configure(None, []))
    callback = UAVMetricsCallback()
    model.learn(40, callback=callback)
    assert callback.slots == slot_env._elapsed_steps > 40  # slots, not decisions
    flying = callback.energy_used / 2  # lowest speed: 2 units per flying slot
    assert callback.forced_returns >= 1 and flying < callback.slots
    # plain per-slot rewards (eq. 3; forced returns give 0): no offset, no discount
    expected = (1 - 0.3226 * 2) * flying + callback.packets
    assert callback.reward_sum == pytest.approx(expected)


def test_experience_transfer_keeps_the_durations_of_semi_mdp_transitions(tmp_path):
    from sb3_d3ql import TransferCallback, export_experiences, load_experiences

    def make():
        return DecisionWrapper(UAVDataCollectionEnv(), segment=15)

    source = D3QL("MlpPolicy", make(), semi_mdp=True, learning_starts=1_000, buffer_size=1_000)
    source.learn(200)
    n = source.replay_buffer.size()
    durations = source.replay_buffer.slots[:n, 0].copy()
    path = export_experiences(source, tmp_path / "exp.npz")
    loaded = load_experiences(path)
    np.testing.assert_array_equal(loaded.slots, durations)
    target = D3QL("MlpPolicy", make(), semi_mdp=True, learning_starts=1_000, buffer_size=1_000)
    target.learn(1, callback=TransferCallback(experiences=path, mode="experience"))
    np.testing.assert_array_equal(target.replay_buffer.slots[:n, 0], durations)
    assert len(np.unique(durations)) > 1  # 3-, 5- and 15-slot segments (and replenishments)

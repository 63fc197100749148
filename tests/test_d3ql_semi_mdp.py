"""D3QL's options for the optimality-gap work: ``semi_mdp`` and ``exploration_weights``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from envs import UAVDataCollectionEnv
from envs.wrappers import DecisionWrapper
from sb3_d3ql import D3QL
from sb3_d3ql.common.buffers import SemiMDPReplayBuffer
from sb3_d3ql.common.exploration import WeightedDiscrete


def test_semi_mdp_uses_the_duration_buffer_with_the_algorithms_gamma():
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15, gamma=0.97)
    model = D3QL("MlpPolicy", env, gamma=0.97, learning_starts=10, buffer_size=500)
    assert model.semi_mdp  # detected from the env's decision format
    assert isinstance(model.replay_buffer, SemiMDPReplayBuffer)
    assert model.replay_buffer.gamma == 0.97
    model.learn(60)
    slots = model.replay_buffer.slots[: model.replay_buffer.size(), 0]
    assert len(np.unique(slots)) > 1 and slots.min() >= 3  # 15 m segments: 3, 5 or 15 slots
    data = model.replay_buffer.sample(32)
    assert data.discounts.max() <= 0.97**3 + 1e-6


def test_a_decision_model_refuses_to_learn_on_a_per_slot_env_but_predicts_there(tmp_path):
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15, gamma=0.97)
    D3QL("MlpPolicy", env, gamma=0.97, learning_starts=10, buffer_size=500).learn(30).save(
        tmp_path / "m"
    )
    model = D3QL.load(tmp_path / "m", env=UAVDataCollectionEnv())
    with pytest.raises(ValueError, match="trained on decisions"):
        model.learn(10)
    assert model.replay_buffer.size() == 0  # nothing per slot went in
    per_slot = UAVDataCollectionEnv()
    obs, _ = per_slot.reset(seed=0)
    action, _ = model.predict(obs, episode_start=np.array([True]), deterministic=True)
    assert per_slot.action_space.contains(int(action))
    model.set_env(DecisionWrapper(UAVDataCollectionEnv(), segment=15, gamma=0.97))
    model.learn(10)  # on decisions again


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"semi_mdp": 1}, "semi_mdp must be None, True or False"),
        ({"semi_mdp": True, "n_steps": 0}, "n_steps must be an integer >= 1"),
        ({"exploration_weights": (1, 1)}, "exploration weights must be 4 finite non-negative"),
        ({"exploration_weights": (0, 0, 0, 0)}, "not all 0"),
        ({"prioritized_replay": True, "optimize_memory_usage": True,
          "replay_buffer_kwargs": {"handle_timeout_termination": False}},
         "optimize_memory_usage=True does not go with prioritized_replay=True"),
        ({"semi_mdp": True, "optimize_memory_usage": True,
          "replay_buffer_kwargs": {"handle_timeout_termination": False}},
         "optimize_memory_usage=True does not go with semi_mdp=True"),
    ],
)  # fmt: skip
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


def _buffer(gamma=0.9, n_steps=3, size=10):
    space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    return SemiMDPReplayBuffer(size, space, gym.spaces.Discrete(4), gamma=gamma, n_steps=n_steps)


def _add(buffer, reward, slots, done=False, truncated=False):
    i = buffer.pos
    obs = np.full((1, 3), i / 10, np.float32)
    buffer.add(
        obs,
        obs + 0.05,
        np.array([[i % 4]]),
        np.array([reward]),
        np.array([done]),
        [{"slots": slots, "TimeLimit.truncated": truncated}],
    )


def test_n_step_returns_run_over_decisions_with_their_slots():
    g = 0.9
    buffer = _buffer(g)
    for reward, slots, done, truncated in [
        (1.0, 2, False, False),
        (2.0, 1, False, False),
        (3.0, 3, False, False),
        (4.0, 1, True, True),  # a time limit: the chain ends, but bootstraps
        (5.0, 2, False, False),  # the newest row: ends every chain that reaches it
    ]:
        _add(buffer, reward, slots, done, truncated)
    data = buffer._get_samples(np.arange(5))
    expected_rewards = [
        1 + g**2 * 2 + g**3 * 3,
        2 + g * 3 + g**4 * 4,
        3 + g**3 * 4,
        4,
        5,
    ]
    expected_discounts = [g**6, g**5, g**4, g**1, g**2]
    last_rows = [2, 3, 3, 3, 4]
    np.testing.assert_allclose(data.rewards.numpy().ravel(), expected_rewards, rtol=1e-6)
    np.testing.assert_allclose(data.discounts.numpy().ravel(), expected_discounts, rtol=1e-6)
    np.testing.assert_allclose(
        data.next_observations.numpy(), buffer.next_observations[last_rows, 0], rtol=1e-6
    )
    np.testing.assert_array_equal(data.observations.numpy(), buffer.observations[:5, 0])
    assert not data.dones.numpy().any()  # truncation is not termination
    assert not buffer.timeouts[4, 0]  # the temporary mark of the newest row is undone


def test_n_step_chain_stops_at_a_termination():
    buffer = _buffer(0.5)
    _add(buffer, 1.0, 1)
    _add(buffer, 2.0, 2, done=True)
    _add(buffer, 7.0, 1)
    _add(buffer, 9.0, 1)
    data = buffer._get_samples(np.array([0, 1]))
    np.testing.assert_allclose(data.rewards.numpy().ravel(), [1 + 0.5 * 2, 2])
    np.testing.assert_allclose(data.dones.numpy().ravel(), [1, 1])


def test_one_step_buffer_is_unchanged_by_the_n_step_option():
    one, three = _buffer(n_steps=1), _buffer(n_steps=3)
    for buffer in (one, three):
        for reward, slots in [(1.0, 2), (2.0, 3)]:
            _add(buffer, reward, slots)
    data = one._get_samples(np.array([0]))
    assert data.rewards.item() == 1.0
    np.testing.assert_allclose(data.discounts.item(), 0.9**2, rtol=1e-6)
    assert three._get_samples(np.array([0])).rewards.item() > 1.0


def test_semi_mdp_n_steps_reach_the_buffer_and_survive_save_load(tmp_path, recwarn):
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15)
    model = D3QL("MlpPolicy", env, semi_mdp=True, n_steps=3, learning_starts=10, buffer_size=500)
    assert isinstance(model.replay_buffer, SemiMDPReplayBuffer)
    assert model.replay_buffer.n_steps == 3 and model.n_steps == 3
    model.learn(40)
    model.save(tmp_path / "m")
    loaded = D3QL.load(tmp_path / "m", env=env)
    assert loaded.n_steps == 3 and loaded.replay_buffer.n_steps == 3
    assert not [w for w in recwarn if "n_steps" in str(w.message)]  # SB3's "ignored" warning


def test_load_replay_buffer_refuses_a_buffer_of_another_kind_and_keeps_its_own(tmp_path):
    from envs.wrappers import make_decision_env
    from sb3_d3ql.common.prioritized import PrioritizedReplayBuffer

    kwargs = dict(learning_starts=10, buffer_size=500, batch_size=8)
    decisions = D3QL("MlpPolicy", make_decision_env("M_S"), prioritized_replay=True, **kwargs)
    decisions.learn(30)
    decisions.save_replay_buffer(tmp_path / "decisions.pkl")
    per_slot = D3QL("MlpPolicy", UAVDataCollectionEnv("M_S"), **kwargs).learn(30)
    per_slot.save_replay_buffer(tmp_path / "per_slot.pkl")
    segment_10 = D3QL("MlpPolicy", make_decision_env("M_S", segment=10),
                      prioritized_replay=True, **kwargs).learn(30)  # fmt: skip
    segment_10.save_replay_buffer(tmp_path / "segment_10.pkl")

    own = decisions.replay_buffer
    with pytest.raises(ValueError, match="the buffer is a ReplayBuffer, this model's a Prior"):
        decisions.load_replay_buffer(tmp_path / "per_slot.pkl")
    with pytest.raises(ValueError, match=r"of decision format .*'segment': 10"):
        decisions.load_replay_buffer(tmp_path / "segment_10.pkl")
    with pytest.raises(ValueError, match="the buffer is a PrioritizedReplayBuffer"):
        per_slot.load_replay_buffer(tmp_path / "decisions.pkl")
    assert decisions.replay_buffer is own
    # Another action layout (no return: action 0 is the slowest speed) or observation space.
    nora = D3QL("MlpPolicy", UAVDataCollectionEnv("M_S", allow_return=False), **kwargs)
    nora.learn(30).save_replay_buffer(tmp_path / "nora.pkl")
    cartpole = D3QL("MlpPolicy", "CartPole-v1", **kwargs).learn(30)
    cartpole.save_replay_buffer(tmp_path / "cartpole.pkl")
    per_slot_own = per_slot.replay_buffer
    with pytest.raises(ValueError, match=r"of action_space Discrete\(3\), this model's Discr"):
        per_slot.load_replay_buffer(tmp_path / "nora.pkl")
    with pytest.raises(ValueError, match=r"of observation_space Box\(.*\(4,\)"):
        per_slot.load_replay_buffer(tmp_path / "cartpole.pkl")
    assert per_slot.replay_buffer is per_slot_own
    decisions.load_replay_buffer(tmp_path / "decisions.pkl")  # its own kind is taken
    assert isinstance(decisions.replay_buffer, PrioritizedReplayBuffer)
    assert decisions.replay_buffer is not own and decisions.replay_buffer.size() == own.size()


def test_loading_a_model_built_without_prioritized_replay_with_it_says_what_to_pass(tmp_path):
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15)
    D3QL("MlpPolicy", env, learning_starts=10, buffer_size=100).save(tmp_path / "m")
    with pytest.raises(ValueError, match=r"built without prioritized_replay .*\(-params prio"):
        D3QL.load(tmp_path / "m", env=env, prioritized_replay=True)
    assert not D3QL.load(tmp_path / "m", env=env, prioritized_replay=False).prioritized_replay

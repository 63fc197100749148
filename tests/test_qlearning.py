"""Tabular Q-learning: exact convergence on a chain, learning on the UAV env, save/load."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from envs import UAVConfig, UAVDataCollectionEnv, evaluate
from sb3_d3ql import QLearning
from sb3_d3ql.qlearning import TabularQPolicy

GAMMA = 0.9


class Chain(gym.Env):
    """States 0..n-1; action 1 moves right, 0 moves left (or stays at 0), 2 stays.

    Reaching ``n - 1`` pays 1 and terminates; every other step pays ``-0.05``. The optimal
    policy moves right everywhere; its Q-values are known in closed form (see ``q_star``).
    """

    def __init__(self, n: int = 6) -> None:
        self.n = n
        self.observation_space = spaces.Discrete(n)
        self.action_space = spaces.Discrete(3)
        self._s = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._s = 0
        return self._s, {}

    def step(self, action):
        move = {0: -1, 1: 1, 2: 0}[int(action)]
        self._s = min(max(self._s + move, 0), self.n - 1)
        done = self._s == self.n - 1
        return self._s, 1.0 if done else -0.05, done, False, {}


def chain_v_star(n: int, gamma: float) -> np.ndarray:
    """Optimal values of :class:`Chain` (0 at the terminal state), by backward recursion."""
    v = np.zeros(n)
    for s in range(n - 2, -1, -1):  # moving right is optimal
        v[s] = 1.0 if s + 1 == n - 1 else -0.05 + gamma * v[s + 1]
    return v


def chain_q_star(n: int, gamma: float) -> np.ndarray:
    v = chain_v_star(n, gamma)
    q = np.zeros((n - 1, 3))
    for s in range(n - 1):
        for a, move in ((0, -1), (1, 1), (2, 0)):
            nxt = min(max(s + move, 0), n - 1)
            q[s, a] = 1.0 if nxt == n - 1 else -0.05 + gamma * v[nxt]
    return q


def make_chain_model(**kwargs) -> QLearning:
    env = gym.wrappers.TimeLimit(Chain(), max_episode_steps=30)
    return QLearning("TabularPolicy", env, gamma=GAMMA, seed=0, **kwargs)


def test_converges_to_the_optimal_q_values_on_a_chain() -> None:
    model = make_chain_model(exploration_fraction=0.5).learn(15_000)
    q_star = chain_q_star(6, GAMMA)
    learned = model.policy.q_values(np.arange(5))
    np.testing.assert_allclose(learned, q_star, atol=1e-3)
    actions, _ = model.predict(np.arange(5), deterministic=True)
    assert list(actions) == [1] * 5


def test_unseen_observation_reads_initial_q_and_greedy_is_action_0() -> None:
    model = QLearning("TabularPolicy", Chain(), policy_kwargs={"initial_q": 2.5})
    np.testing.assert_array_equal(model.policy.q_values(np.array([3])), [[2.5, 2.5, 2.5]])
    action, _ = model.predict(3, deterministic=True)
    assert int(action) == 0 and model.policy.n_entries == 0


#: A 40 m loop (the zones and p of M_S, 10 m each) with a 60-unit battery: 2 440 working
#: states, few enough for a tabular learner on a small budget. w4 is scaled (0.022 * 300 / 60)
#: so that returning with a full battery is penalised as on M_S.
SMALL_UAV = UAVConfig.source(
    waypoints=((0, 0), (10, 0), (10, 10), (0, 10)), zone_lengths=(10, 10, 10, 10), E=60, w4=0.11
)


@pytest.mark.slow
def test_beats_a_random_policy_on_the_uav_env() -> None:
    config = SMALL_UAV
    env = gym.wrappers.TimeLimit(UAVDataCollectionEnv(config), max_episode_steps=1000)
    model = QLearning("TabularPolicy", env, seed=0).learn(40_000)

    class Random:
        rng = np.random.default_rng(0)

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return self.rng.integers(config.n_actions, size=len(obs)), state

    learned = evaluate(model, config, n_slots=10_000, seed=1).average_reward
    random = evaluate(Random(), config, n_slots=10_000, seed=1).average_reward
    # Random returns a quarter of the time, mostly with a penalised (-10) full battery.
    assert learned > random + 0.25


def test_save_load_round_trip(tmp_path) -> None:
    model = make_chain_model().learn(3_000)
    path = tmp_path / "qlearning"
    model.save(path)
    assert (tmp_path / "qlearning.zip").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["qlearning.zip"]  # no temporary left
    loaded = QLearning.load(tmp_path / "qlearning.zip")
    assert loaded.policy.n_entries == model.policy.n_entries > 0
    obs = np.arange(6)
    np.testing.assert_array_equal(loaded.policy.q_values(obs), model.policy.q_values(obs))
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    assert loaded.gamma == model.gamma and loaded.num_timesteps == model.num_timesteps
    # The policy alone round-trips too (SB3's BasePolicy.save/load).
    model.policy.save(tmp_path / "policy.pth")
    policy = TabularQPolicy.load(tmp_path / "policy.pth")
    np.testing.assert_array_equal(policy.q_values(obs), model.policy.q_values(obs))
    # Training continues from the loaded table.
    loaded.set_env(gym.wrappers.TimeLimit(Chain(), max_episode_steps=30))
    loaded.learn(500, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps + 500


def test_box_observation_table_round_trips(tmp_path) -> None:
    env = gym.wrappers.TimeLimit(UAVDataCollectionEnv(UAVConfig.source(E=20)), 200)
    model = QLearning("TabularPolicy", env, seed=1).learn(2_000)
    model.save(tmp_path / "uav.zip")
    loaded = QLearning.load(tmp_path / "uav.zip")
    obs = np.stack([UAVDataCollectionEnv(UAVConfig.source(E=20)).reset()[0], -np.ones(3)])
    np.testing.assert_array_equal(loaded.policy.q_table, model.policy.q_table)
    np.testing.assert_array_equal(loaded.policy.q_values(obs), model.policy.q_values(obs))


def test_callbacks_logger_and_vec_envs(tmp_path) -> None:
    class StopAfter(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 10

    vec = make_vec_env(Chain, n_envs=2, seed=0)
    model = QLearning("TabularPolicy", vec, tensorboard_log=str(tmp_path), seed=0)
    model.learn(1_000, callback=StopAfter(), log_interval=1)
    assert model.num_timesteps == 20  # 10 steps of 2 envs
    model.learn(400, log_interval=1)
    assert model.num_timesteps >= 400
    assert model.exploration_rate < 1.0
    assert any(tmp_path.rglob("events.out.tfevents.*"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gamma": 1.5}, r"gamma must be a number in \[0, 1\], got 1.5"),
        ({"gamma": True}, "gamma must be a number in"),
        ({"learning_rate": 0.0}, r"learning_rate must be a number in \(0, 1\], got 0.0"),
        ({"learning_rate": "0.1"}, "learning_rate must be a number in"),
        ({"exploration_fraction": 0.0}, "exploration_fraction must be a number in"),
        ({"exploration_final_eps": -0.1}, "exploration_final_eps must be a number in"),
    ],
)
def test_invalid_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        QLearning("TabularPolicy", Chain(), **kwargs)


def test_rejects_dict_observations() -> None:
    class DictObs(Chain):
        def __init__(self) -> None:
            super().__init__()
            self.observation_space = spaces.Dict({"s": spaces.Discrete(6)})

    with pytest.raises(ValueError, match="observation_space must be Discrete, Box"):
        QLearning("TabularPolicy", DictObs())


def test_a_continuous_observation_fills_the_table_and_stops_with_a_named_error() -> None:
    model = QLearning("TabularPolicy", "CartPole-v1", policy_kwargs={"max_entries": 300}, seed=0)
    with pytest.raises(ValueError, match="max_entries=300 distinct observations"):
        model.learn(2_000)
    assert model.policy.n_entries == 300
    # A finite observation set stays below the same bound.
    chain = make_chain_model(policy_kwargs={"max_entries": 6}).learn(2_000)
    assert chain.policy.n_entries <= 6


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "10"])
def test_max_entries_is_an_integer_of_at_least_one(bad) -> None:
    with pytest.raises(ValueError, match="max_entries must be an integer >= 1"):
        TabularQPolicy(spaces.Discrete(3), spaces.Discrete(2), max_entries=bad)


def test_max_entries_is_saved_with_the_model(tmp_path) -> None:
    model = make_chain_model(policy_kwargs={"max_entries": 50}).learn(500)
    model.save(tmp_path / "q")
    assert QLearning.load(tmp_path / "q").policy.max_entries == 50


def test_load_refuses_another_algorithms_file_and_names_it(tmp_path) -> None:
    from sb3_d3ql import D3QL

    D3QL("MlpPolicy", "CartPole-v1", learning_starts=0).save(tmp_path / "d3ql")
    with pytest.raises(
        ValueError, match=r"holds a sb3_d3ql\.D3QL model .* load it with sb3_d3ql\.D3QL\.load"
    ):
        QLearning.load(tmp_path / "d3ql")
    make_chain_model().learn(100).save(tmp_path / "q")
    with pytest.raises(ValueError, match=r"holds a sb3_d3ql\.QLearning model"):
        D3QL.load(tmp_path / "q")
    assert QLearning.load(tmp_path / "q").policy.n_entries > 0


def test_a_decision_level_env_is_refused_at_construction_and_in_set_env() -> None:
    from envs.wrappers import make_decision_env

    with pytest.raises(ValueError, match="decision-level"):
        QLearning("TabularPolicy", make_decision_env(gamma=0.99), gamma=0.9)
    model = QLearning("TabularPolicy", UAVDataCollectionEnv(), seed=0)
    env = model.get_env()
    with pytest.raises(ValueError, match=r"gamma \*\* k"):
        model.set_env(make_decision_env(gamma=0.9))
    assert model.get_env() is env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    refused = VecNormalize(DummyVecEnv([lambda: make_decision_env(gamma=0.9)]))
    with pytest.raises(ValueError, match=r"gamma \*\* k"):
        model.set_env(refused)
    assert model.get_env() is env and model.get_vec_normalize_env() is None
    model.learn(200)

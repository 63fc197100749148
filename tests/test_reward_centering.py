"""D3QL's learned reward centering (Naik, Wan, Tomar and Sutton, 2024)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_d3ql import D3QL


class Cycle(gym.Env):
    """States 0..3 in a cycle, one action; rewards 1, 0, 0, 2: any policy's gain is 0.75."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(4,), dtype=np.float32)
    action_space = gym.spaces.Discrete(1)
    REWARDS = (1.0, 0.0, 0.0, 2.0)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return self._obs(), {}

    def step(self, action):
        reward = self.REWARDS[self.s]
        self.s = (self.s + 1) % 4
        return self._obs(), reward, False, False, {}

    def _obs(self):
        return np.eye(4, dtype=np.float32)[self.s]


class DecisionCycle(Cycle):
    """States 0..3 in a cycle, one action, as decisions of several slots: decision ``i`` lasts
    ``SLOTS[i]`` slots (``info["slots"]``) of reward ``RATES[i]`` each, the reward returned
    being their sum discounted by ``GAMMA`` within the decision (as ``DecisionWrapper``'s).
    The gain, reward per slot, is ``sum(RATES * SLOTS) / sum(SLOTS)`` = 0.7."""

    SLOTS = (1, 3, 2, 4)
    RATES = (1.0, 0.0, 2.0, 0.5)
    GAMMA = 0.9
    GAIN = float(np.dot(RATES, SLOTS) / np.sum(SLOTS))

    def step(self, action):
        slots = self.SLOTS[self.s]
        reward = self.RATES[self.s] * sum(self.GAMMA**j for j in range(slots))
        self.s = (self.s + 1) % 4
        return self._obs(), reward, False, False, {"slots": slots}


#: The learner of both cycles (the decision cycle's gamma is its own).
SETTINGS = dict(
    gamma=0.9,
    learning_starts=100,
    batch_size=64,
    train_freq=1,
    target_update_interval=50,
    learning_rate=1e-3,
    policy_kwargs={"net_arch": [32]},
    seed=0,
)


def _decision_model(**kwargs):
    settings = {**SETTINGS, "gamma": DecisionCycle.GAMMA, "semi_mdp": True}
    return D3QL("MlpPolicy", gym.wrappers.TimeLimit(DecisionCycle(), 200), **{**settings, **kwargs})


def _model(**kwargs):
    return D3QL("MlpPolicy", gym.wrappers.TimeLimit(Cycle(), 200), **{**SETTINGS, **kwargs})


def test_the_learned_average_reward_converges_to_the_gain_of_the_policy():
    model = _model(reward_centering=True, centering_step_size=0.05)
    model.learn(1_000)
    assert model.average_reward == pytest.approx(0.75, abs=0.05)
    # The centered values are small: about (r - gain) sums, not gain / (1 - gamma) = 7.5.
    with th.no_grad():
        q = model.q_net(th.eye(4)).numpy().ravel()
    assert np.abs(q).max() < 2.0


def test_centering_subtracts_the_average_reward_per_discounted_slot():
    model = _decision_model(reward_centering=True, initial_average_reward=0.5)
    model.learn(200)
    data = model.replay_buffer.sample(64)
    plain = _decision_model()
    plain.policy.load_state_dict(model.policy.state_dict())
    # A decision of k slots: G differs by r_bar (1 + gamma + ... + gamma^(k-1)).
    slots = np.array(DecisionCycle.SLOTS)[data.observations.numpy().argmax(1)]
    assert len(np.unique(slots)) == 4
    discounted_slots = np.array([sum(DecisionCycle.GAMMA**j for j in range(k)) for k in slots])
    difference = plain.compute_target_q_values(data) - model.compute_target_q_values(data)
    np.testing.assert_allclose(
        difference.numpy().ravel(), model.average_reward * discounted_slots, rtol=1e-5
    )


def test_the_average_reward_ends_near_the_gain_whatever_its_initial_value():
    estimates = []
    for initial in (3.0, -2.0):
        model = _decision_model(
            reward_centering=True,
            centering_step_size=0.05,
            initial_average_reward=initial,
            batch_size=256,  # the estimate's noise about 0.007, the tolerance below 0.05
        )
        model.learn(600)
        estimates.append(model.average_reward)
    assert estimates[0] == pytest.approx(estimates[1], abs=0.01)
    assert estimates[0] == pytest.approx(DecisionCycle.GAIN, abs=0.05)


def test_the_average_reward_is_saved_and_logged(tmp_path):
    model = _model(reward_centering=True)
    model.learn(300)
    model.save(tmp_path / "m")
    loaded = D3QL.load(tmp_path / "m")
    assert loaded.reward_centering and loaded.average_reward == model.average_reward
    assert loaded.average_reward != 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"reward_centering": 1}, "reward_centering must be True or False"),
        ({"reward_centering": True, "gamma": 1.0}, "reward_centering needs gamma < 1"),
        ({"centering_step_size": -0.1}, r"centering_step_size must be a number in \[0, 1\]"),
        ({"initial_average_reward": float("nan")}, "initial_average_reward must be a finite"),
    ],
)
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        D3QL("MlpPolicy", Cycle(), **kwargs)

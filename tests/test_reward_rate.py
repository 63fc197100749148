"""Reward rates from the setting itself (sb3_d3ql.common.reward_rate) and progress in slots."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sb3_d3ql import D3QL, StopTrainingOnSlotBudget
from sb3_d3ql.common.reward_rate import GreedyRewardRate, RewardRate
from sb3_d3ql.experiments.fixed_policy_rate import FixedPolicyRewardRate


class DecisionCycle(gym.Env):
    """Decisions of several slots: states 0, 1 in a cycle, one action; the decision from state
    0 lasts 1 slot and earns 2, from state 1 it lasts 3 slots and earns 3. Per slot the gain is
    5 / 4 = 1.25 (per decision 2.5; the mean of the decisions' rates, 1.5)."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Discrete(1)
    DECISIONS = ((2.0, 1), (3.0, 3))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return self._obs(), {}

    def step(self, action):
        reward, slots = self.DECISIONS[self.s]
        self.s = 1 - self.s
        info = {"slots": slots, "slot_reward_sum": reward}
        return self._obs(), reward, False, False, info

    def _obs(self):
        return np.eye(2, dtype=np.float32)[self.s]


class TwoActions(DecisionCycle):
    """One state, two actions: action 0 earns 2 in 1 slot (rate 2), action 1 earns 3 in 3 slots
    (rate 1); both taken at random the rate of all decisions is 5 / 4."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def step(self, action):
        reward, slots = self.DECISIONS[int(action)]
        info = {"slots": slots, "slot_reward_sum": reward}
        return self._obs(), reward, False, False, info

    def _obs(self):
        return np.ones(1, dtype=np.float32)


def _model(env, **kwargs):
    options = {
        "gamma": 0.9,
        "learning_starts": 20,
        "batch_size": 16,
        "train_freq": 1,
        "target_update_interval": 50,
        "policy_kwargs": {"net_arch": [16]},
        "seed": 0,
        "semi_mdp": True,
        "reward_centering": True,
        "centering_step_size": 0.0,
    }
    return D3QL("MlpPolicy", gym.wrappers.TimeLimit(env, 100), **{**options, **kwargs})


def test_reward_rate_is_reward_over_slots_and_forgets_its_initial_value():
    rates = [RewardRate(initial=initial) for initial in (-3.0, 0.0, 7.0)]
    for rate in rates:
        assert rate.value == rate.initial
        for _ in range(10):
            for reward, slots in DecisionCycle.DECISIONS:
                rate.update(reward, slots)
    assert [r.value for r in rates] == pytest.approx([1.25] * 3)
    forgetting = RewardRate(horizon=4.0)
    forgetting.update(10.0, 1)
    forgetting.update(0.0, 4)  # weights exp(-4 / 4) = 1/e on the first decision
    assert forgetting.value == pytest.approx(10 / np.e / (1 / np.e + 4))


@pytest.mark.parametrize("horizon", [None, 500.0])
def test_greedy_rate_converges_to_the_gain_per_slot_from_any_initial_value(horizon):
    found = []
    for initial in (-2.0, 0.0, 5.0):
        model = _model(DecisionCycle())
        model.learn(300, callback=GreedyRewardRate(horizon=horizon, initial=initial))
        found.append(model.average_reward)
    # The decisions' durations weigh them: not 2.5 (per decision) nor 1.5 (mean of rates).
    assert found == pytest.approx([1.25] * 3, abs=0.02)


def test_greedy_rate_counts_only_greedy_decisions():
    # Always exploring, a frozen network: half the decisions take the greedy action.
    model = _model(
        TwoActions(), learning_rate=0.0, exploration_initial_eps=1.0, exploration_final_eps=1.0
    )
    model.learn(400, callback=GreedyRewardRate(horizon=None))
    greedy, _ = model.policy.predict(np.ones((1, 1), dtype=np.float32), deterministic=True)
    reward, slots = TwoActions.DECISIONS[int(greedy[0])]
    assert model.average_reward == pytest.approx(reward / slots)


def test_the_external_rate_is_used_in_the_targets_and_not_learned():
    model = _model(DecisionCycle(), initial_average_reward=0.7)
    model.learn(200)
    assert model.average_reward == 0.7
    data = model.replay_buffer.sample(8)
    plain = _model(DecisionCycle(), reward_centering=False)
    plain.policy.load_state_dict(model.policy.state_dict())
    durations = (1 - data.discounts) / (1 - model.gamma)
    difference = plain.compute_target_q_values(data) - model.compute_target_q_values(data)
    np.testing.assert_allclose(difference.numpy(), 0.7 * durations.numpy(), rtol=1e-5)


def test_rate_callbacks_need_an_external_rate():
    model = _model(DecisionCycle(), centering_step_size=0.05)
    with pytest.raises(ValueError, match="centering_step_size=0"):
        model.learn(50, callback=GreedyRewardRate())
    with pytest.raises(ValueError, match="reward_centering=True"):
        _model(DecisionCycle(), reward_centering=False).learn(50, callback=GreedyRewardRate())


def test_fixed_policy_rate_is_measured_on_the_training_scenario():
    from envs import UAVConfig, evaluate, fixed_speed_policies
    from envs.wrappers import make_decision_env

    config = UAVConfig.source().replace(t_b=40)
    env = make_decision_env(config, reward_offset=0.1)
    model = D3QL(
        "MlpPolicy",
        env,
        gamma=0.995,
        learning_starts=10,
        reward_centering=True,
        centering_step_size=0.0,
        seed=0,
    )
    callback = FixedPolicyRewardRate(slots=2_000, factor=1.5, seed=3)
    model.learn(20, callback=callback)
    lowest = evaluate(fixed_speed_policies(config)["lowest"], config, n_slots=2_000, seed=3)
    # The wrapper already takes 0.1 per slot.
    assert model.average_reward == pytest.approx(1.5 * lowest.average_reward - 0.1)
    assert callback.rollout_slots == 2_000


def test_progress_in_slots_anneals_exploration_and_beta_over_the_slot_budget():
    def run(progress):
        model = _model(
            DecisionCycle(),
            reward_centering=False,
            prioritized_replay=True,
            exploration_fraction=0.5,
            exploration_final_eps=0.1,
        )
        # 400 slots are 200 decisions, a tenth of total_timesteps.
        model.learn(2_000, callback=StopTrainingOnSlotBudget(400, progress=progress))
        return model

    slots, decisions = run(True), run(False)
    assert slots._current_progress_remaining == pytest.approx(0.0, abs=0.01)
    assert slots.exploration_rate == pytest.approx(0.1)
    assert slots.replay_buffer.beta == pytest.approx(1.0, abs=0.01)
    assert slots.progress_source is None  # dropped when training ends
    assert decisions._current_progress_remaining == pytest.approx(0.9, abs=0.01)
    assert decisions.exploration_rate > 0.5


def test_progress_in_slots_needs_a_learner_with_a_progress_source():
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", gym.wrappers.TimeLimit(DecisionCycle(), 100), learning_starts=10)
    with pytest.raises(ValueError, match="progress_source"):
        model.learn(50, callback=StopTrainingOnSlotBudget(100, progress=True))


def test_gradient_steps_per_slot_scale_the_updates_with_the_slots():
    from sb3_d3ql.common.callbacks import GradientStepsPerSlot

    model = _model(DecisionCycle(), reward_centering=False, learning_starts=20)
    # 200 decisions after the warm-up alternate 1 and 3 slots: 400 slots, 200 updates.
    model.learn(220, callback=GradientStepsPerSlot(0.5))
    assert model._n_updates == pytest.approx(200, abs=2)
    with pytest.raises(ValueError, match="per_slot"):
        GradientStepsPerSlot(0)


def test_a_prior_weighs_the_initial_value_as_slots_of_decisions():
    rate = RewardRate(initial=2.0, prior_slots=10.0)
    assert rate.value == 2.0
    rate.update(0.0, 10)  # 10 slots at rate 0 against 10 prior slots at rate 2
    assert rate.value == pytest.approx(1.0)
    forgetting = RewardRate(horizon=10.0, initial=2.0, prior_slots=10.0)
    forgetting.update(0.0, 10)  # the prior, one decision earlier, weighs 1/e
    assert forgetting.value == pytest.approx(20 / np.e / (10 / np.e + 10))
    assert RewardRate(initial=2.0).update(0.0, 1) == 0.0  # no prior: the first decision replaces
    for bad in (-1.0, float("nan"), True, "10"):
        with pytest.raises(ValueError, match="prior_slots"):
            RewardRate(prior_slots=bad)


def test_greedy_rate_without_initial_starts_from_the_models_rate():
    model = _model(DecisionCycle(), initial_average_reward=0.8)
    callback = GreedyRewardRate(horizon=None, prior_slots=1e9)
    model.learn(300, callback=callback)
    # A prior of 1e9 slots at 0.8 outweighs 300 decisions of the cycle's 1.25.
    assert callback.rate.initial == 0.8 and model.average_reward == pytest.approx(0.8, abs=1e-3)
    model = _model(DecisionCycle(), initial_average_reward=0.8)
    model.learn(300, callback=GreedyRewardRate(horizon=None))  # no prior: the cycle's rate
    assert model.average_reward == pytest.approx(1.25, abs=0.02)


def _anchored_rate(gamma: float) -> float:
    """The rate at which DecisionCycle's centered values average 0 over its two states.

    ``V0 = 2 - rho + gamma V1``, ``V1 = 3 - rho D3 + gamma^3 V0`` with
    ``D3 = (1 - gamma^3) / (1 - gamma)``, and ``V0 + V1 = 0`` (the replay holds both states
    equally often): linear in ``(V0, V1, rho)``.
    """
    d3 = (1 - gamma**3) / (1 - gamma)
    a = np.array([[1.0, -gamma, 1.0], [-(gamma**3), 1.0, d3], [1.0, 1.0, 0.0]])
    return float(np.linalg.solve(a, np.array([2.0, 3.0, 0.0]))[2])


def test_the_value_anchor_identifies_the_rate_from_any_initial_value():
    # The SMART part is frozen at a wrong initial value (a prior of 1e9 slots), so only the
    # anchor can move the rate: from -2 and from 5 it ends at the one rate under which the
    # values of the cycle's states (decisions of 1 and 3 slots) average 0.
    expected = _anchored_rate(0.9)
    found, values = [], []
    for initial in (-2.0, 5.0):
        model = _model(DecisionCycle(), learning_rate=3e-3, target_update_interval=20)
        callback = GreedyRewardRate(
            horizon=None, initial=initial, prior_slots=1e9, anchor_step=0.01, anchor_batch=32
        )
        model.learn(3000, callback=callback)
        found.append(model.average_reward)
        values.append(callback._mean_value())
    assert found == pytest.approx([expected] * 2, abs=0.05)
    assert values == pytest.approx([0.0, 0.0], abs=0.5)
    # Without the anchor the values carry the rate's error: (gain - rho) / (1 - gamma) per state.
    model = _model(DecisionCycle(), learning_rate=3e-3, target_update_interval=20)
    callback = GreedyRewardRate(horizon=None, initial=-2.0, prior_slots=1e9)
    model.learn(3000, callback=callback)
    assert model.average_reward == pytest.approx(-2.0, abs=1e-3) and callback._mean_value() > 20


def test_bad_anchor_options_are_refused():
    for bad in (-0.1, float("nan"), True):
        with pytest.raises(ValueError, match="anchor_step"):
            GreedyRewardRate(anchor_step=bad)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="anchor_batch"):
            GreedyRewardRate(anchor_batch=bad)


def test_a_greedy_rate_reused_for_a_new_model_starts_afresh():
    # rl-zoo3's -optimize passes the same callback objects to every trial's new model.
    callback = GreedyRewardRate(horizon=None, initial=5.0)
    first = _model(DecisionCycle())
    first.learn(300, callback=callback)
    assert first.average_reward == pytest.approx(1.25, abs=0.02)
    second = _model(DecisionCycle())
    second.learn(10, callback=callback)  # within learning_starts: no greedy decision yet
    assert second.average_reward == 5.0 and callback.rate.count == 0
    # A model that continues learning keeps its rate and the decisions counted so far.
    callback = GreedyRewardRate(horizon=None, initial=5.0)
    first.learn(100, callback=callback)
    counted = callback.rate.count
    first.learn(10, callback=callback, reset_num_timesteps=False)
    assert callback.rate.count == counted + 10

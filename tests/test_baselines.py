"""Fixed-speed baselines and ``envs.evaluate`` (the paper's per-slot metrics)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from envs import FixedSpeedPolicy, UAVConfig, UAVDataCollectionEnv, evaluate, fixed_speed_policies

N_SLOTS = 100_000


def expected_and_sigma(policy: FixedSpeedPolicy, config: UAVConfig, n_slots: int):
    """Exact expected average reward of a fixed-speed run and the std. error of its estimate.

    The path of a fixed-speed policy is deterministic; only the packets are random. So the
    expectation replaces each packet by its probability ``p(s)``, and the sampled average has
    variance ``sum_t p_t (1 - p_t) w1^2 / n^2``.
    """
    env = UAVDataCollectionEnv(config)
    env.reset(seed=0)
    model, total, var = config.model, 0.0, 0.0
    for _ in range(n_slots):
        s, e, slots_left = env.state
        flying = not slots_left and e > 0
        _, reward, _, _, info = env.step(policy.action)
        if flying:
            p = model.p[s]
            total += reward - config.w1 * info["packets"] + config.w1 * p
            var += config.w1**2 * p * (1 - p)
        else:
            total += reward
    return total / n_slots, math.sqrt(var) / n_slots


def test_fixed_speeds_score_the_spec_figures_on_m_s():
    config = UAVConfig.source()
    policies = fixed_speed_policies(config)
    scores = {k: evaluate(p, config, n_slots=N_SLOTS, seed=0) for k, p in policies.items()}
    assert scores["lowest"].average_reward > scores["middle"].average_reward
    assert scores["middle"].average_reward > scores["highest"].average_reward
    # Spec: about 0.36, 0.15 and 0.0.
    for name, figure in [("lowest", 0.36), ("middle", 0.15), ("highest", 0.0)]:
        assert scores[name].average_reward == pytest.approx(figure, abs=0.015)
    # The sampled lowest-speed figure is within 4 standard errors (about 0.006) of its exact
    # expectation over the same path.
    mean, sigma = expected_and_sigma(policies["lowest"], config, N_SLOTS)
    assert sigma < 0.002
    assert abs(scores["lowest"].average_reward - mean) < 4 * sigma
    for result in scores.values():  # fixed speeds never return by choice
        assert result.voluntary_returns == 0 and result.forced_returns > 0
        assert result.mean_energy_at_return == 0.0


def test_metrics_are_consistent_with_the_per_slot_rules():
    config = UAVConfig.source(p=(1.0, 1.0, 1.0, 1.0), t_b=10)
    r = evaluate(FixedSpeedPolicy(3, config), config, n_slots=1_000)
    # 75 flying slots (300 / 4) then a forced return far from the station.
    assert r.forced_returns >= 1
    flying_fraction = r.energy_per_slot / 4
    assert r.throughput == pytest.approx(flying_fraction)  # one packet per flying slot
    assert r.average_reward == pytest.approx(flying_fraction * (1 + 1 - 0.3226 * 4))


def test_vectorised_evaluation_reproduces_single_runs():
    policy = fixed_speed_policies()["middle"]
    both = evaluate(policy, "M_S", n_slots=3_000, seed=5, n_envs=2)
    single = [evaluate(policy, "M_S", n_slots=3_000, seed=s) for s in (5, 6)]
    assert both.per_env == tuple(single)
    assert both.average_reward == pytest.approx(np.mean([r.average_reward for r in single]))
    assert evaluate(policy, "M_S", n_slots=3_000, seed=5) == single[0]  # deterministic
    assert evaluate(policy, "M_S", n_slots=3_000, seed=7) != single[0]


def test_evaluate_hands_every_slot_of_every_copy_to_on_step():
    policy = fixed_speed_policies()["middle"]
    seen: dict[int, list[dict]] = {0: [], 1: []}
    both = evaluate(
        policy, "M_S", n_slots=2_000, seed=5, n_envs=2, on_step=lambda i, info: seen[i].append(info)
    )
    for i, result in enumerate(both.per_env):
        infos = seen[i]
        assert len(infos) == 2_000
        assert sum(info["packets"] for info in infos) == pytest.approx(result.throughput * 2_000)
        assert sum(info["forced_return"] for info in infos) == result.forced_returns
    assert (
        evaluate(policy, "M_S", n_slots=2_000, seed=5, on_step=lambda i, info: None)
        == both.per_env[0]
    )


def test_evaluate_accepts_wrapped_envs_and_ignores_their_time_limit():
    policy = fixed_speed_policies()["lowest"]
    env = gym.make("UAVDataCollection-v0", t_b=20, max_episode_steps=10)
    from_env = evaluate(policy, env, n_slots=2_000, seed=0)
    assert from_env == evaluate(policy, UAVConfig.source(t_b=20), n_slots=2_000, seed=0)
    assert from_env.forced_returns >= 5  # several battery cycles: far beyond 10 slots


def test_predict_signature_and_shapes():
    policy = FixedSpeedPolicy(2)
    action, state = policy.predict(np.zeros(3, np.float32))
    assert action.shape == () and action == 2 and state is None
    actions, _ = policy.predict(np.zeros((5, 3)), state=None, episode_start=np.ones(5))
    assert actions.tolist() == [2] * 5
    nora = FixedSpeedPolicy(1, UAVConfig(allow_return=False))
    assert nora.predict(np.zeros(3))[0] == 0


@pytest.mark.parametrize("level", [0, 4, 1.5])
def test_invalid_speed_level(level):
    with pytest.raises(ValueError, match=r"level must be an integer in \[1, 3\]"):
        FixedSpeedPolicy(level)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_slots": 0}, "n_slots must be an integer >= 1"),
        ({"n_envs": 0}, "n_envs must be an integer >= 1"),
        ({"config_or_env": gym.make("CartPole-v1")}, "config_or_env must be a UAVConfig"),
    ],
)
def test_evaluate_refuses_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        evaluate(FixedSpeedPolicy(1), **kwargs)


def test_the_exact_gain_of_a_fixed_speed_is_the_long_run_mean_of_its_path():
    from envs import solve

    config = UAVConfig.source(E=200)
    table = solve(config).table
    gains = {}
    for name, policy in fixed_speed_policies(config).items():
        mean, _ = expected_and_sigma(policy, config, 200_000)
        gains[name] = policy.exact_gain(table)
        # The path's mean differs from the cycle's mean by (transient) / n only.
        assert gains[name] == pytest.approx(mean, abs=5e-4)
    assert gains["lowest"] > gains["middle"] > gains["highest"]


def test_the_exact_gain_refuses_a_table_of_another_action_layout():
    from envs import solve

    table = solve(UAVConfig.source(E=100)).table
    with pytest.raises(ValueError, match="allow_return"):
        FixedSpeedPolicy(1, UAVConfig(allow_return=False)).exact_gain(table)


def test_evaluate_refuses_a_fixed_speed_built_for_another_action_layout():
    nora = UAVConfig.source(allow_return=False)
    lowest = fixed_speed_policies(UAVConfig.source())["lowest"]  # action 1: level 1 with return
    with pytest.raises(
        ValueError, match=r"allow_return=True\); the env has 3 speed levels and allow_return=False"
    ):
        evaluate(lowest, nora, n_slots=10)
    fitting = fixed_speed_policies(nora)["lowest"]
    assert evaluate(fitting, nora, n_slots=2_000).energy_per_slot == pytest.approx(
        evaluate(lowest, UAVConfig.source(), n_slots=2_000).energy_per_slot
    )


def test_evaluate_refuses_an_object_without_predict_and_the_baselines_take_a_scenario_name():
    with pytest.raises(ValueError, match=r"policy must have SB3's predict.*got None"):
        evaluate(None, "M_S", n_slots=10)
    no_return = UAVConfig.source(allow_return=False)
    assert fixed_speed_policies("M_S")["lowest"].action == 1  # action 0 is the return
    assert fixed_speed_policies(no_return)["lowest"].action == 0
    by_name = fixed_speed_policies("M_T1")["highest"]
    assert evaluate(by_name, "M_T1", n_slots=500) == evaluate(
        fixed_speed_policies(UAVConfig.scenario("M_T1"))["highest"], "M_T1", n_slots=500
    )


def test_evaluate_refuses_an_exact_policy_of_another_loop_or_capacity():
    from envs import solve

    small = UAVConfig.source(E=20)
    policy = solve(small).policy
    message = r"computed for a setting \(of scenario .*\) whose E differs from the env's"
    with pytest.raises(ValueError, match=message):
        evaluate(policy, UAVConfig.source(), n_slots=10)
    with pytest.raises(ValueError, match="whose allow_return differs"):
        evaluate(policy, small.replace(allow_return=False), n_slots=10)
    with pytest.raises(ValueError, match="whose number of speed levels differs"):
        evaluate(policy, small.replace(speeds=(1.0, 3.0), costs=(2.0, 3.0)), n_slots=10)
    # Another packet probability keeps the states and actions: the table applies.
    assert evaluate(policy, small.replace(p=(0.5, 0.5, 0.5, 0.5)), n_slots=100).n_slots == 100

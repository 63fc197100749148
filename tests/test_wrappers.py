"""DecisionWrapper / HoldPolicy (semi-MDP view) and SemiMDPReplayBuffer."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from envs import RETURN, UAVConfig, UAVDataCollectionEnv, evaluate, fixed_speed_policies
from envs.wrappers import DecisionWrapper, HoldPolicy, decision_lattice
from sb3_d3ql.common.buffers import SemiMDPReplayBuffer


def wrapped(hold=1, gamma=1.0, segment=None, reward_offset=0.0, **overrides):
    env = DecisionWrapper(
        UAVDataCollectionEnv(**overrides),
        hold=hold,
        segment=segment,
        gamma=gamma,
        reward_offset=reward_offset,
    )
    env.reset(seed=0)
    return env


def test_a_speed_decision_lasts_hold_slots():
    env = wrapped(hold=3, p=(0.0,) * 4)
    _obs, reward, _, _, info = env.step(3)
    assert info["slots"] == 3 and env.unwrapped.state == (15, 300 - 12, 0)
    assert reward == pytest.approx(3 * (1 - 0.3226 * 4))
    assert info["energy_used"] == 12 and info["packets"] == 0


def test_rewards_inside_a_decision_are_discounted_per_slot():
    env = wrapped(hold=3, gamma=0.5, p=(1.0,) * 4)
    _, reward, _, _, _ = env.step(1)
    r = 1 + 1 - 0.3226 * 2
    assert reward == pytest.approx(r * (1 + 0.5 + 0.25))


def test_a_return_decision_spans_the_whole_replenishment():
    env = wrapped(hold=4, t_b=10)
    env.step(1)  # s = 4 after 4 slots
    obs, reward, _, _, info = env.step(RETURN)
    assert info["slots"] == 10 + 2 * 4 and info["voluntary_return"]
    assert reward == pytest.approx(env.unwrapped.config.r_b_floor)  # full-ish battery: floor
    np.testing.assert_allclose(obs, [0.04, 0.0, 1.0], rtol=1e-6)  # resumed, never (-1, -1, -1)


def test_a_forced_return_ends_the_decision_after_the_replenishment():
    env = wrapped(hold=5, E=4, t_b=3)
    obs, _reward, _, _, info = env.step(3)  # slot 1 empties the battery, slot 2 is forced back
    assert info["forced_return"] and not info["voluntary_return"]
    assert info["slots"] == 1 + (2 * 5 + 3)
    assert env.unwrapped.state == (5, 4, 0) and obs[2] == 1.0


def test_truncation_inside_a_decision_ends_it():
    env = DecisionWrapper(gym.make("UAVDataCollection-v0", max_episode_steps=5), hold=3, gamma=0.99)
    env.reset(seed=0)
    assert env.step(1)[3] is False
    _, _, _, truncated, info = env.step(1)
    assert truncated and info["slots"] == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hold": 0}, "hold must be an integer >= 1"),
        ({"gamma": 0.0}, r"gamma must be in \(0, 1\]"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DecisionWrapper(UAVDataCollectionEnv(), **kwargs)
    with pytest.raises(ValueError, match="needs a UAVDataCollectionEnv"):
        DecisionWrapper(gym.make("CartPole-v1"))


class Alternating:
    """Flies level 1 and 3 on alternate decisions; counts how often it is asked."""

    def __init__(self):
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return np.full(len(obs), 1 + 2 * (self.calls % 2 == 0)), None


def test_hold_policy_replays_the_wrapped_decisions_in_the_per_slot_env():
    hold, slots = 3, 2_000
    inner = Alternating()
    per_slot = evaluate(HoldPolicy(inner, hold=hold), "M_S", n_slots=slots, seed=4)
    env = wrapped(hold=hold)
    env.reset(seed=4)
    policy, total, used = Alternating(), 0.0, 0
    obs = np.zeros((1, 3))
    while used < slots:
        _, reward, _, _, info = env.step(int(policy.predict(obs)[0][0]))
        total, used = total + reward, used + info["slots"]
    # Same decisions, same packets: the last decision may overrun the evaluation's window.
    assert abs(total / used - per_slot.average_reward) < 0.01
    assert inner.calls == pytest.approx(policy.calls, abs=2)


@pytest.mark.parametrize(("level", "slots"), [(1, 15), (2, 5), (3, 3)])
def test_a_segment_decision_lasts_until_the_segment_is_flown(level, slots):
    env = wrapped(segment=15)
    _, _, _, _, info = env.step(level)
    assert info["slots"] == slots and env.unwrapped.state[0] == 15


def test_hold_policy_replays_segment_decisions():
    inner = Alternating()
    per_slot = evaluate(
        HoldPolicy(inner, segment=15, config=UAVConfig()), "M_S", n_slots=3_000, seed=2
    )
    env = wrapped(segment=15)
    env.reset(seed=2)
    policy, total, used = Alternating(), 0.0, 0
    while used < 3_000:
        _, reward, _, _, info = env.step(int(policy.predict(np.zeros((1, 3)))[0][0]))
        total, used = total + reward, used + info["slots"]
    assert abs(total / used - per_slot.average_reward) < 0.01
    assert inner.calls == pytest.approx(policy.calls, abs=2)


def test_hold_and_segment_are_exclusive():
    with pytest.raises(ValueError, match="give hold"):
        DecisionWrapper(UAVDataCollectionEnv(), hold=2, segment=15)
    with pytest.raises(ValueError, match="segment must be None or an integer >= 1"):
        HoldPolicy(Alternating(), segment=0)
    with pytest.raises(ValueError, match="segment needs config"):
        HoldPolicy(Alternating(), segment=15)


class ByPosition:
    """A speed that depends on the observed position: wrong decision timing changes it."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(obs).reshape(-1, 3)
        metres = np.rint((obs[:, 0] + obs[:, 1]) * 100).astype(int)
        return 1 + metres % 3, None


def test_hold_of_one_is_the_policy_itself():
    policy = ByPosition()
    direct = evaluate(policy, n_slots=3_000)
    assert evaluate(HoldPolicy(policy, hold=1), n_slots=3_000) == direct
    # The comparison can fail: holding each decision two slots is another policy.
    assert evaluate(HoldPolicy(policy, hold=2), n_slots=3_000) != direct


@pytest.mark.parametrize("t_b", [0, 1])
def test_hold_policy_asks_a_new_decision_after_a_one_slot_replacement(t_b):
    # At the station with t_b <= 1 the whole return takes one slot: no (-1, -1, -1) follows.
    config = UAVConfig(t_b=t_b)
    assert config.model.t_e[0] == 1

    class ReturnAtTheStationWithLowBattery:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            obs = np.asarray(obs).reshape(-1, 3)
            at_station = (obs[:, 0] == 0) & (obs[:, 1] == 0) & (obs[:, 2] < 0.5)
            return np.where(at_station, RETURN, 3), None

    result = evaluate(
        HoldPolicy(ReturnAtTheStationWithLowBattery(), segment=15, config=config),
        config,
        n_slots=3_000,
    )
    assert result.voluntary_returns > 0
    assert result.throughput > 0.05  # it flies again after each return


def test_hold_policy_ends_a_decision_at_a_forced_return():
    # 16 decisions of 3 slots at level 3 (5 m, 4 units a slot) fly one lap of 240 m and use
    # 192 units: the 17th decision starts at the station with an empty battery and is a
    # forced return of one slot (t_b = 0); the 18th must start right after it.
    config = UAVConfig(E=192, t_b=0)

    class SlowOn17th:
        def __init__(self):
            self.calls = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            return np.full(len(np.asarray(obs).reshape(-1, 3)), 1 if self.calls == 17 else 3), None

    wrapper = DecisionWrapper(UAVDataCollectionEnv(config), hold=3, gamma=1.0)
    wrapper.reset(seed=0)
    policy, decisions = SlowOn17th(), []
    while len(decisions) < 60:
        action = int(policy.predict(np.zeros((1, 3)))[0][0])
        _, _, _, _, info = wrapper.step(action)
        decisions += [action] * info["slots"]
    assert decisions[48] == 1 and decisions[49:52] == [3, 3, 3]
    replay = HoldPolicy(SlowOn17th(), hold=3, config=config)
    env = UAVDataCollectionEnv(config)
    obs, _ = env.reset(seed=0)
    state, per_slot_actions = None, []
    for _ in range(60):
        action, state = replay.predict(obs[None], state)
        per_slot_actions.append(int(action[0]))
        obs, *_ = env.step(int(action[0]))
    assert per_slot_actions == decisions[:60]


def test_a_time_limit_inside_a_replacement_ends_on_the_resumed_working_state():
    from stable_baselines3.common.monitor import Monitor

    # Fly 2 slots to s = 2, return: 2 + 10 + 2 = 14 replenishing slots; the limit is at 8.
    limited = Monitor(gym.make("UAVDataCollection-v0", max_episode_steps=8))
    env = DecisionWrapper(limited, hold=2, gamma=0.99, reward_offset=0.4)
    env.reset(seed=0)
    flown = env.step(1)[4]["slot_reward_sum"]
    obs, reward, terminated, truncated, info = env.step(RETURN)
    assert truncated and not terminated
    assert not (obs == -1).all() and obs[2] == 1.0  # the working state it resumes in
    np.testing.assert_allclose(obs, [0.02, 0.0, 1.0], rtol=1e-6)
    assert info["slots"] == 14 and not info["replenishing"] and info["energy"] == 300
    assert info["voluntary_return"]
    # The Monitor saw every slot, the cut at the end of the replacement.
    assert info["episode"]["l"] == 2 + 14 == limited.get_total_steps()
    # The idle slots past the limit are charged the offset too (discounted by gamma).
    return_reward = env.unwrapped.model.return_reward(300 - 4, 2)
    expected = sum(0.99**i * ((return_reward if i == 0 else 0.0) - 0.4) for i in range(14))
    assert reward == pytest.approx(expected)
    assert info["episode"]["r"] == pytest.approx(flown + return_reward)  # its slots' rewards
    # The next episode is cut at the limit again: 4 decisions of 2 slots.
    env.reset(seed=1)
    cuts = [env.step(1)[3] for _ in range(4)]
    assert cuts == [False, False, False, True] and limited.get_total_steps() == 16 + 8


class ReturnEveryFourth:
    """Fly at the highest speed and return every fourth decision (from anywhere on the loop)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, obs: np.ndarray) -> int:
        self.calls += 1
        return RETURN if self.calls % 4 == 0 else 3


@pytest.mark.parametrize("limit", [40, 97])
def test_monitor_under_the_decision_wrapper_counts_every_slot_the_env_runs(monkeypatch, limit):
    from stable_baselines3.common.monitor import Monitor

    from sb3_d3ql.zoo import PerSlotEpisodeStatistics

    # The rl-zoo3 training chain: gym.make(id, **env_kwargs) -> Monitor -> env_wrapper list.
    made = gym.make("UAVDataCollection-v0", max_episode_steps=limit, random_start=True)
    monitor = Monitor(made)
    env = PerSlotEpisodeStatistics(
        DecisionWrapper(monitor, segment=15, gamma=0.995, reward_offset=0.4086)
    )
    uav = env.unwrapped
    ran = {"slots": 0}
    step = uav.step

    def counted(action):
        ran["slots"] += 1
        return step(action)

    monkeypatch.setattr(uav, "step", counted)
    policy, obs = ReturnEveryFourth(), env.reset(seed=0)[0]
    episode_slots, episode_reward, episodes = 0, 0.0, []
    for _ in range(400):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        episode_slots += info["slots"]
        episode_reward += info["slot_reward_sum"]
        if terminated or truncated:
            assert not (obs == -1).all()  # the cut ends on a working state
            # The episode statistics cover the same slots and rewards as the decisions.
            assert info["episode"]["l"] == episode_slots >= limit
            assert info["episode"]["r"] == pytest.approx(episode_reward / episode_slots)
            episodes.append(episode_slots)
            episode_slots, episode_reward = 0, 0.0
            obs, _ = env.reset()
    assert len(episodes) > 10
    assert any(length > limit for length in episodes)  # some cuts fell inside a replacement
    assert monitor.get_total_steps() == ran["slots"] == sum(episodes) + episode_slots
    assert sum(monitor.get_episode_lengths()) == sum(episodes)


def test_semi_mdp_buffer_discounts_by_duration():
    env = UAVDataCollectionEnv()
    buf = SemiMDPReplayBuffer(10, env.observation_space, env.action_space, gamma=0.9)
    obs = np.zeros((1, 3), np.float32)
    for slots in (1, 3, 10):
        buf.add(obs, obs, np.array([[1]]), np.array([1.0]), np.array([False]), [{"slots": slots}])
    buf.add(obs, obs, np.array([[1]]), np.array([1.0]), np.array([False]), [{}])
    samples = buf._get_samples(np.arange(4))
    np.testing.assert_allclose(
        samples.discounts.numpy().ravel(), [0.9, 0.9**3, 0.9**10, 0.9], rtol=1e-6
    )
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        SemiMDPReplayBuffer(10, env.observation_space, env.action_space, gamma=1.5)


def test_d3ql_targets_use_the_semi_mdp_discounts():
    import torch as th

    from sb3_d3ql import D3QL

    env = DecisionWrapper(UAVDataCollectionEnv(), hold=2, gamma=0.9)
    model = D3QL(
        "MlpPolicy",
        env,
        gamma=0.9,
        learning_starts=0,
        buffer_size=100,
        replay_buffer_class=SemiMDPReplayBuffer,
        replay_buffer_kwargs={"gamma": 0.9},
    )
    model.learn(30)
    data = model.replay_buffer._get_samples(np.arange(model.replay_buffer.size()))
    slots = model.replay_buffer.slots[: model.replay_buffer.size(), 0]
    assert (slots >= 2).all()
    target = model.compute_target_q_values(data)
    with th.no_grad():
        next_q = model.q_net_target(data.next_observations).gather(
            1, model.q_net(data.next_observations).argmax(1, keepdim=True)
        )
    expected = data.rewards.numpy() + 0.9 ** slots[:, None] * next_q.numpy()
    np.testing.assert_allclose(target.numpy(), expected, rtol=1e-5)


def test_random_start_draws_reproducible_working_states():
    env = UAVDataCollectionEnv(random_start=True)
    starts = []
    for seed in (0, 0, 1):
        env.reset(seed=seed)
        starts.append(env.state)
    assert starts[0] == starts[1] != starts[2]
    more = [env.reset()[1] for _ in range(60)]
    assert len({info["position"] for info in more}) > 30  # spread over the loop
    assert all(1 <= info["energy"] <= 300 for info in more)
    _, info = env.reset(options={"state": (5, 7)})
    assert (info["position"], info["energy"]) == (5, 7)
    # evaluate always starts at (0, E), whatever the env it is given
    fixed = evaluate(fixed_speed_policies()["lowest"], env, n_slots=500, seed=3)
    assert fixed == evaluate(fixed_speed_policies()["lowest"], "M_S", n_slots=500, seed=3)
    with pytest.raises(ValueError, match="random_start must be True or False"):
        UAVDataCollectionEnv(random_start="yes")


def test_random_start_on_a_lattice_draws_every_lattice_state_and_no_other():
    env = UAVDataCollectionEnv(random_start=True, start_lattice=(15, 7), E=100)
    env.reset(seed=0)
    starts = [(info["position"], info["energy"]) for info in (env.reset()[1] for _ in range(4000))]
    assert {s for s, _ in starts} == set(range(0, 240, 15))
    assert {e for _, e in starts} == set(range(2, 101, 7))  # 100, 93, ..., 2: down from E, >= 1
    # the default lattice is every working state with e >= 1
    env = UAVDataCollectionEnv(random_start=True, E=20)
    env.reset(seed=0)
    starts = [env.reset()[1] for _ in range(3000)]
    assert {info["position"] for info in starts} == set(range(240))
    assert {info["energy"] for info in starts} == set(range(1, 21))


@pytest.mark.parametrize(
    ("lattice", "message"),
    [
        ((0, 1), r"start_lattice metres must be an integer in \[1, 240\], got 0"),
        ((241, 1), r"metres must be an integer in \[1, 240\], got 241"),
        ((15, 301), r"start_lattice units must be an integer in \[1, 300\], got 301"),
        ((1.5, 1), "metres must be an integer"),
        ((True, 1), "metres must be an integer"),
        ((15,), r"start_lattice must be a pair of integers \(metres, units\)"),
        ("15,3", "start_lattice must be a pair"),
    ],
)
def test_start_lattice_is_validated(lattice, message):
    with pytest.raises(ValueError, match=message):
        UAVDataCollectionEnv(start_lattice=lattice)


@pytest.mark.parametrize(
    ("config", "hold", "segment", "lattice"),
    [
        (UAVConfig(), 1, 15, (15, 3)),  # 15 m at 1, 3, 5 m/slot: 15, 5, 3 slots
        (UAVConfig.trajectory(), 1, 15, (5, 3)),  # a 160-m loop: gcd(160, 15)
        (UAVConfig(), 1, 10, (2, 4)),  # 10, 12, 10 m; 20, 12, 8 units
        (UAVConfig(), 1, None, (1, 1)),  # one slot: 1, 3, 5 m; 2, 3, 4 units
        (UAVConfig(), 4, None, (4, 4)),
        (UAVConfig(E=2), 1, None, (1, 1)),
    ],
)
def test_decisions_from_the_lattice_stay_on_it(config, hold, segment, lattice):
    assert decision_lattice(config, hold, segment) == lattice
    metres, units = lattice
    env = DecisionWrapper(UAVDataCollectionEnv(config), hold=hold, segment=segment, gamma=1.0)
    rng = np.random.default_rng(0)
    most = 4 * (hold if segment is None else segment)  # units a decision may take
    _, info = env.reset(seed=0)
    reached = set()
    for _ in range(300):  # random speeds, a return before the battery could run out
        fly = info["energy"] >= most
        _, _, _, _, info = env.step(int(rng.integers(1, 4)) if fly else RETURN)
        s, e = info["position"], info["energy"]
        assert s % metres == 0 and (config.E - e) % units == 0, (s, e)
        reached.add(s)
    if config.model.L // metres <= 32:  # and 300 decisions pass every position of the lattice
        assert reached == set(range(0, config.model.L, metres))


def test_aligned_starts_draw_the_states_the_decisions_reach():
    made = UAVDataCollectionEnv(random_start=True)
    env = DecisionWrapper(made, segment=15, gamma=1.0, aligned_starts=True)
    assert made.start_lattice == (15, 3)
    env.reset(seed=0)
    starts = [env.reset()[1] for _ in range(500)]
    assert {info["position"] for info in starts} == set(range(0, 240, 15))
    assert all((300 - info["energy"]) % 3 == 0 for info in starts)
    assert DecisionWrapper(UAVDataCollectionEnv(), segment=15).env.start_lattice == (1, 1)
    with pytest.raises(ValueError, match="aligned_starts must be True or False"):
        DecisionWrapper(UAVDataCollectionEnv(), segment=15, aligned_starts="yes")
    with pytest.raises(ValueError, match=r"aligned_starts=True aligns .* random_start=False"):
        DecisionWrapper(UAVDataCollectionEnv(), segment=15, aligned_starts=True)


def test_reset_into_a_given_state_is_validated():
    env = UAVDataCollectionEnv()
    obs, _info = env.reset(options={"state": (70, 150)})
    np.testing.assert_allclose(obs, [0.6, 0.1, 0.5], rtol=1e-6)
    with pytest.raises(ValueError, match=r"s in \[0, 239\] and e in \[0, 300\]"):
        env.reset(options={"state": (240, 10)})
    with pytest.raises(ValueError, match=r"options\['state'\] must be integers"):
        env.reset(options={"state": (1, 301)})


def test_reward_offset_is_charged_on_every_slot_replenishment_included():
    env = wrapped(hold=2, reward_offset=0.5, p=(0.0,) * 4)
    _, reward, _, _, _ = env.step(1)
    assert reward == pytest.approx(2 * (1 - 0.3226 * 2 - 0.5))
    _, reward, _, _, info = env.step(RETURN)  # s = 2: 10 + 2 * 2 slots, floor reward
    assert reward == pytest.approx(-10 - 0.5 * info["slots"]) and info["slots"] == 14
    assert info["slot_reward_sum"] == pytest.approx(-10)  # plain sum, no offset
    assert info["energy_at_return"] == 300 - 4


@pytest.mark.parametrize("in_decision", [False, True])
def test_a_decision_that_empties_the_battery_as_its_segment_ends(in_decision):
    # M_S: 15 m at level 1 costs 30 units, so from (225, 30) the UAV reaches the station empty.
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15, gamma=1.0,
                          forced_returns_in_decision=in_decision)  # fmt: skip
    env.reset(seed=0, options={"state": (225, 30)})
    _, _, _, _, info = env.step(1)
    if in_decision:  # on through the forced return (reward 0) and the t_b = 10 slots at s = 0
        assert info["forced_return"] and info["slots"] == 15 + 10
        assert env.unwrapped.state == (0, 300, 0)
        assert env.decision_format["replay_kwargs"]["forced_returns_in_decision"] is True
    else:  # the next decision, at the empty battery, is the forced return
        assert not info["forced_return"] and info["slots"] == 15
        assert env.unwrapped.state == (0, 0, 0)
        assert "forced_returns_in_decision" not in env.decision_format["replay_kwargs"]
        _, reward, _, _, info = env.step(2)
        assert info["forced_return"] and reward == 0.0 and info["slots"] == 10
    with pytest.raises(ValueError, match="forced_returns_in_decision must be True or False"):
        DecisionWrapper(UAVDataCollectionEnv(), segment=15, forced_returns_in_decision="yes")


class Lowest:
    """Always level 1; counts how often it is asked."""

    def __init__(self):
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        return np.ones(len(obs), dtype=np.int64), None


@pytest.mark.parametrize("in_decision", [False, True])
def test_hold_policy_asks_where_the_wrapper_does_around_an_empty_battery(in_decision):
    # Level 1 from (0, 300): 10 decisions of 30 units empty the battery as the 10th ends.
    kwargs = {"segment": 15, "forced_returns_in_decision": in_decision}
    env = DecisionWrapper(UAVDataCollectionEnv(), gamma=1.0, **kwargs)
    env.reset(seed=0)
    decisions = 0
    while True:
        decisions += 1
        if env.step(1)[4]["forced_return"]:
            break
    assert decisions == (10 if in_decision else 11)
    inner, per_slot = Lowest(), UAVDataCollectionEnv()
    replay = HoldPolicy(inner, config=UAVConfig(), **kwargs)
    obs, _ = per_slot.reset(seed=0)
    state = None
    while True:
        action, state = replay.predict(obs[None], state)
        obs, _, _, _, info = per_slot.step(int(action[0]))
        if info["forced_return"]:
            break
    assert inner.calls == decisions


def test_zone_ends_end_a_segment_at_the_zone_boundary():
    # M_T1: zones of 80 m, so 15-m segments from the station miss the boundary at 80 m.
    config = UAVConfig.trajectory()
    plain, ends = (
        DecisionWrapper(UAVDataCollectionEnv(config), segment=15, gamma=1.0, zone_ends=z)
        for z in (False, True)
    )
    for env in (plain, ends):
        env.reset(seed=0, options={"state": (75, 300)})
    assert plain.step(3)[4]["slots"] == 3 and plain.unwrapped.state[0] == 90
    assert ends.step(3)[4]["slots"] == 1 and ends.unwrapped.state[0] == 80  # the boundary
    ends.reset(seed=0, options={"state": (78, 300)})
    assert ends.step(2)[4]["slots"] == 1 and ends.unwrapped.state[0] == 81  # passed it
    ends.reset(seed=0, options={"state": (150, 300)})
    assert ends.step(1)[4]["slots"] == 10 and ends.unwrapped.state[0] == 0  # the station
    assert ends.decision_format["replay_kwargs"]["zone_ends"] is True
    assert "zone_ends" not in plain.decision_format["replay_kwargs"]


@pytest.mark.parametrize("forced", [False, True])
def test_zone_ends_change_nothing_while_decisions_stay_on_a_grid_that_holds_the_boundaries(
    forced,
):
    # M_S: 60-m zones. Random speeds, returning by choice below 30 units (what a 15-m decision
    # at most costs) keeps the decisions on the 15-m grid; running the battery out (forced)
    # leaves the UAV between grid points, where the zone ends cut some segments short.
    rng = np.random.default_rng(3)
    speeds = rng.integers(1, 4, size=400)
    runs = []
    for z in (False, True):
        env = DecisionWrapper(UAVDataCollectionEnv(), segment=15, gamma=1.0, zone_ends=z)
        env.reset(seed=5)
        run = []
        for a in speeds:
            a = RETURN if env.unwrapped.state[1] < 30 and not forced else int(a)
            run.append((env.step(a)[1], env.unwrapped.state))
        runs.append(run)
    assert (runs[0] != runs[1]) == forced


@pytest.mark.parametrize("config", [UAVConfig.trajectory(), UAVConfig.source(
    zone_lengths=(50, 70, 60, 60), E=90)])  # fmt: skip
def test_hold_policy_asks_where_the_wrapper_does_with_zone_ends(config):
    # A policy of random speeds and returns: the replay asks a decision at every slot where
    # the wrapper starts one (returns and forced returns included).
    kwargs = {"segment": 15, "zone_ends": True}
    rng = np.random.default_rng(0)
    choices = rng.integers(0, config.n_actions, size=300)
    env = DecisionWrapper(UAVDataCollectionEnv(config), gamma=1.0, **kwargs)
    env.reset(seed=0)
    wrapper_slots = [env.step(int(a))[4]["slots"] for a in choices]

    class Scripted:
        def __init__(self):
            self.calls = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.calls += 1
            return np.array([choices[self.calls - 1]]), None

    inner, per_slot = Scripted(), UAVDataCollectionEnv(config)
    replay = HoldPolicy(inner, config=config, **kwargs)
    obs, _ = per_slot.reset(seed=0)
    state, asked_at = None, []
    for slot in range(sum(wrapper_slots)):
        before = inner.calls
        action, state = replay.predict(obs[None], state)
        if inner.calls > before:
            asked_at.append(slot)
        obs, *_ = per_slot.step(int(action[0]))
    assert asked_at == list(np.cumsum([0, *wrapper_slots[:-1]]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hold": 3, "zone_ends": True}, "zone_ends=True ends segments"),
        ({"segment": 15, "zone_ends": 1}, "zone_ends must be True or False"),
    ],
)
def test_zone_ends_are_validated(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DecisionWrapper(UAVDataCollectionEnv(), **kwargs)
    with pytest.raises(ValueError, match=message):
        HoldPolicy(None, config=UAVConfig(), **kwargs)
    with pytest.raises(ValueError, match="not for aligned_starts"):
        DecisionWrapper(UAVDataCollectionEnv(random_start=True), segment=15, zone_ends=True,
                        aligned_starts=True)  # fmt: skip

"""The UAV environment against every rule of ``docs/model.md``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs import RETURN, UAVConfig, UAVDataCollectionEnv
from envs.config import as_config
from envs.model import UAVModel

SLOW, MID, FAST = 1, 2, 3


def make(**overrides) -> UAVDataCollectionEnv:
    env = UAVDataCollectionEnv(**overrides)
    env.reset(seed=0)
    return env


def replenishment_length(env: UAVDataCollectionEnv, action: int = RETURN) -> int:
    """Slots from the step taking ``action`` until the UAV works again (that step included)."""
    obs, *_ = env.step(action)
    slots = 1
    while np.array_equal(obs, [-1, -1, -1]):
        obs, *_ = env.step(SLOW)
        slots += 1
        assert slots < 10_000
    return slots


def eq4(cfg: UAVConfig, e: float, dist: float) -> float:
    value = cfg.c - cfg.w3 * math.exp(cfg.w4 * e) - cfg.w5 * math.exp(cfg.w6 * dist)
    return value if cfg.r_b_floor is None else max(value, cfg.r_b_floor)


# ---------------------------------------------------------------- replenishment (rules 1, 4)
def test_return_at_station_takes_t_b_slots():
    env = make(t_b=10)
    assert replenishment_length(env) == 10
    assert env.state == (0, 300, 0)


def test_return_one_metre_away_adds_two_flights():
    env = make(t_b=10, v_r=1.0)
    env.step(SLOW)  # s = 1
    assert replenishment_length(env) == 10 + 2


def test_return_time_rounds_flights_up_and_uses_return_speed():
    env = make(t_b=7, v_r=2.0)
    env.step(FAST)  # s = 5, l = 5 m, ceil(5 / 2) = 3 slots each way
    assert replenishment_length(env) == 7 + 2 * 3


def test_return_with_no_replacement_time_at_station_lasts_one_slot():
    env = make(t_b=0)
    obs, _reward, *_ = env.step(RETURN)
    assert not env.replenishing and obs[2] == 1.0


def test_voluntary_return_reward_is_eq4():
    env = make(E=40)
    env.step(SLOW)  # s = 1, e = 38
    _, reward, _, _, info = env.step(RETURN)
    cfg = env.config
    assert reward == pytest.approx(eq4(cfg, 38, 1.0))
    assert reward > 0  # docs/model.md: low energy near the station is rewarded
    assert info["voluntary_return"] and not info["forced_return"]
    assert info["energy_at_return"] == 38


def test_return_with_full_battery_or_far_away_is_clipped_at_the_floor():
    env = make()
    _, reward, *_ = env.step(RETURN)
    assert reward == env.config.r_b_floor == -10.0
    unclipped = make(r_b_floor=None)
    _, reward, *_ = unclipped.step(RETURN)
    assert reward == pytest.approx(eq4(unclipped.config, 300, 0.0))
    assert reward < -10


def test_replenishing_observation_reward_and_resume_at_same_position():
    env = make(t_b=5)
    for _ in range(3):
        env.step(MID)  # s = 9, e = 291
    obs, _, _, _, info = env.step(RETURN)
    dist = 9.0  # s = 9 lies on the first side, 9 m from the station
    t_e = 2 * math.ceil(dist) + 5
    assert np.array_equal(obs, [-1.0, -1.0, -1.0]) and obs.dtype == np.float32
    assert info["replenishing"] and info["slots_left"] == t_e - 1
    assert info["zone"] == -1 and info["energy"] == -1
    rewards = []
    for action in [RETURN, SLOW, MID, FAST] * 100:  # every action is idle
        obs, reward, _, _, info = env.step(action)
        rewards.append(reward)
        if not info["replenishing"]:
            break
    assert len(rewards) == t_e - 1 and rewards == [0.0] * (t_e - 1)
    assert env.state == (9, 300, 0)
    np.testing.assert_allclose(obs, [0.09, 0.0, 1.0], rtol=1e-6)


# ---------------------------------------------------------------- depletion (rule 2)
def test_depletion_forces_a_return_with_reward_zero():
    env = make(E=4, t_b=3)
    obs, reward, _, _, info = env.step(FAST)  # s = 5, e = 0
    assert env.state == (5, 0, 0) and obs[2] == 0.0
    obs, reward, _, _, info = env.step(FAST)  # any action: forced return
    assert reward == 0.0
    assert info["forced_return"] and not info["voluntary_return"]
    assert info["energy_at_return"] == 0 and info["packets"] == 0 and info["energy_used"] == 0
    assert info["slots_left"] == 2 * 5 + 3 - 1


def test_energy_never_goes_below_zero():
    env = make(E=3)
    env.step(FAST)  # cost 4 > e = 3
    assert env.state[1] == 0


# ---------------------------------------------------------------- flying (rule 3)
@pytest.mark.parametrize("level", [1, 2, 3])
@pytest.mark.parametrize("p", [0.0, 1.0])
def test_flying_reward_is_eq3(level, p):
    env = make(p=(p, p, p, p))
    cfg = env.config
    _, reward, _, _, info = env.step(level)
    m, v = cfg.costs[level - 1], cfg.speeds[level - 1]
    assert info["packets"] == int(p) and info["energy_used"] == m
    assert reward == pytest.approx(cfg.omega + cfg.w1 * p - cfg.w2 * m)
    assert env.state == (v, cfg.E - m, 0)


@pytest.mark.parametrize("config", ["M_S", "M_T1", UAVConfig(w1=0.7, w2=0.1, omega=0.3)])
def test_flying_rewards_equal_the_models_eq3_exactly(config):
    # The solver's table reads eq. 3 from the model: the env's rewards must be the same floats.
    for p in (0.0, 1.0):
        env = UAVDataCollectionEnv(config, p=(p,) * len(as_config(config).p))
        env.reset(seed=0)
        for level in range(1, env.config.n_speeds + 1):
            _, reward, _, _, info = env.step(level)
            assert info["packets"] == int(p)
            assert reward == float(env.model.speed_reward(level - 1, info["packets"]))


def test_the_env_takes_eq3_from_the_model(monkeypatch):
    # The model is the single home of eq. 3: another formula there is the env's reward too.
    def speed_reward(self, level, packets):
        return 10.0 * (np.asarray(level) + 1) + 100.0 * np.asarray(packets)

    monkeypatch.setattr(UAVModel, "speed_reward", speed_reward)
    env = make(p=(0.0, 1.0, 0.0, 0.0), E=1000)
    rewards = [env.step(level)[1] for level in (SLOW, MID, FAST)]  # s = 0, 1, 4: zone 1
    assert rewards == [10.0, 20.0, 30.0]
    for _ in range(11):
        env.step(FAST)  # s = 64: zone 2, where a packet arrives every slot
    assert env.step(MID)[1] == 120.0


def test_zone_of_a_slot_is_the_zone_at_its_start():
    # zone 1 (0-based 0) never has packets, zone 2 always: the slot that crosses counts zone 1.
    env = make(p=(0.0, 1.0, 0.0, 0.0), E=1000)
    for _ in range(11):
        env.step(FAST)  # s = 55
    _, _reward, _, _, info = env.step(FAST)  # starts in zone 1 at s = 55, ends in zone 2
    assert info["packets"] == 0 and info["zone"] == 1 and info["position"] == 60
    _, _, _, _, info = env.step(FAST)
    assert info["packets"] == 1


def test_loop_wraps_around():
    env = make(E=1000)
    for _ in range(48):
        obs, *_ = env.step(FAST)
    assert env.state[0] == 0
    np.testing.assert_allclose(obs[:2], [0.0, 0.0])
    obs, *_ = env.step(FAST)
    obs, *_ = env.step(SLOW)
    assert env.state[0] == 6


def test_observation_is_position_over_area_size_and_energy_fraction():
    env = make()
    for _ in range(14):
        obs, *_ = env.step(FAST)  # s = 70: second side, (60, 10)
    np.testing.assert_allclose(obs, [0.6, 0.1, (300 - 14 * 4) / 300], rtol=1e-6)
    assert env.observation_space.contains(obs)


def test_same_point_reads_the_same_in_every_scenario():
    a, b = make(config="M_S"), make(config="M_T1")
    for env in (a, b):
        for _ in range(8):
            _obs, *_ = env.step(FAST)
    np.testing.assert_allclose(a._obs()[:2], b._obs()[:2])  # (40, 0) in both


# ---------------------------------------------------------------- actions and variants
def test_no_return_variant_maps_actions_to_speed_levels():
    env = make(allow_return=False)
    assert env.action_space == gym.spaces.Discrete(3)
    _, _, _, _, info = env.step(0)
    assert info["energy_used"] == 2 and env.state[0] == 1  # action 0 = lowest speed
    env.step(2)
    assert env.state[0] == 6


@pytest.mark.parametrize("action", [-1, 4, 1.0, "1", np.array([1]), None])
def test_out_of_range_action_is_refused(action):
    env = make()
    with pytest.raises(ValueError, match=r"action must be an integer in \[0, 3\]"):
        env.step(action)


def test_numpy_integer_actions_are_accepted():
    env = make()
    env.step(np.int64(2))
    env.step(np.array(3))
    assert env.state[0] == 3 + 5


def test_info_keys():
    env = UAVDataCollectionEnv()
    _, info = env.reset(seed=1)
    keys = {
        "position",
        "zone",
        "energy",
        "packets",
        "energy_used",
        "replenishing",
        "slots_left",
        "voluntary_return",
        "forced_return",
        "energy_at_return",
    }
    assert set(info) == keys
    assert set(env.step(1)[4]) == keys


# ---------------------------------------------------------------- episodes and seeding
def test_reset_puts_uav_at_start_with_full_battery():
    env = make(t_b=3)
    for a in (FAST, FAST, RETURN):
        env.step(a)
    obs, info = env.reset()
    assert env.state == (0, 300, 0)
    np.testing.assert_allclose(obs, [0, 0, 1])
    assert info["position"] == 0 and info["energy"] == 300


def test_reset_options_other_than_state_are_refused_naming_the_accepted_key():
    env = make()
    for options in ({"start": (5, 7)}, {"state": (5, 7), "energy": 3}):
        with pytest.raises(
            ValueError,
            match=r"unknown reset option\(s\) \['(start|energy)'\]; accepted keys: "
            r"\['state'\]",
        ):
            env.reset(options=options)
    with pytest.raises(ValueError, match=r"options must be None or a dict with keys among"):
        env.reset(options=[("state", (5, 7))])
    env.reset(options={})  # no option: the usual start
    assert env.state == (0, 300, 0)


@pytest.mark.parametrize(
    "state",
    [5, (5,), (5, 7, 0), "57", (5.5, 7), (True, 7), (5, float("nan")), None, {"s": 5, "e": 7}],
)
def test_a_malformed_start_state_names_the_expected_form_and_ranges(state):
    env = make()
    with pytest.raises(
        ValueError,
        match=r"options\['state'\] must be integers \(s, e\) with s in \[0, 239\] and e in "
        r"\[0, 300\] \(metres, energy units\), got ",
    ):
        env.reset(options={"state": state})


@pytest.mark.parametrize("state", [(5, 7), [5, 7.0], np.array([5, 7]), (np.int64(5), np.int32(7))])
def test_a_start_state_may_be_any_pair_of_whole_numbers(state):
    env = make()
    obs, info = env.reset(options={"state": state})
    assert env.state == (5, 7, 0) and (info["position"], info["energy"]) == (5, 7)
    assert type(env.state[0]) is int and type(env.state[1]) is int
    np.testing.assert_allclose(obs, [0.05, 0.0, 7 / 300], rtol=1e-6)


def trajectory(env: gym.Env, seed: int, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(123).integers(0, env.action_space.n, n)
    observations, rewards = [obs], []
    for a in actions:
        obs, reward, *_ = env.step(a)
        observations.append(obs)
        rewards.append(reward)
    return np.array(observations), np.array(rewards)


def test_same_seed_same_trajectory_different_seed_different_packets():
    env = UAVDataCollectionEnv(p=(0.5, 0.5, 0.5, 0.5))
    o1, r1 = trajectory(env, seed=7)
    o2, r2 = trajectory(UAVDataCollectionEnv(p=(0.5, 0.5, 0.5, 0.5)), seed=7)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    _, r3 = trajectory(env, seed=8)
    assert not np.array_equal(r1, r3)


def test_passes_gymnasium_and_sb3_env_checkers():
    gym_check_env(gym.make("UAVDataCollection-v0", render_mode="rgb_array").unwrapped)
    sb3_check_env(UAVDataCollectionEnv(), warn=True)
    gym_check_env(gym.make("UAVDataCollectionTrajectory-v0").unwrapped)


# ---------------------------------------------------------------- registration
@pytest.mark.parametrize(
    ("env_id", "expected"),
    [
        ("UAVDataCollection-v0", UAVConfig.source()),
        ("UAVDataCollectionTrajectory-v0", UAVConfig.trajectory()),
        ("UAVDataCollectionArrival-v0", UAVConfig.arrival()),
    ],
)
def test_registered_ids_build_their_scenario(env_id, expected):
    env = gym.make(env_id)
    assert env.unwrapped.config == expected
    assert env.spec.max_episode_steps == envs.MAX_EPISODE_STEPS


def test_make_overrides_fields_and_time_limit():
    env = gym.make("UAVDataCollection-v0", t_b=20, p=[0.2, 0.2, 0.2, 0.2], max_episode_steps=5)
    assert env.unwrapped.config.t_b == 20 and env.unwrapped.config.p == (0.2,) * 4
    env.reset(seed=0)
    for i in range(5):
        _, _, terminated, truncated, _ = env.step(1)
        assert not terminated and truncated == (i == 4)


def test_unknown_override_is_refused_with_the_accepted_fields():
    with pytest.raises(ValueError, match=r"no field\(s\) \['tb'\].*accepted fields"):
        gym.make("UAVDataCollection-v0", tb=20)


def test_a_zones_packet_probability_by_its_paper_name_points_at_the_tuple_p():
    message = (
        r"p3 is the packet probability of zone 3, item 2 of the field p: .* "
        r"p=\(0.1, 0.25, 0.6, 0.15\)"
    )
    with pytest.raises(ValueError, match=message):
        gym.make("UAVDataCollection-v0", p3=0.25)
    with pytest.raises(ValueError, match="p3 is the packet probability of zone 3") as error:
        gym.make("UAVDataCollection-v0", p3=0.25, tb=20)
    assert "tb is" not in str(error.value)  # a hint for the paper's names only


def test_unknown_scenario_and_render_mode_are_refused():
    with pytest.raises(ValueError, match="unknown scenario 'M_X'"):
        UAVDataCollectionEnv("M_X")
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        UAVDataCollectionEnv(render_mode="human")


# ---------------------------------------------------------------- rendering
def test_rgb_array_frames_show_the_uav_moving():
    env = UAVDataCollectionEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(5):
        env.step(FAST)
    second = env.render()
    assert first.shape == second.shape == (400, 400, 3) and first.dtype == np.uint8
    assert (first != second).any(axis=-1).sum() > 50  # the dot moved, the energy bar shrank
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert UAVDataCollectionEnv().render() is None


def test_evaluate_refuses_a_model_of_another_action_layout():
    from sb3_d3ql import D3QL

    nora = D3QL("MlpPolicy", UAVDataCollectionEnv("M_S", allow_return=False))
    with pytest.raises(ValueError, match="its action_space is Discrete\\(3\\), this env's"):
        envs.evaluate(nora, "M_S", n_slots=10)
    assert envs.evaluate(nora, UAVConfig.scenario("M_S").replace(allow_return=False), n_slots=10)

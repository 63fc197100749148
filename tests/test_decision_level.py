"""D3QL on decision-level envs: the semi-MDP setting is detected and checked, and the saved
model acts per slot on the plain env (the artifact knows how it acts)."""

from __future__ import annotations

import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import envs
from envs import UAVDataCollectionEnv, evaluate
from envs.wrappers import DecisionWrapper, HoldPolicy
from sb3_d3ql import D3QL
from sb3_d3ql.common.buffers import SemiMDPReplayBuffer


def decision_env(gamma=0.99, **kwargs):
    return DecisionWrapper(UAVDataCollectionEnv(**kwargs), segment=15, gamma=gamma)


def test_a_gamma_other_than_the_envs_is_refused_naming_both():
    with pytest.raises(ValueError, match=r"gamma=0\.9 of the learner .* decision gamma=1\.0"):
        D3QL("MlpPolicy", decision_env(gamma=1.0), gamma=0.9)


def test_a_wrapper_without_gamma_takes_the_learners():
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="takes the learner's gamma"):
        env.step(1)
    model = D3QL("MlpPolicy", env, gamma=0.97)
    assert env.gamma == 0.97 and model.decision_format["gamma"] == 0.97
    assert model.replay_buffer.gamma == 0.97


def test_semi_mdp_false_on_a_decision_level_env_is_refused():
    with pytest.raises(ValueError, match="semi_mdp=False with a decision-level env"):
        D3QL("MlpPolicy", decision_env(), semi_mdp=False)


def test_a_per_slot_env_keeps_the_plain_buffer():
    model = D3QL("MlpPolicy", UAVDataCollectionEnv())
    assert not model.semi_mdp and model.decision_format is None
    assert type(model.replay_buffer).__name__ == "ReplayBuffer"


def _buffer(n_envs=1):
    env = UAVDataCollectionEnv()
    return SemiMDPReplayBuffer(
        8, env.observation_space, env.action_space, device="cpu", n_envs=n_envs, gamma=0.9
    )


@pytest.mark.parametrize("n_steps", [1, 3])
def test_a_time_limit_cut_bootstraps_and_a_termination_does_not(n_steps):
    buffer = _buffer()
    buffer.n_steps = n_steps
    obs = np.zeros((1, 3), np.float32)
    # Row 0: cut by a time limit (done + TimeLimit.truncated); row 1: a true termination.
    buffer.add(
        obs,
        obs + 0.1,
        np.array([[1]]),
        np.array([1.0]),
        np.array([True]),
        [{"slots": 4, "TimeLimit.truncated": True}],
    )
    buffer.add(
        obs,
        obs + 0.2,
        np.array([[1]]),
        np.array([2.0]),
        np.array([True]),
        [{"slots": 2, "TimeLimit.truncated": False}],
    )
    cut = buffer._get_samples(np.array([0]))
    ended = buffer._get_samples(np.array([1]))
    assert float(cut.dones) == 0.0 and float(cut.discounts) == pytest.approx(0.9**4)
    np.testing.assert_allclose(cut.next_observations.numpy(), obs + 0.1)
    assert float(cut.rewards) == 1.0  # the chain stops at the cut
    assert float(ended.dones) == 1.0


def test_the_shipped_time_limit_never_bootstraps_from_the_replenishing_observation():
    # Random decisions under a 300-slot limit: many cuts fall in a replacement.
    env = DecisionWrapper(
        Monitor(gym.make("UAVDataCollection-v0", max_episode_steps=300, random_start=True)),
        segment=15,
        gamma=0.99,
        reward_offset=0.4,
    )
    model = D3QL("MlpPolicy", env, learning_starts=5_000, buffer_size=5_000, seed=0)
    model.learn(3_000)
    buffer = model.replay_buffer
    n = buffer.size()
    cuts = buffer.timeouts[:n, 0].astype(bool)
    returns = buffer.actions[:n, 0, 0] == envs.RETURN
    assert cuts.sum() >= 5 and (cuts & returns).sum() >= 1
    assert not (buffer.next_observations[:n, 0] == -1).all(axis=1).any()
    assert not (buffer.observations[:n, 0] == -1).all(axis=1).any()


def _trained(tmp_path):
    env = DecisionWrapper(
        gym.make("UAVDataCollection-v0", max_episode_steps=300, random_start=True),
        segment=15,
        gamma=0.99,
        reward_offset=0.4,
    )
    model = D3QL(
        "MlpPolicy",
        env,
        learning_starts=200,
        buffer_size=5_000,
        batch_size=32,
        seed=1,
        exploration_fraction=0.5,
        target_update_interval=100,
    )
    model.learn(1_500)
    folder = tmp_path / "trained"
    folder.mkdir()
    model.save(folder / "model.zip")
    return model, folder / "model.zip"


@pytest.mark.slow
def test_a_copied_zip_alone_replays_its_decisions_per_slot(tmp_path):
    model, path = _trained(tmp_path)
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    shutil.copy(path, empty / "copy.zip")
    loaded = D3QL.load(empty / "copy.zip", device="cpu")
    assert loaded.decision_format == model.decision_format
    assert loaded.decision_format["replay_kwargs"]["segment"] == 15
    # Per slot on the plain env, through predict's state, vs the explicit decision replay.
    by_hand = HoldPolicy(_Greedy(loaded), segment=15, config=envs.UAVConfig())
    env_a, env_b = UAVDataCollectionEnv(), UAVDataCollectionEnv()
    obs_a, _ = env_a.reset(seed=5)
    obs_b, _ = env_b.reset(seed=5)
    state_a = state_b = None
    start = np.ones(1, dtype=bool)
    actions = []
    for _ in range(2_000):
        a, state_a = loaded.predict(obs_a[None], state_a, start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        b, state_b = by_hand.predict(obs_b[None], state=state_b)
        assert int(a[0]) == int(b[0])
        actions.append(int(a[0]))
        obs_a, ra, *_ = env_a.step(int(a[0]))
        obs_b, rb, *_ = env_b.step(int(b[0]))
        assert ra == rb
    # The replay holds decisions: per slot, the action changes far less often than it would
    # if the network were asked every slot.
    changes = np.count_nonzero(np.diff(actions))
    assert changes < 2_000 / 3
    # envs.evaluate and SB3's evaluate_policy score it per slot, the same way.
    assert evaluate(loaded, "M_S", n_slots=3_000, seed=7) == evaluate(
        by_hand, "M_S", n_slots=3_000, seed=7
    )
    vec_env = DummyVecEnv(
        [lambda: Monitor(gym.make("UAVDataCollection-v0", max_episode_steps=3_000))]
    )
    vec_env.seed(7)
    mean, _ = evaluate_policy(loaded, vec_env, n_eval_episodes=1, deterministic=True)
    assert mean == pytest.approx(_episode_return(by_hand, seed=7, slots=3_000))


class _Greedy:
    def __init__(self, model):
        self.model = model

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        from stable_baselines3 import DQN

        return DQN.predict(self.model, obs, None, None, True)


def _episode_return(policy, seed, slots):
    env = UAVDataCollectionEnv()
    obs, _ = env.reset(seed=seed)
    total, state = 0.0, None
    for _ in range(slots):
        a, state = policy.predict(obs[None], state)
        obs, r, *_ = env.step(int(a[0]))
        total += r
    return total


def test_the_registered_decision_level_id_is_the_shipped_setting():
    env = gym.make(envs.DECISION_ENV_ID, config="M_T1", t_b=20)
    decision_format = env.get_wrapper_attr("decision_format")
    assert decision_format["gamma"] is None  # the learner's
    import yaml

    from sb3_d3ql.zoo import config_dir

    entry = yaml.safe_load((config_dir() / "d3ql.yml").read_text())["UAVDataCollection-v0"]
    wrapper = entry["env_wrapper"][0]["envs.wrappers.DecisionWrapper"]
    # The zoo entry's offset (none given: the wrapper's default, 0).
    assert decision_format["reward_offset"] == wrapper.get("reward_offset", 0.0)
    assert decision_format["replay_kwargs"]["segment"] == 15
    assert env.unwrapped.config == envs.UAVConfig.trajectory(t_b=20)
    assert env.unwrapped.random_start
    model = D3QL("MlpPolicy", env)
    assert model.semi_mdp and isinstance(model.replay_buffer, SemiMDPReplayBuffer)
    assert env.get_wrapper_attr("decision_format")["gamma"] == model.gamma == 0.99
    # The time limit counts slots: an episode ends after 300 slots, not 300 decisions.
    env.reset(seed=0)
    slots, truncated = 0, False
    while not truncated:
        _, _, _, truncated, info = env.step(1)
        slots += info["slots"]
    assert 300 <= slots < 300 + 15


# ----------------------------------------------------------------------------- predict's levels
def _varied_model(env, seed=2):
    """A D3QL on ``env`` whose linear Q-network takes different decisions at different states."""
    model = D3QL("MlpPolicy", env, seed=seed, policy_kwargs={"net_arch": []})
    generator = th.Generator().manual_seed(seed)
    head = model.q_net.streams_head
    with th.no_grad():
        head.weight.copy_(3 * th.randn(head.weight.shape, generator=generator))
    return model


def _network(model, obs):
    """The network's greedy decisions for ``obs`` ``(n, 3)``."""
    return model.q_net(th.as_tensor(obs, dtype=th.float32)).argmax(1).numpy()


def _predict_warnings(record):
    return [str(w.message) for w in record if str(w.message).startswith("D3QL.predict")]


def test_on_its_own_decision_env_predict_takes_one_decision_per_call(recwarn):
    env = DecisionWrapper(
        Monitor(gym.make("UAVDataCollection-v0", max_episode_steps=300, random_start=True)),
        segment=15,
        gamma=0.99,
    )
    model = _varied_model(env)
    pairs = []

    def record(local_vars, _globals):
        i = local_vars["i"]
        obs = local_vars["observations"][i : i + 1]
        pairs.append((int(local_vars["actions"][i]), int(_network(model, obs)[0])))

    evaluate_policy(model, model.get_env(), n_eval_episodes=2, deterministic=True, callback=record)
    taken, decided = np.array(pairs).T
    assert len(np.unique(decided)) >= 2  # the network's decisions vary along the episodes
    np.testing.assert_array_equal(taken, decided)
    # SB3's loop on model.get_env(): one decision per call, no state needed.
    vec_env = model.get_env()
    obs = vec_env.reset()
    for _ in range(20):
        action, state = model.predict(obs, deterministic=True)
        assert state is None
        np.testing.assert_array_equal(action, _network(model, obs))
        obs, *_ = vec_env.step(action)
    assert not _predict_warnings(recwarn)
    # Observations of another env are per slot, even while the model holds its decision env.
    by_hand = HoldPolicy(_Greedy(model), segment=15, config=envs.UAVConfig())
    plain = UAVDataCollectionEnv()
    obs, _ = plain.reset(seed=3)
    state = by_hand_state = None
    start = np.ones(1, dtype=bool)
    for _ in range(300):
        a, state = model.predict(obs[None], state=state, episode_start=start, deterministic=True)
        b, by_hand_state = by_hand.predict(obs[None], state=by_hand_state)
        assert int(a[0]) == int(b[0])
        obs, *_ = plain.step(int(a[0]))
        start = np.zeros(1, dtype=bool)
    assert not _predict_warnings(recwarn)


def test_predict_decision_acts_per_decision_on_a_decision_env_stepped_by_hand(recwarn):
    env = DecisionWrapper(UAVDataCollectionEnv(random_start=True), segment=15, gamma=0.99)
    model = _varied_model(env)
    obs, _ = env.reset(seed=0)
    decisions = []
    for _ in range(40):
        action, state = model.predict_decision(obs, deterministic=True)
        assert state is None and int(action) == int(_network(model, obs[None])[0])
        decisions.append(int(action))
        obs, *_ = env.step(int(action))
    assert len(set(decisions)) >= 2
    batch = np.stack([env.observation_space.sample() for _ in range(5)])
    np.testing.assert_array_equal(model.predict_decision(batch, True)[0], _network(model, batch))
    assert not _predict_warnings(recwarn)


def test_predict_without_state_warns_once_what_to_do():
    model = _varied_model(decision_env())
    obs = np.array([[0.5, 0.0, 1.0]], dtype=np.float32)
    with pytest.warns(UserWarning, match=r"without state .* new decision at every call") as record:
        model.predict(obs, deterministic=True)
    assert "state=state, episode_start=episode_start" in str(record[0].message)
    assert "model.predict_decision(obs)" in str(record[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.predict(obs, deterministic=True)  # once per model
        # The start of an episode needs no state (evaluate_policy's first call).
        _varied_model(decision_env()).predict(obs, episode_start=np.ones(1, dtype=bool))


def test_predict_with_state_but_without_episode_start_warns_once():
    model = _varied_model(decision_env())
    obs = np.array([[0.5, 0.0, 1.0]], dtype=np.float32)
    _, state = model.predict(obs, episode_start=np.ones(1, dtype=bool), deterministic=True)
    with pytest.warns(UserWarning, match="no episode_start: a decision in progress carries over"):
        model.predict(obs, state=state, deterministic=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.predict(obs, state=state, deterministic=True)
        model.predict(obs, state=state, episode_start=np.zeros(1, dtype=bool))


# ----------------------------------------------------------------------------- set_env
def test_set_env_refuses_a_decision_gamma_other_than_the_learners():
    model = D3QL("MlpPolicy", decision_env(gamma=0.995), gamma=0.995, learning_starts=10)
    with pytest.raises(ValueError, match=r"gamma=0\.995 of the learner .* decision gamma=0\.9\b"):
        model.set_env(decision_env(gamma=0.9))
    assert model.get_env().get_attr("gamma") == [0.995]  # the env is kept


def test_set_env_gives_a_wrapper_without_gamma_the_learners():
    model = D3QL("MlpPolicy", decision_env(gamma=0.995), gamma=0.995, learning_starts=10)
    env = DecisionWrapper(UAVDataCollectionEnv(), segment=15)
    model.set_env(env)
    assert env.gamma == 0.995 and model.decision_format["gamma"] == 0.995
    model.learn(30)
    slots = model.replay_buffer.slots[: model.replay_buffer.size(), 0]
    assert slots.min() >= 3  # decisions of the new env


def test_set_env_refuses_another_decision_format_while_the_buffer_holds_decisions():
    def segments(segment):
        return DecisionWrapper(UAVDataCollectionEnv(), segment=segment, gamma=0.99)

    model = D3QL("MlpPolicy", segments(15), learning_starts=10)
    model.learn(20)
    held = model.replay_buffer.size()
    with pytest.raises(ValueError, match=r"set_env: .*'segment': 5.* holds \d+ transitions"):
        model.set_env(segments(5))
    assert model.decision_format["replay_kwargs"]["segment"] == 15
    assert model.replay_buffer.size() == held
    assert model.get_env().get_attr("decision_format")[0]["replay_kwargs"]["segment"] == 15
    model.set_env(segments(15))  # the same format: taken
    model.replay_buffer.reset()
    model.set_env(segments(5))  # an empty buffer: the new format, buffer's too
    assert model.decision_format["replay_kwargs"]["segment"] == 5
    assert model.replay_buffer.decision_format["replay_kwargs"]["segment"] == 5


def test_set_env_refuses_a_decision_env_for_a_per_slot_learner():
    model = D3QL("MlpPolicy", UAVDataCollectionEnv())
    with pytest.raises(ValueError, match="semi_mdp=False with a decision-level env") as error:
        model.set_env(decision_env())
    assert "a model built on a per-slot env (semi_mdp=None became False)" in str(error.value)


def test_the_models_decision_env_stays_the_object_passed_and_saves(tmp_path):
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(DummyVecEnv([decision_env]))
    model = _varied_model(venv)
    assert model.get_env() is venv  # same object and type: SB3's type checks, attributes
    venv.training = False
    obs = venv.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], _network(model, obs))
    venv.save(tmp_path / "normalize.pkl")  # VecNormalize pickles itself
    loaded = VecNormalize.load(tmp_path / "normalize.pkl", DummyVecEnv([decision_env]))
    assert loaded.reset().shape == (1, 3) and not loaded.training


def test_hold_policy_asks_a_decision_level_model_for_decisions_without_a_warning():
    import warnings

    from envs import UAVConfig, UAVDataCollectionEnv
    from envs.wrappers import HoldPolicy, make_decision_env
    from sb3_d3ql import D3QL

    model = D3QL("MlpPolicy", make_decision_env(), gamma=0.995, learning_starts=10, seed=0)
    env = UAVDataCollectionEnv(UAVConfig.source())
    obs, _ = env.reset(seed=0)
    hold = HoldPolicy(model, segment=15, config=UAVConfig.source())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        action, _ = hold.predict(obs[None], deterministic=True)
    assert int(np.asarray(action).reshape(-1)[0]) == int(
        model.predict_decision(obs[None], True)[0][0]
    )


def test_a_decision_at_a_speed_of_one_lap_per_slot_lasts_one_slot():
    """At a speed of L m/slot the position comes back each slot: the segment counts the
    metres flown, not the change of position (which is 0)."""
    from envs import UAVConfig

    config = UAVConfig(speeds=(1, 240), costs=(1, 1), E=50)
    env = DecisionWrapper(UAVDataCollectionEnv(config), segment=15, gamma=0.99)
    env.reset(seed=0)
    assert env.step(2)[4]["slots"] == 1  # one slot of 240 m >= 15 m
    assert env.step(1)[4]["slots"] == 15  # 15 slots of 1 m

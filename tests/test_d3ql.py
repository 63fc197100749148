"""D3QL: the double-Q target, the loss, SB3's DQN machinery, save/load, learning."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

import envs
from sb3_d3ql import D3QL

N_ACTIONS = 4
GAMMA = 0.9


# ----------------------------------------------------------------------------- by hand
def linear_model(**kwargs) -> D3QL:
    """A D3QL on the UAV env whose dueling streams are single linear layers of the observation."""
    model = D3QL(
        "MlpPolicy",
        "UAVDataCollection-v0",
        gamma=GAMMA,
        learning_rate=0.0,
        policy_kwargs=dict(net_arch=[], **kwargs.pop("policy_kwargs", {})),
        seed=0,
        **kwargs,
    )
    model.set_logger(configure(None, []))
    return model


def set_weights(q_net, seed: int) -> dict[str, np.ndarray]:
    """Give ``q_net`` (linear streams) random weights; return them as numpy arrays."""
    rng = np.random.default_rng(seed)
    weights = {
        "wv": rng.normal(size=(1, 3)),
        "bv": rng.normal(size=1),
        "wa": rng.normal(size=(N_ACTIONS, 3)),
        "ba": rng.normal(size=N_ACTIONS),
    }
    # both streams linear: one layer, output 0 = V, outputs 1.. = D
    with th.no_grad():
        q_net.streams_head.weight.copy_(th.as_tensor(np.vstack((weights["wv"], weights["wa"]))))
        q_net.streams_head.bias.copy_(th.as_tensor(np.concatenate((weights["bv"], weights["ba"]))))
    return weights


def q_by_hand(w: dict[str, np.ndarray], obs: np.ndarray, aggregation: str) -> np.ndarray:
    value = obs @ w["wv"].T + w["bv"]
    advantage = obs @ w["wa"].T + w["ba"]
    baseline = (
        advantage.mean(1, keepdims=True) if aggregation == "mean" else advantage.max(1)[:, None]
    )
    return value + advantage - baseline


def huber(x: np.ndarray) -> float:
    return float(np.mean(np.where(np.abs(x) < 1, 0.5 * x**2, np.abs(x) - 0.5)))


BATCH = 32


def fixed_batch(with_discounts: bool) -> tuple[ReplayBufferSamples, dict[str, np.ndarray]]:
    rng = np.random.default_rng(1)
    data = {
        "obs": rng.uniform(-1, 1, (BATCH, 3)),
        "next_obs": rng.uniform(-1, 1, (BATCH, 3)),
        "actions": rng.integers(0, N_ACTIONS, (BATCH, 1)),
        "rewards": rng.normal(size=(BATCH, 1)),
        "dones": (rng.random((BATCH, 1)) < 0.25).astype(np.float64),
        # n-step returns: gamma^k with k in 1..3 (SB3 2.9's ``discounts`` field)
        "discounts": GAMMA ** rng.integers(1, 4, (BATCH, 1)) if with_discounts else None,
    }
    f32 = lambda a: None if a is None else th.as_tensor(a, dtype=th.float32)  # noqa: E731
    samples = ReplayBufferSamples(
        observations=f32(data["obs"]),
        actions=th.as_tensor(data["actions"], dtype=th.long),
        next_observations=f32(data["next_obs"]),
        dones=f32(data["dones"]),
        rewards=f32(data["rewards"]),
        discounts=f32(data["discounts"]),
    )
    return samples, data


def targets_by_hand(online, target, data, aggregation, double_q, al_alpha=0.0) -> np.ndarray:
    q_online_next = q_by_hand(online, data["next_obs"], aggregation)
    q_target_next = q_by_hand(target, data["next_obs"], aggregation)
    if double_q:
        next_q = np.take_along_axis(q_target_next, q_online_next.argmax(1)[:, None], 1)
    else:
        next_q = q_target_next.max(1, keepdims=True)
    discounts = GAMMA if data["discounts"] is None else data["discounts"]
    g = data["rewards"] + (1 - data["dones"]) * discounts * next_q
    if al_alpha:
        q_target_now = q_by_hand(target, data["obs"], aggregation)
        gap = q_target_now.max(1, keepdims=True) - np.take_along_axis(
            q_target_now, data["actions"], 1
        )
        g = g - al_alpha * gap
    return g


def loss_by_hand(online, data, aggregation, g) -> float:
    q = np.take_along_axis(q_by_hand(online, data["obs"], aggregation), data["actions"], 1)
    return huber(q - g)


@pytest.mark.parametrize("aggregation", ["mean", "max"])
@pytest.mark.parametrize("with_discounts", [False, True])
def test_double_q_target_and_loss_by_hand(aggregation, with_discounts, monkeypatch):
    samples, data = fixed_batch(with_discounts)
    results = {}
    for double_q in (True, False):
        model = linear_model(double_q=double_q, policy_kwargs=dict(dueling_aggregation=aggregation))
        online = set_weights(model.q_net, seed=10)
        target = set_weights(model.q_net_target, seed=20)
        # precondition: online and target networks disagree on the greedy next action
        disagree = q_by_hand(online, data["next_obs"], aggregation).argmax(1) != q_by_hand(
            target, data["next_obs"], aggregation
        ).argmax(1)
        assert disagree.sum() >= 5

        expected = targets_by_hand(online, target, data, aggregation, double_q)
        got = model.compute_target_q_values(samples).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)

        # train() on this batch logs the Huber loss against that target
        monkeypatch.setattr(model.replay_buffer, "sample", lambda *_a, **_k: samples)
        model.train(gradient_steps=1, batch_size=BATCH)
        loss = model.logger.name_to_value["train/loss"]
        np.testing.assert_allclose(loss, loss_by_hand(online, data, aggregation, expected), 1e-5)
        results[double_q] = expected
    # the two targets differ where the networks disagree, and the max target is the larger
    differ = np.abs(results[True] - results[False]).ravel() > 1e-6
    assert differ.sum() >= 3
    assert np.all(results[False] >= results[True] - 1e-6)


def test_advantage_learning_target_by_hand():
    samples, data = fixed_batch(with_discounts=True)
    model = linear_model(al_alpha=0.4)
    online = set_weights(model.q_net, seed=10)
    target = set_weights(model.q_net_target, seed=20)
    expected = targets_by_hand(online, target, data, "mean", double_q=True, al_alpha=0.4)
    plain = targets_by_hand(online, target, data, "mean", double_q=True)
    assert np.abs(expected - plain).max() > 0.1
    np.testing.assert_allclose(model.compute_target_q_values(samples).numpy(), expected, 1e-5, 1e-5)


def test_gradient_step_reduces_the_loss_on_a_fixed_batch(monkeypatch):
    samples, _ = fixed_batch(with_discounts=False)
    model = D3QL("MlpPolicy", "UAVDataCollection-v0", learning_rate=1e-2, seed=0)
    model.set_logger(configure(None, []))
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *_a, **_k: samples)
    model.train(gradient_steps=1, batch_size=BATCH)
    first = model.logger.name_to_value["train/loss"]
    model.train(gradient_steps=50, batch_size=BATCH)
    model.train(gradient_steps=1, batch_size=BATCH)
    assert model.logger.name_to_value["train/loss"] < 0.5 * first
    # the target network has not moved (no _on_step was called)
    for p, p_target in zip(model.q_net.parameters(), model.q_net_target.parameters(), strict=True):
        assert not th.equal(p, p_target) or p.numel() == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(al_alpha=1.0), r"al_alpha must be a number in \[0, 1\)"),
        (dict(al_alpha=-0.1), "al_alpha"),
        (dict(al_alpha="0.5"), "al_alpha"),
        (dict(double_q="yes"), "double_q must be True or False"),
    ],
)
def test_bad_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        D3QL("MlpPolicy", "CartPole-v1", **kwargs)


# ----------------------------------------------------------------------------- SB3 machinery
def test_polyak_update_and_target_interval_are_dqn_s():
    model = D3QL("MlpPolicy", "CartPole-v1", tau=0.25, target_update_interval=3, seed=0)
    model.set_logger(configure(None, []))
    online = [p.detach().clone() for p in model.q_net.parameters()]
    with th.no_grad():
        for p in model.q_net.parameters():
            p.add_(1.0)
    before = [p.detach().clone() for p in model.q_net_target.parameters()]
    model._on_step()
    model._on_step()
    for p, b in zip(model.q_net_target.parameters(), before, strict=True):
        assert th.equal(p, b)  # not yet: every 3rd step
    model._on_step()
    for p, b, o in zip(model.q_net_target.parameters(), before, online, strict=True):
        th.testing.assert_close(p, 0.75 * b + 0.25 * (o + 1.0))


def test_n_step_returns_reach_the_target():
    model = D3QL("MlpPolicy", "CartPole-v1", n_steps=3, gamma=0.9, learning_starts=0, seed=0)
    model.learn(300)
    batch = model.replay_buffer.sample(64)
    assert batch.discounts is not None
    discounts = batch.discounts.numpy().ravel()
    powers = np.array([0.9, 0.81, 0.729])
    assert np.isclose(discounts[:, None], powers[None]).any(1).all()
    assert np.isclose(discounts, 0.729).any()
    # the target uses those discounts (not gamma)
    got = model.compute_target_q_values(batch)
    with th.no_grad():
        a = model.q_net(batch.next_observations).argmax(1, keepdim=True)
        q = model.q_net_target(batch.next_observations).gather(1, a)
    th.testing.assert_close(got, batch.rewards + (1 - batch.dones) * batch.discounts * q)


class DictObs(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {
                "xy": gym.spaces.Box(-1, 1, (2,), np.float32),
                "e": gym.spaces.Box(-1, 1, (1,), np.float32),
            }
        )

    def observation(self, obs):
        return {"xy": obs[:2], "e": obs[2:]}


@pytest.mark.parametrize(
    "setup",
    ["n_envs", "dict_obs", "optimize_memory_usage", "episodes", "schedule"],
)
def test_dqn_options_keep_working(setup, tmp_path):
    kwargs: dict = dict(learning_starts=50, batch_size=16, seed=0, target_update_interval=100)
    policy = "MlpPolicy"
    env = make_vec_env("UAVDataCollection-v0", n_envs=1, seed=0)
    if setup == "n_envs":
        env = make_vec_env("UAVDataCollection-v0", n_envs=3, seed=0)
    elif setup == "dict_obs":
        env = make_vec_env("UAVDataCollection-v0", n_envs=1, seed=0, wrapper_class=DictObs)
        policy = "MultiInputPolicy"
    elif setup == "optimize_memory_usage":
        kwargs.update(optimize_memory_usage=True, buffer_size=500, replay_buffer_kwargs={})
        kwargs["replay_buffer_kwargs"] = dict(handle_timeout_termination=False)
    elif setup == "episodes":
        env = make_vec_env(
            "UAVDataCollection-v0", n_envs=1, seed=0, env_kwargs=dict(max_episode_steps=100)
        )
        kwargs.update(train_freq=(1, "episode"), gradient_steps=-1)
    elif setup == "schedule":
        kwargs.update(learning_rate=lambda progress: 1e-3 * progress)
    model = D3QL(policy, env, **kwargs)
    start = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(600)
    assert model.num_timesteps >= 600
    assert model._n_updates > 0
    assert np.isfinite(model.logger.name_to_value.get("train/loss", 0.0))
    assert any(not th.equal(p, s) for p, s in zip(model.q_net.parameters(), start, strict=True))
    if setup == "schedule":
        lr = model.policy.optimizer.param_groups[0]["lr"]
        # decayed with the progress remaining (0 at the last update)
        assert lr <= 1e-5
        assert model.logger.name_to_value["train/learning_rate"] == pytest.approx(lr)
    if setup == "episodes":
        # gradient_steps=-1: one gradient step per step of each 100-slot episode
        assert model._n_updates == model.num_timesteps == 600
    if setup == "n_envs":
        assert model.replay_buffer.n_envs == 3


# ----------------------------------------------------------------------------- save / load
def test_save_load_round_trip(tmp_path):
    model = D3QL(
        "MlpPolicy",
        "UAVDataCollection-v0",
        double_q=False,
        al_alpha=0.3,
        learning_starts=0,
        policy_kwargs=dict(
            net_arch=dict(shared=[16], value=[8], advantage=[8]), dueling_aggregation="max"
        ),
        seed=0,
    )
    model.learn(300)
    path = tmp_path / "d3ql.zip"
    model.save(path)
    loaded = D3QL.load(path, env=gym.make("UAVDataCollection-v0"))
    assert loaded.double_q is False and loaded.al_alpha == pytest.approx(0.3)
    assert loaded.q_net.dueling_aggregation == "max"
    assert loaded.q_net_target.dueling_aggregation == "max"
    assert loaded.policy_kwargs["net_arch"] == dict(shared=[16], value=[8], advantage=[8])
    obs = np.random.default_rng(0).uniform(-1, 1, (50, 3)).astype(np.float32)
    obs[:5] = -1.0  # replenishing observations
    actions, _ = model.predict(obs, deterministic=True)
    loaded_actions, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    with th.no_grad():
        for net in ("q_net", "q_net_target"):
            q = getattr(model, net)(th.as_tensor(obs))
            th.testing.assert_close(getattr(loaded, net)(th.as_tensor(obs)), q, rtol=0, atol=0)
    # the loaded model trains on, with its options
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 500


def test_load_with_incompatible_env_raises_sb3_error(tmp_path):
    model = D3QL("MlpPolicy", "UAVDataCollection-v0", seed=0)
    path = tmp_path / "d3ql.zip"
    model.save(path)
    no_return = gym.make("UAVDataCollection-v0", allow_return=False)  # Discrete(3), not 4
    with pytest.raises(ValueError, match="Action spaces do not match"):
        D3QL.load(path, env=no_return)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        D3QL.load(path, env=gym.make("CartPole-v1"))


@pytest.mark.parametrize("algorithm", ["DQN", "QRDQN"])
def test_load_refuses_another_algorithms_file_naming_it(algorithm, tmp_path):
    from sb3_contrib import QRDQN

    cls = {"DQN": DQN, "QRDQN": QRDQN}[algorithm]
    package = {"DQN": "stable_baselines3", "QRDQN": "sb3_contrib"}[algorithm]
    cls("MlpPolicy", "CartPole-v1").save(tmp_path / "other")
    with pytest.raises(ValueError, match=rf"holds a {package}\.{algorithm} model") as error:
        D3QL.load(tmp_path / "other")
    message = str(error.value)
    assert "\n" not in message and message.endswith(f"load it with {package}.{algorithm}.load")
    with open(tmp_path / "other.zip", "rb") as file, pytest.raises(ValueError, match=algorithm):
        D3QL.load(file)


def test_load_reads_d3ql_files_of_older_versions_and_file_objects(tmp_path):
    import json
    import zipfile

    D3QL("MlpPolicy", "CartPole-v1", double_q=False, seed=0).save(tmp_path / "new.zip")
    # A file of the first version: none of the attributes added since.
    later = {
        "semi_mdp",
        "exploration_weights",
        "prioritized_replay",
        "reward_centering",
        "centering_step_size",
        "average_reward",
        "decision_format",
    }
    with (
        zipfile.ZipFile(tmp_path / "new.zip") as new,
        zipfile.ZipFile(tmp_path / "old.zip", "w") as old,
    ):
        for name in new.namelist():
            content = new.read(name)
            if name == "data":
                data = json.loads(content)
                assert later <= set(data)
                content = json.dumps({k: v for k, v in data.items() if k not in later})
            old.writestr(name, content)
    loaded = D3QL.load(tmp_path / "old")
    assert loaded.double_q is False and loaded.decision_format is None
    assert not loaded.prioritized_replay and not loaded.reward_centering
    with open(tmp_path / "new.zip", "rb") as file:
        assert D3QL.load(file).double_q is False


def test_set_parameters_copies_the_networks():
    source = D3QL("MlpPolicy", "UAVDataCollection-v0", seed=1)
    dest = D3QL("MlpPolicy", "UAVDataCollection-v0", seed=2)
    obs = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (20, 3)), dtype=th.float32)
    with th.no_grad():
        assert not th.allclose(source.q_net(obs), dest.q_net(obs))
        dest.set_parameters(source.get_parameters())
        th.testing.assert_close(dest.q_net(obs), source.q_net(obs))
        th.testing.assert_close(dest.q_net_target(obs), source.q_net_target(obs))


def test_tensorboard_scalars_and_progress_bar(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = D3QL(
        "MlpPolicy", "CartPole-v1", learning_starts=50, tensorboard_log=str(tmp_path), seed=0
    )
    model.learn(1500, log_interval=1, progress_bar=True)
    runs = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert [p.name for p in runs] == ["D3QL_1"]
    events = EventAccumulator(str(runs[0]))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/loss", "train/learning_rate", "rollout/exploration_rate"} <= tags
    assert {"rollout/ep_rew_mean", "time/fps"} <= tags


# ----------------------------------------------------------------------------- learning
@pytest.mark.slow
def test_learns_cartpole_better_than_random():
    env = gym.make("CartPole-v1")
    model = D3QL(
        "MlpPolicy",
        env,
        learning_rate=2.3e-3,
        batch_size=64,
        buffer_size=100_000,
        learning_starts=1000,
        gamma=0.99,
        target_update_interval=10,
        train_freq=256,
        gradient_steps=128,
        exploration_fraction=0.16,
        exploration_final_eps=0.04,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
    )
    # Seeded evaluation episodes and random policy: the test gives the same verdict every run.
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=0)
    random_return, _ = evaluate_policy(
        DQN("MlpPolicy", env, exploration_initial_eps=1.0, exploration_final_eps=1.0, seed=0),
        eval_env,
        n_eval_episodes=20,
        deterministic=False,
    )
    model.learn(12_000)
    eval_env.seed(1)
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=10)
    assert mean_return > 3 * random_return, (mean_return, random_return)


class RandomPolicy:
    def __init__(self, n_actions: int, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.n = n_actions

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.rng.integers(0, self.n, len(obs)), None


@pytest.mark.slow
def test_learns_uav_better_than_random():
    model = D3QL(
        "MlpPolicy",
        make_vec_env("UAVDataCollection-v0", n_envs=1, seed=0),
        learning_rate=1e-3,
        gamma=0.99,
        learning_starts=1000,
        batch_size=64,
        train_freq=4,
        target_update_interval=1000,
        exploration_fraction=0.5,
        seed=0,
    )
    model.learn(15_000)
    learned = envs.evaluate(model, "M_S", n_slots=5_000, seed=1)
    random = envs.evaluate(RandomPolicy(model.action_space.n), "M_S", n_slots=5_000, seed=1)
    middle = envs.evaluate(envs.fixed_speed_policies(envs.UAVConfig())["middle"], "M_S", 5_000, 1)
    assert learned.average_reward > random.average_reward + 0.25, (learned, random)
    assert learned.average_reward > middle.average_reward, (learned, middle)

"""The dueling network (paper eq. 12-14) and its policies."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from torch import nn

from sb3_d3ql import D3QL, DuelingDQNPolicy, DuelingQNetwork
from sb3_d3ql.d3ql import CnnPolicy, MultiInputPolicy
from sb3_d3ql.d3ql.policies import dueling_aggregate, parse_dueling_net_arch

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
ACTIONS = gym.spaces.Discrete(4)


def make_policy(**kwargs) -> DuelingDQNPolicy:
    th.manual_seed(0)
    return DuelingDQNPolicy(OBS, ACTIONS, lambda _: 1e-3, **kwargs)


def observations(n: int = 64, seed: int = 0) -> th.Tensor:
    return th.as_tensor(np.random.default_rng(seed).uniform(-1, 1, (n, 3)), dtype=th.float32)


def linears(module: nn.Module) -> list[tuple[int, int]]:
    return [(m.in_features, m.out_features) for m in module.modules() if isinstance(m, nn.Linear)]


@pytest.mark.parametrize("net_arch", [None, [32], dict(shared=[16], value=[8, 8], advantage=[12])])
def test_mean_aggregation_identities(net_arch):
    q_net = make_policy(net_arch=net_arch, dueling_aggregation="mean").q_net
    obs = observations()
    with th.no_grad():
        value, advantage = q_net.forward_streams(obs)
        q = q_net(obs)
    assert value.shape == (64, 1) and advantage.shape == (64, 4) and q.shape == (64, 4)
    # the streams are not degenerate: the identities below are not trivially 0 = 0
    assert advantage.std(dim=1).min() > 1e-4
    th.testing.assert_close(
        q - q.mean(1, keepdim=True), advantage - advantage.mean(1, keepdim=True)
    )
    th.testing.assert_close(q.mean(1, keepdim=True), value)


@pytest.mark.parametrize("net_arch", [None, dict(shared=[16], value=[8], advantage=[8, 8])])
def test_max_aggregation_identities(net_arch):
    q_net = make_policy(net_arch=net_arch, dueling_aggregation="max").q_net
    obs = observations()
    with th.no_grad():
        value, advantage = q_net.forward_streams(obs)
        q = q_net(obs)
    th.testing.assert_close(q.max(1, keepdim=True).values, value)
    th.testing.assert_close(q - value, advantage - advantage.max(1, keepdim=True).values)
    # the greedy action is the argmax of the advantage stream
    assert th.equal(q.argmax(1), advantage.argmax(1))


def test_aggregations_differ_on_same_streams():
    value = th.tensor([[1.0]])
    advantage = th.tensor([[0.0, 1.0, 5.0]])
    th.testing.assert_close(
        dueling_aggregate(value, advantage, "mean"), th.tensor([[-1.0, 0.0, 4.0]])
    )
    th.testing.assert_close(
        dueling_aggregate(value, advantage, "max"), th.tensor([[-4.0, -3.0, 1.0]])
    )


def test_list_net_arch_means_shared_layers_with_linear_streams():
    q_net = make_policy(net_arch=[32, 16]).q_net
    assert linears(q_net.shared_net) == [(3, 32), (32, 16)]
    # both streams are linear: one layer holds them, output 0 = V, outputs 1..4 = D
    assert q_net.value_net is None and q_net.advantage_net is None
    assert linears(q_net.streams_head) == [(16, 1 + 4)]
    obs = observations(8)
    with th.no_grad():
        value, advantage = q_net.forward_streams(obs)
        out = q_net.streams_head(q_net.shared_net(obs))
    th.testing.assert_close(value, out[:, :1])
    th.testing.assert_close(advantage, out[:, 1:])
    # no extra entry in the state dict (the aggregation matrix is not saved)
    assert set(q_net.state_dict()) == {
        "shared_net.0.weight",
        "shared_net.0.bias",
        "shared_net.2.weight",
        "shared_net.2.bias",
        "streams_head.weight",
        "streams_head.bias",
    }


def test_dict_net_arch_sets_each_part():
    q_net = make_policy(net_arch=dict(shared=[64], value=[32], advantage=[48, 24])).q_net
    assert linears(q_net.shared_net) == [(3, 64)]
    assert linears(q_net.value_net) == [(64, 32), (32, 1)]
    assert linears(q_net.advantage_net) == [(64, 48), (48, 24), (24, 4)]
    # a missing key: no hidden layer in that part (streams straight from the features)
    q_net = make_policy(net_arch=dict(value=[8])).q_net
    assert linears(q_net.shared_net) == []
    assert linears(q_net.value_net) == [(3, 8), (8, 1)]
    assert linears(q_net.advantage_net) == [(3, 4)]
    assert q_net.streams_head is None


def test_default_hidden_layers_match_sb3_dqn():
    """Same hidden layers as SB3's DQN; its output layer becomes the two linear streams."""
    env = gym.make("CartPole-v1")
    d3ql, dqn = D3QL("MlpPolicy", env), DQN("MlpPolicy", env)
    hidden = linears(dqn.q_net)[:-1]
    assert linears(d3ql.q_net.shared_net) == hidden == [(4, 64), (64, 64)]
    assert isinstance(d3ql.policy, DuelingDQNPolicy)
    assert isinstance(d3ql.q_net, DuelingQNetwork)
    assert isinstance(d3ql.q_net_target, DuelingQNetwork)
    assert d3ql.q_net.dueling_aggregation == "mean"


@pytest.mark.parametrize(
    ("net_arch", "match"),
    [
        ([64, 0], "net_arch must be a list of positive integers"),
        ("64", "net_arch must be a list of positive integers"),
        (dict(shared=[64], values=[8]), "unknown key.*'values'.*shared, value, advantage"),
        (dict(advantage=[-1]), r"net_arch\['advantage'\]"),
        ([64.0], "net_arch"),
    ],
)
def test_bad_net_arch_is_rejected(net_arch, match):
    with pytest.raises(ValueError, match=match):
        parse_dueling_net_arch(net_arch)
    with pytest.raises(ValueError, match=match):
        make_policy(net_arch=net_arch)


def test_bad_aggregation_is_rejected():
    with pytest.raises(ValueError, match=r"dueling_aggregation must be one of \('mean', 'max'\)"):
        make_policy(dueling_aggregation="sum")
    with pytest.raises(ValueError, match="dueling_aggregation"):
        D3QL("MlpPolicy", "CartPole-v1", policy_kwargs=dict(dueling_aggregation="avg"))


def test_online_and_target_networks_are_separate_and_equal_at_start():
    policy = make_policy(net_arch=dict(shared=[8], value=[4], advantage=[4]))
    online, target = policy.q_net, policy.q_net_target
    assert online.features_extractor is not target.features_extractor
    for p, p_target in zip(online.parameters(), target.parameters(), strict=True):
        assert p is not p_target and th.equal(p, p_target)
    # the optimiser updates the online network only
    optimised = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert optimised == {id(p) for p in online.parameters()}
    assert not target.training


def test_policy_aliases_are_dueling():
    assert D3QL.policy_aliases["MlpPolicy"] is DuelingDQNPolicy
    assert issubclass(D3QL.policy_aliases["CnnPolicy"], DuelingDQNPolicy)
    assert issubclass(D3QL.policy_aliases["MultiInputPolicy"], DuelingDQNPolicy)


def test_multi_input_policy_on_dict_observations():
    obs_space = gym.spaces.Dict(
        {"xy": gym.spaces.Box(-1, 1, (2,), np.float32), "e": gym.spaces.Box(0, 1, (1,), np.float32)}
    )
    policy = MultiInputPolicy(obs_space, ACTIONS, lambda _: 1e-3, dueling_aggregation="max")
    assert isinstance(policy.q_net.features_extractor, CombinedExtractor)
    obs = {"xy": th.zeros(5, 2), "e": th.ones(5, 1)}
    with th.no_grad():
        value, _ = policy.q_net.forward_streams(obs)
        q = policy.q_net(obs)
    assert q.shape == (5, 4)
    th.testing.assert_close(q.max(1, keepdim=True).values, value)


def test_cnn_policy_on_images():
    obs_space = gym.spaces.Box(0, 255, (1, 36, 36), np.uint8)
    policy = CnnPolicy(obs_space, ACTIONS, lambda _: 1e-3)
    assert isinstance(policy.q_net.features_extractor, NatureCNN)
    # as SB3's DQN with NatureCNN: no shared hidden layer by default, streams on the features
    assert linears(policy.q_net.shared_net) == []
    assert linears(policy.q_net.streams_head) == [(512, 1 + 4)]
    images = th.randint(0, 256, (2, 1, 36, 36), dtype=th.uint8)
    with th.no_grad():
        value, _ = policy.q_net.forward_streams(images.float())
        q = policy.q_net(images.float())
    th.testing.assert_close(q.mean(1, keepdim=True), value)
    assert policy.predict(images.numpy(), deterministic=True)[0].shape == (2,)

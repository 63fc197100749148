"""PrioritizedReplayBuffer (Schaul et al., 2016) and its use in D3QL's loss."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.utils import set_random_seed

from sb3_d3ql import D3QL
from sb3_d3ql.common.buffers import SemiMDPReplayBuffer
from sb3_d3ql.common.prioritized import PrioritizedReplayBuffer, SumTree

OBS = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
ACT = gym.spaces.Discrete(3)


def _fill(buffer, n, n_envs=1):
    for i in range(n):
        obs = np.full((n_envs, 2), i, np.float32) + np.arange(n_envs)[:, None] / 10
        buffer.add(
            obs,
            obs + 1,
            np.full((n_envs, 1), i % 3),
            np.full(n_envs, float(i)),
            np.zeros(n_envs, bool),
            [{"slots": 1 + i % 4} for _ in range(n_envs)],
        )
    return buffer


def test_sum_tree_sums_and_finds_prefixes():
    tree = SumTree(5)
    tree.update(np.arange(5), [1.0, 0.0, 2.0, 3.0, 4.0])
    assert tree.total == 10.0
    np.testing.assert_array_equal(
        tree.find(np.array([0.0, 0.99, 1.0, 2.99, 3.0, 9.99])), [0, 0, 2, 2, 3, 4]
    )
    tree.update(np.array([4, 4]), np.array([1.0, 0.5]))  # the last value wins
    assert tree.total == 6.5 and tree.leaves(np.array([4]))[0] == 0.5


@pytest.mark.parametrize(("n_steps", "n_envs"), [(1, 1), (3, 2)])
def test_alpha_zero_samples_exactly_as_uniform_replay(n_steps, n_envs):
    kwargs = dict(device="cpu", n_envs=n_envs, gamma=0.9, n_steps=n_steps)
    uniform = _fill(SemiMDPReplayBuffer(40, OBS, ACT, **kwargs), 25, n_envs)
    prioritized = _fill(PrioritizedReplayBuffer(40, OBS, ACT, alpha=0.0, **kwargs), 25, n_envs)
    prioritized.update_priorities(np.arange(10), np.arange(10.0))  # no effect at alpha = 0
    for seed in range(3):
        set_random_seed(seed)
        a = uniform.sample(16)
        set_random_seed(seed)
        b = prioritized.sample(16)
        for x, y in zip(a, b[:6], strict=True):
            th.testing.assert_close(x, y)
        assert (b.weights == 1).all()


def test_priorities_follow_the_absolute_td_errors():
    buffer = _fill(PrioritizedReplayBuffer(8, OBS, ACT, alpha=0.5, device="cpu"), 4)
    # New transitions get the largest priority seen so far (1 at first).
    np.testing.assert_allclose(buffer.tree.leaves(np.arange(4)), 1.0)
    buffer.update_priorities(np.arange(4), np.array([-3.0, 0.0, 1.0, 8.0]))
    expected = (np.array([3.0, 0.0, 1.0, 8.0]) + buffer.epsilon) ** 0.5
    np.testing.assert_allclose(buffer.tree.leaves(np.arange(4)), expected)
    assert buffer.max_priority == pytest.approx(8.0 + buffer.epsilon)
    _fill(buffer, 1)  # the next transition enters at the maximum
    assert buffer.tree.leaves(np.array([4]))[0] == pytest.approx(expected[3])
    # Sampled in proportion: P(i) = p_i^alpha / sum p^alpha.
    set_random_seed(0)
    counts = np.zeros(8)
    for _ in range(400):
        np.add.at(counts, buffer.sample(64).indices, 1)
    share = counts[:5] / counts.sum()
    probabilities = buffer.tree.leaves(np.arange(5)) / buffer.tree.total
    np.testing.assert_allclose(share, probabilities, atol=0.01)
    assert counts[5:].sum() == 0  # empty rows are never drawn


def test_importance_weights_correct_for_the_sampling_probabilities():
    buffer = _fill(PrioritizedReplayBuffer(4, OBS, ACT, alpha=1.0, beta=0.5, device="cpu"), 4)
    buffer.update_priorities(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]) - buffer.epsilon)
    # beta anneals with the progress, and the weights of later samples use the annealed beta.
    for progress, beta in [(0.0, 0.5), (0.5, 0.75), (1.0, 1.0), (2.0, 1.0)]:
        buffer.set_progress(progress)
        assert buffer.beta == pytest.approx(beta)
        data = buffer.sample(64)
        assert len(np.unique(data.indices)) == 4
        p = (data.indices + 1) / 10.0
        w = (4 * p) ** -beta
        np.testing.assert_allclose(data.weights.numpy().ravel(), w / w.max(), rtol=1e-5)


def test_durations_and_n_step_returns_are_kept():
    buffer = _fill(PrioritizedReplayBuffer(10, OBS, ACT, gamma=0.5, n_steps=2, device="cpu"), 5)
    data = buffer._get_samples(np.array([1]), env_indices=np.array([0]))
    # Rows 1 and 2: rewards 1 and 2, slots 2 and 3 -> 1 + 0.5**2 * 2, bootstrap 0.5**5.
    assert float(data.rewards) == pytest.approx(1 + 0.25 * 2)
    assert float(data.discounts) == pytest.approx(0.5**5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": 1.5}, r"alpha must be a number in \[0, 1\]"),
        ({"beta": -0.1}, r"beta must be a number in \[0, 1\]"),
        ({"beta": 0.6, "final_beta": 0.5}, r"final_beta must be a number in \[0.6, 1\]"),
        ({"epsilon": 0}, "epsilon must be a number > 0"),
    ],
)
def test_bad_parameters_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PrioritizedReplayBuffer(10, OBS, ACT, **kwargs)


def test_d3ql_weights_its_loss_and_updates_the_priorities():
    model = D3QL(
        "MlpPolicy",
        "CartPole-v1",
        prioritized_replay=True,
        replay_buffer_kwargs={"alpha": 0.6},
        learning_starts=100,
        batch_size=32,
        train_freq=1,
        policy_kwargs={"net_arch": [16]},
        seed=0,
    )
    assert isinstance(model.replay_buffer, PrioritizedReplayBuffer)
    model.learn(300)
    leaves = model.replay_buffer.tree.leaves(np.arange(300))
    assert len(np.unique(leaves)) > 50  # set from TD errors, not all at the maximum
    assert model.replay_buffer.beta > 0.4  # annealed with the progress
    # Zero weights make a zero loss: the network does not move; weights 1 move it.
    sample = model.replay_buffer.sample

    def zero_weights(*args, **kwargs):
        data = sample(*args, **kwargs)
        return data._replace(weights=th.zeros_like(data.weights))

    # Plain SGD (Adam's moments would move the network without any gradient).
    model.policy.optimizer = th.optim.SGD(model.policy.parameters(), lr=0.1)
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.replay_buffer.sample = zero_weights
    model.train(gradient_steps=3, batch_size=32)
    assert all(th.equal(a, b) for a, b in zip(before, model.q_net.parameters(), strict=True))
    model.replay_buffer.sample = sample
    model.train(gradient_steps=3, batch_size=32)
    assert not all(th.equal(a, b) for a, b in zip(before, model.q_net.parameters(), strict=True))


def test_d3ql_writes_each_td_error_to_the_priority_of_its_own_transition():
    model = D3QL(
        "MlpPolicy",
        "CartPole-v1",
        prioritized_replay=True,
        replay_buffer_kwargs={"alpha": 0.6},
        learning_starts=1_000,
        learning_rate=0.0,  # the networks stay as they were when the TD errors were taken
        policy_kwargs={"net_arch": [16]},
        seed=0,
    )
    model.learn(300)  # warm-up only: 300 transitions, no gradient step
    buffer = model.replay_buffer
    sample, batches = buffer.sample, []

    def recorded(*args, **kwargs):
        batches.append(sample(*args, **kwargs))
        return batches[-1]

    buffer.sample = recorded
    model.train(gradient_steps=1, batch_size=64)
    indices = batches[0].indices
    # Each sampled index's transition, read back from the buffer, and its TD error.
    rows, env_indices = np.divmod(indices, buffer.n_envs)
    data = buffer._get_samples(rows, env_indices=env_indices)
    with th.no_grad():
        q = model.q_net(data.observations).gather(1, data.actions.long())
    td_errors = (model.compute_target_q_values(data) - q).numpy().ravel()
    expected = (np.abs(td_errors) + buffer.epsilon) ** 0.6
    assert len(np.unique(expected.round(4))) > 20  # distinct: a mix-up of rows shows
    np.testing.assert_allclose(buffer.tree.leaves(indices), expected, rtol=1e-4)


def test_prioritized_replay_refuses_another_buffer_class():
    from stable_baselines3.common.buffers import ReplayBuffer

    with pytest.raises(ValueError, match="prioritized_replay=True uses PrioritizedReplayBuffer"):
        D3QL("MlpPolicy", "CartPole-v1", prioritized_replay=True, replay_buffer_class=ReplayBuffer)

"""Prioritized experience replay (Schaul, Quan, Antonoglou and Silver, 2016) for SB3.

:class:`PrioritizedReplayBuffer` samples transition ``i`` with probability
``P(i) = p_i^alpha / sum_j p_j^alpha``, where the priority ``p_i = |delta_i| + eps`` is the
absolute TD error of its last update (new transitions get the largest priority seen so far),
and weights each sample by ``w_i = (N P(i))^-beta / max_batch w`` (importance sampling);
``beta`` anneals linearly from ``beta`` to ``final_beta`` over training. It is a
:class:`~sb3_d3ql.common.buffers.SemiMDPReplayBuffer`, so it also carries the durations of
semi-MDP decisions and the n-step returns over them (``n_steps``), and with one slot per
transition it is an ordinary (n-step) replay buffer.

``D3QL(..., prioritized_replay=True, replay_buffer_kwargs=dict(alpha=0.6, beta=0.4))`` uses it
(from rl-zoo3's YAML too): the Huber loss is weighted by ``weights`` and the priorities are set
from the batch's TD errors after each gradient step.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_d3ql.common.buffers import SemiMDPReplayBuffer


class PrioritizedReplayBufferSamples(NamedTuple):
    """:class:`~stable_baselines3.common.type_aliases.ReplayBufferSamples` plus the
    importance-sampling ``weights`` ``(batch, 1)`` and the sampled ``indices`` ``(batch,)``
    (flat ``row * n_envs + env``, for :meth:`PrioritizedReplayBuffer.update_priorities`)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    weights: th.Tensor
    indices: np.ndarray


class SumTree:
    """A binary tree whose leaves hold non-negative values and whose nodes hold the sums of
    their leaves: ``O(log n)`` updates and prefix-sum searches, vectorised over batches.

    :param capacity: number of leaves (>= 1).
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self._size = 1
        while self._size < self.capacity:
            self._size *= 2
        # Node k has children 2k + 1, 2k + 2; leaf i is node size - 1 + i.
        self.nodes = np.zeros(2 * self._size - 1, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return float(self.nodes[0])

    def leaves(self, indices: np.ndarray) -> np.ndarray:
        """Values of the leaves ``indices``."""
        return self.nodes[self._size - 1 + np.asarray(indices)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``indices`` to ``values`` (for repeated indices, the last value wins)."""
        nodes = self._size - 1 + np.asarray(indices, dtype=np.int64).reshape(-1)
        self.nodes[nodes] = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(nodes) == 1:  # one new transition per step: plain Python is faster
            tree, node = self.nodes, int(nodes[0])
            while node > 0:
                node = (node - 1) // 2
                tree[node] = tree[2 * node + 1] + tree[2 * node + 2]
            return
        while nodes[0] > 0:
            # Repeated parents get the same sum from the same children: no need to dedupe.
            nodes = (nodes - 1) // 2
            self.nodes[nodes] = self.nodes[2 * nodes + 1] + self.nodes[2 * nodes + 2]

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """For each value ``u`` of ``prefix`` in ``[0, total)``, the leaf ``i`` with
        ``sum(leaves[:i]) <= u < sum(leaves[:i + 1])``."""
        u = np.asarray(prefix, dtype=np.float64).copy()
        nodes = np.zeros(len(u), dtype=np.int64)
        while nodes[0] < self._size - 1:
            left = 2 * nodes + 1
            right = u >= self.nodes[left]
            u = np.where(right, u - self.nodes[left], u)
            nodes = np.where(right, left + 1, left)
        return nodes - (self._size - 1)


class PrioritizedReplayBuffer(SemiMDPReplayBuffer):
    """Proportional prioritized replay with importance-sampling weights.

    :param alpha: how much prioritization is used, in ``[0, 1]``; ``0`` samples exactly as
        :class:`~sb3_d3ql.common.buffers.SemiMDPReplayBuffer` (uniform, weights 1).
    :param beta: initial importance-sampling exponent, in ``[0, 1]``.
    :param final_beta: exponent at the end of training (``D3QL`` anneals linearly with its
        training progress), in ``[beta, 1]``.
    :param epsilon: added to ``|delta|`` so that every transition keeps a chance, ``> 0``.
    :param args, kwargs: as for :class:`~sb3_d3ql.common.buffers.SemiMDPReplayBuffer`
        (``gamma``, ``n_steps``, and SB3's ``buffer_size``, spaces, ``device``, ``n_envs``...).
    """

    def __init__(
        self,
        *args: Any,
        alpha: float = 0.6,
        beta: float = 0.4,
        final_beta: float = 1.0,
        epsilon: float = 1e-6,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        for name, value, low, high in (
            ("alpha", alpha, 0.0, 1.0),
            ("beta", beta, 0.0, 1.0),
            ("final_beta", final_beta, beta, 1.0),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (low <= value <= high)
            ):
                raise ValueError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
        if not (isinstance(epsilon, (int, float)) and epsilon > 0):
            raise ValueError(f"epsilon must be a number > 0, got {epsilon!r}")
        self.alpha = float(alpha)
        self.initial_beta = self.beta = float(beta)
        self.final_beta = float(final_beta)
        self.epsilon = float(epsilon)
        self.tree = SumTree(self.buffer_size * self.n_envs)
        #: Largest priority ``|delta| + eps`` seen so far, given to new transitions.
        self.max_priority = 1.0

    def set_progress(self, progress: float) -> None:
        """Anneal ``beta`` linearly: ``progress`` 0 (start) gives ``beta``, 1 ``final_beta``."""
        progress = min(max(float(progress), 0.0), 1.0)
        self.beta = self.initial_beta + progress * (self.final_beta - self.initial_beta)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, *args: Any, **kwargs: Any) -> None:
        row = self.pos
        super().add(obs, next_obs, *args, **kwargs)
        leaves = row * self.n_envs + np.arange(self.n_envs)
        self.tree.update(leaves, np.full(self.n_envs, self.max_priority**self.alpha))

    def sample(
        self, batch_size: int, env: VecNormalize | None = None
    ) -> PrioritizedReplayBufferSamples:
        """A batch drawn by priority (stratified: one draw in each of ``batch_size`` equal
        slices of the total priority), with its weights and indices."""
        if self.alpha == 0.0:
            # Uniform: SB3's own draw (same random numbers as the parent buffer), weights 1.
            upper = self.buffer_size if self.full else self.pos
            batch_inds = np.random.randint(0, upper, size=batch_size)  # noqa: NPY002
            env_indices = np.random.randint(0, high=self.n_envs, size=(batch_size,))  # noqa: NPY002
            weights = np.ones(batch_size, dtype=np.float32)
        else:
            total = self.tree.total
            prefix = (np.arange(batch_size) + np.random.random(batch_size)) * (total / batch_size)  # noqa: NPY002
            leaves = self.tree.find(np.minimum(prefix, np.nextafter(total, 0)))
            batch_inds, env_indices = np.divmod(leaves, self.n_envs)
            size = (self.buffer_size if self.full else self.pos) * self.n_envs
            probabilities = self.tree.leaves(leaves) / total
            weights = (size * probabilities) ** (-self.beta)
            weights = (weights / weights.max()).astype(np.float32)
        samples = self._get_samples(batch_inds, env=env, env_indices=env_indices)
        return PrioritizedReplayBufferSamples(
            *samples,
            weights=self.to_torch(weights.reshape(-1, 1)),
            indices=batch_inds * self.n_envs + env_indices,
        )

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priorities of the transitions ``indices`` (as returned in the samples) to
        ``|td_errors| + epsilon`` (shape ``(batch,)``)."""
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64).reshape(-1)) + self.epsilon
        self.max_priority = max(self.max_priority, float(priorities.max()))
        self.tree.update(np.asarray(indices).reshape(-1), priorities**self.alpha)

"""A replay buffer for semi-MDP transitions: bootstrap with ``gamma ** slots``.

A transition that lasted ``k`` slots (``info["slots"]``, as written by
:class:`envs.wrappers.DecisionWrapper`) is stored with its duration, and sampled with
``discounts = gamma ** k``; DQN and D3QL already use the samples' ``discounts`` in their targets
(the field SB3 2.9 added for n-step returns), so nothing else changes. Transitions without a
``slots`` key count one slot, which makes the buffer an ordinary replay buffer.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class SemiMDPReplayBuffer(ReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.ReplayBuffer` with per-transition durations.

    Use it as ``D3QL(..., replay_buffer_class=SemiMDPReplayBuffer,
    replay_buffer_kwargs=dict(gamma=0.99))`` with the same ``gamma`` as the algorithm.

    :param gamma: per-slot discount factor, in (0, 1].
    :param args, kwargs: as for :class:`ReplayBuffer` (``optimize_memory_usage`` unsupported).
    """

    def __init__(self, *args: Any, gamma: float = 0.99, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.optimize_memory_usage:
            raise ValueError("SemiMDPReplayBuffer does not support optimize_memory_usage=True")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        #: Slots each stored transition lasted, shape ``(buffer_size, n_envs)``.
        self.slots = np.ones((self.buffer_size, self.n_envs), dtype=np.int32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.slots[self.pos] = [info.get("slots", 1) for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        # The global RNG, as SB3's buffers: `set_random_seed` (the `seed` argument) seeds it.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        discounts = self.gamma ** self.slots[batch_inds, env_indices].astype(np.float32)
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(self.next_observations[batch_inds, env_indices, :], env),
            dones.reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
            discounts.reshape(-1, 1),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

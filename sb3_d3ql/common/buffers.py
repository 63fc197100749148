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

#: The parts of a decision format (``D3QL.decision_format``, a buffer's ``decision_format``)
#: that change what a stored transition means: its top-level keys, then those of its
#: ``replay_kwargs`` (and ``forced_returns_in_decision`` and ``zone_ends``, ``False`` where
#: absent). The scenario's own parameters may differ (transfer between scenarios).
FORMAT_KEYS = ("gamma", "reward_offset")
REPLAY_KEYS = ("hold", "segment")


def decision_format_items(decision_format: dict[str, Any] | None) -> dict[str, Any] | None:
    """The :data:`FORMAT_KEYS` and :data:`REPLAY_KEYS` of a decision format (``None``: per step)."""
    if decision_format is None:
        return None
    replay = decision_format.get("replay_kwargs", {})
    return {
        **{k: decision_format.get(k) for k in FORMAT_KEYS},
        **{k: replay.get(k) for k in REPLAY_KEYS},
        # absent from the formats saved without it: the default
        **{k: bool(replay.get(k, False)) for k in ("forced_returns_in_decision", "zone_ends")},
    }


class SemiMDPReplayBuffer(ReplayBuffer):
    """:class:`~stable_baselines3.common.buffers.ReplayBuffer` with per-transition durations.

    Use it as ``D3QL(..., semi_mdp=True)``, or as ``replay_buffer_class=SemiMDPReplayBuffer,
    replay_buffer_kwargs=dict(gamma=0.99)`` with the same ``gamma`` as the algorithm.

    With ``n_steps > 1`` a sample is the n-step return over the next ``n_steps`` stored
    transitions (decisions) of the same env, cut after the first termination or truncation
    (as SB3's :class:`~stable_baselines3.common.buffers.NStepReplayBuffer`): with ``R_j`` the
    stored (within-decision discounted) reward and ``k_j`` the slots of transition ``j``,
    ``rewards = R_0 + gamma**k_0 R_1 + gamma**(k_0 + k_1) R_2 + ...`` and
    ``discounts = gamma**(k_0 + ... + k_last)``, ``next_observations`` those of the last one.

    :param gamma: per-slot discount factor, in (0, 1].
    :param n_steps: transitions per return, an integer >= 1 (1: one decision, no n-step).
    :param args, kwargs: as for :class:`ReplayBuffer` (``optimize_memory_usage`` unsupported).
    """

    def __init__(self, *args: Any, gamma: float = 0.99, n_steps: int = 1, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.optimize_memory_usage:
            raise ValueError("SemiMDPReplayBuffer does not support optimize_memory_usage=True")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        self.gamma = float(gamma)
        self.n_steps = int(n_steps)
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
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
        env_indices: np.ndarray | None = None,
    ) -> ReplayBufferSamples:
        """Samples of rows ``batch_inds`` ``(batch,)`` of envs ``env_indices`` (drawn
        uniformly when ``None``, as SB3's buffers do)."""
        if env_indices is None:
            # The global RNG, as SB3's buffers: `set_random_seed` (the `seed` argument) seeds it.
            env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        if self.n_steps > 1:
            return self._get_n_step_samples(batch_inds, env_indices, env)
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        discounts = self.gamma ** self.slots[batch_inds, env_indices].astype(np.float32)
        return self._samples(
            batch_inds,
            env_indices,
            self.next_observations[batch_inds, env_indices, :],
            dones,
            self._normalize_reward(self.rewards[batch_inds, env_indices], env),
            discounts,
            env,
        )

    def _samples(
        self,
        batch_inds: np.ndarray,
        env_indices: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
        rewards: np.ndarray,
        discounts: np.ndarray,
        env: VecNormalize | None,
    ) -> ReplayBufferSamples:
        """Samples of rows ``batch_inds``: observations and actions from the buffer, the rest
        (``(batch,)`` arrays, rewards already normalised) as computed by the caller."""
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            dones.reshape(-1, 1),
            rewards.astype(np.float32, copy=False).reshape(-1, 1),
            discounts.astype(np.float32, copy=False).reshape(-1, 1),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def _get_n_step_samples(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> ReplayBufferSamples:
        # The newest transition is the end of every sequence that reaches it (as SB3's n-step
        # buffer: the next stored row belongs to another time or episode): mark it truncated
        # for this sampling only.
        last = self.pos - 1
        saved_timeouts = self.timeouts[last].copy()
        self.timeouts[last] = np.logical_or(saved_timeouts, np.logical_not(self.dones[last]))
        try:
            rows = (batch_inds[:, None] + np.arange(self.n_steps)) % self.buffer_size  # (B, n)
            envs = env_indices[:, None]
            ends = np.logical_or(self.dones[rows, envs], self.timeouts[rows, envs])
            end = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)  # (B,)
            used = np.arange(self.n_steps) <= end[:, None]  # (B, n)
            # gamma ** k_j of the transitions used, 1 for those after the cut.
            step_discounts = np.where(
                used, self.gamma ** self.slots[rows, envs].astype(np.float64), 1.0
            )
            before = np.cumprod(step_discounts, axis=1) / step_discounts  # gamma**(k_0+..+k_{j-1})
            rewards = self._normalize_reward(self.rewards[rows, envs], env)
            returns = (rewards * before * used).sum(axis=1)
            discounts = step_discounts.prod(axis=1)
            last_rows = rows[np.arange(len(batch_inds)), end]
            dones = self.dones[last_rows, env_indices] * (1 - self.timeouts[last_rows, env_indices])
            next_obs = self.next_observations[last_rows, env_indices, :]
        finally:
            self.timeouts[last] = saved_timeouts
        return self._samples(batch_inds, env_indices, next_obs, dones, returns, discounts, env)

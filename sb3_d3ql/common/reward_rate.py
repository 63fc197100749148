"""Reward rates (reward per slot) measured in the setting itself, for the semi-MDP targets.

D3QL with ``reward_centering=True`` subtracts ``average_reward`` per (discounted) slot from every
sample's reward in its targets, ``G = R - rho D + gamma^k Q_target(s', a*)``. With
``centering_step_size=0`` it does not learn ``rho`` itself: one of the callbacks here sets it.

- :class:`GreedyRewardRate` (SMART, Das, Gosavi, Mahadevan and Marchalleck, 1999): ``rho`` is the
  reward per slot of the greedy (non-exploratory) decisions of the training rollouts, a
  cumulative ratio ``sum R / sum k`` or one with exponential forgetting over ``horizon`` slots,
  optionally corrected by a value anchor (``anchor_step``): the rate moves until the target
  network's values average 0 over the replay buffer, so the rate is identified (the centered
  targets alone hold for any rate once every Q-value shifts by its error over ``1 - gamma``);
- :class:`sb3_d3ql.experiments.fixed_policy_rate.FixedPolicyRewardRate` (UAV-specific, beside
  the experiments): ``rho`` measured once, before learning, from a rollout of one of the
  setting's fixed-speed policies, times ``factor``.

Neither reads the exact solver. :class:`RewardRate` is the estimator itself: a ratio of
rewards to slots over a stream of decisions, so a decision of ``k`` slots weighs ``k`` times one
of a slot.

With rl-zoo3, in the entry: ``reward_centering: true``, ``centering_step_size: 0.0`` and
``callback: [..., {sb3_d3ql.common.reward_rate.GreedyRewardRate: {horizon: 20000}}]``; the
decision wrapper's ``reward_offset`` is then best 0 (a wrapper offset is taken into account:
the rate is of the rewards the learner sees).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

#: The forgetting time of :class:`GreedyRewardRate` by default, in slots.
DEFAULT_HORIZON = 20_000


class RewardRate:
    """Reward per slot of a stream of decisions ``(reward, slots)``.

    ``value = sum_i w_i R_i / sum_i w_i k_i`` with ``w_i = 1`` (``horizon=None``: the cumulative
    ratio of SMART) or ``w_i = exp(-(slots after decision i) / horizon)`` (exponential
    forgetting, so the rate follows a policy that changes). Before the first decision it is
    ``initial``; after it the initial value plays no part.

    :param horizon: forgetting time in slots (> 0), or ``None`` (no forgetting).
    :param initial: the value before any decision.
    :param prior_slots: the weight of ``initial`` in the ratio, in slots (>= 0): ``initial``
        counts as a decision of that many slots at that rate, seen before the first one
        (forgotten like one). ``0``: the first decision replaces it.
    """

    def __init__(
        self, horizon: float | None = None, initial: float = 0.0, prior_slots: float = 0.0
    ) -> None:
        if horizon is not None and not (
            isinstance(horizon, (int, float)) and not isinstance(horizon, bool) and horizon > 0
        ):
            raise ValueError(f"horizon must be None or a number > 0 (slots), got {horizon!r}")
        if not (isinstance(initial, (int, float)) and math.isfinite(initial)):
            raise ValueError(f"initial must be a finite number, got {initial!r}")
        if not (
            isinstance(prior_slots, (int, float))
            and not isinstance(prior_slots, bool)
            and math.isfinite(prior_slots)
            and prior_slots >= 0
        ):
            raise ValueError(f"prior_slots must be a number >= 0 (slots), got {prior_slots!r}")
        self.horizon = None if horizon is None else float(horizon)
        self.initial = float(initial)
        self.prior_slots = float(prior_slots)
        self.reward_sum = self.initial * self.prior_slots
        self.slot_sum = self.prior_slots
        #: Decisions seen.
        self.count = 0

    def update(self, reward: float, slots: int) -> float:
        """Add one decision of ``slots`` slots (>= 1) and total reward ``reward``; the new rate."""
        if slots < 1:
            raise ValueError(f"a decision lasts >= 1 slot, got {slots!r}")
        if self.horizon is not None:
            decay = math.exp(-slots / self.horizon)
            self.reward_sum *= decay
            self.slot_sum *= decay
        self.reward_sum += float(reward)
        self.slot_sum += float(slots)
        self.count += 1
        return self.value

    @property
    def value(self) -> float:
        return self.reward_sum / self.slot_sum if self.slot_sum > 0 else self.initial


def check_centering(model: Any) -> None:
    if not getattr(model, "reward_centering", False) or getattr(
        model, "centering_step_size", None
    ) not in (0, 0.0):
        raise ValueError(
            "a reward-rate callback sets D3QL's average_reward: train with "
            "reward_centering=True and centering_step_size=0 (no learned rate on top)"
        )


def reward_offset(model: Any) -> float:
    """The per-slot offset the env already takes from the rewards (a decision wrapper's)."""
    decision_format = getattr(model, "decision_format", None) or {}
    return float(decision_format.get("reward_offset") or 0.0)


class GreedyRewardRate(BaseCallback):
    """Set D3QL's ``average_reward`` to the reward per slot of its greedy training decisions.

    After each rollout step, each env's decision counts if its action is the greedy one of the
    Q-network at the observation it was taken in (an exploratory draw that happens to be greedy
    counts too, as in SMART) and the learner is past ``learning_starts``. Its reward is
    ``info["slot_reward_sum"]`` less the wrapper's offset per slot (else the step's reward) over
    ``info["slots"]`` slots (else 1). The rate (:class:`RewardRate`) is logged as
    ``train/average_reward`` and saved with the model.

    :param horizon: forgetting time in slots, or ``None`` (cumulative).
    :param initial: ``average_reward`` until the first greedy decision; ``None``: the model's
        own when training starts (``initial_average_reward`` of a new D3QL, or the source's
        rate after a policy or hybrid :class:`~sb3_d3ql.transfer.TransferCallback` placed
        before this callback).
    :param prior_slots: the weight of the initial value in the rate, in slots (>= 0; see
        :class:`RewardRate`). ``0``: the first greedy decision replaces it; a transferred rate
        is best kept for about ``horizon`` slots, so that the transferred Q-values, which are
        relative to it, are not shifted by the noise of the first decisions.
    :param anchor_step: step size (>= 0) of a correction ``delta`` added to the rate, driven by
        the values: after each rollout step ``delta += anchor_step * (1 - gamma) * mean V``,
        ``V(s) = max_a Q_target(s, a)`` over ``anchor_batch`` observations drawn uniformly from
        the replay buffer. The centered targets leave ``rho + (1 - gamma) mean V`` unchanged
        (they hold as well for ``rho + c`` and every Q-value less ``c / (1 - gamma)``); the
        correction moves ``rho`` until the values average 0 over the replay (a reference
        function, as in relative value iteration): one rate, whatever the initial one, and
        Q-values without a constant offset. That rate is near the gain, not equal to it (the
        replay weighs states by decisions and the values are discounted): 1.33 for a gain of
        1.25 on a cycle of a 1-slot and a 3-slot decision with gamma 0.9. ``0``: no correction
        (SMART alone).
    :param anchor_batch: observations per correction (>= 1).
    """

    def __init__(
        self,
        horizon: float | None = DEFAULT_HORIZON,
        initial: float | None = None,
        prior_slots: float = 0.0,
        anchor_step: float = 0.0,
        anchor_batch: int = 256,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if not (
            isinstance(anchor_step, (int, float))
            and not isinstance(anchor_step, bool)
            and math.isfinite(anchor_step)
            and anchor_step >= 0
        ):
            raise ValueError(f"anchor_step must be a number >= 0, got {anchor_step!r}")
        if isinstance(anchor_batch, bool) or not isinstance(anchor_batch, int) or anchor_batch < 1:
            raise ValueError(f"anchor_batch must be an integer >= 1, got {anchor_batch!r}")
        self.initial = initial
        self.anchor_step = float(anchor_step)
        self.anchor_batch = anchor_batch
        #: The value anchor's correction to the rate, reward per slot.
        self.correction = 0.0
        # Validated here; built again from the model's rate at training start if initial=None.
        self.rate = RewardRate(horizon, 0.0 if initial is None else initial, prior_slots)

    def _on_training_start(self) -> None:
        check_centering(self.model)
        self._offset = reward_offset(self.model)
        # A new model (rl-zoo3's -optimize reuses the callback for every trial) starts afresh;
        # a model that continues learning keeps the rate.
        if self.rate.count == 0 or self.model.num_timesteps == 0:
            initial = float(self.model.average_reward) if self.initial is None else self.initial
            self.rate = RewardRate(self.rate.horizon, initial, self.rate.prior_slots)
            self.correction = 0.0
            self.model.average_reward = self.rate.value

    def _on_step(self) -> bool:
        model = self.model
        if model.num_timesteps <= model.learning_starts:
            return True  # the warm-up draws at random: no greedy decision yet
        actions = np.asarray(self.locals["actions"]).reshape(-1)
        greedy, _ = model.policy.predict(model._last_obs, deterministic=True)
        greedy = np.asarray(greedy).reshape(-1)
        infos = self.locals.get("infos", ())
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)
        for i in np.flatnonzero(actions == greedy):
            info = infos[i]
            slots = int(info.get("slots", 1))
            if "slot_reward_sum" in info:
                reward = float(info["slot_reward_sum"]) - self._offset * slots
            else:
                reward = float(rewards[i])
            self.rate.update(reward, slots)
        if self.anchor_step > 0:
            mean_value = self._mean_value()
            self.correction += self.anchor_step * (1.0 - model.gamma) * mean_value
            self.logger.record("train/anchor_mean_value", mean_value)
            self.logger.record("train/rate_correction", self.correction)
        model.average_reward = self.rate.value + self.correction
        self.logger.record("train/average_reward", model.average_reward)
        return True

    def _mean_value(self) -> float:
        """Mean of ``max_a Q_target(s, a)`` over ``anchor_batch`` replayed observations."""
        buffer = self.model.replay_buffer
        size = buffer.buffer_size if buffer.full else buffer.pos
        # The global RNG, as SB3's buffers: `set_random_seed` (the `seed` argument) seeds it.
        rows = np.random.randint(0, size, size=self.anchor_batch)  # noqa: NPY002
        envs = np.random.randint(0, buffer.n_envs, size=self.anchor_batch)  # noqa: NPY002
        observations = buffer.observations[rows, envs]
        with th.no_grad():
            tensor = th.as_tensor(observations, device=self.model.device).float()
            values = self.model.q_net_target(tensor).max(dim=1).values
        return float(values.mean())

"""D3QL: deep dueling double Q-learning (paper Section IV-B, Algorithm 1) as an SB3 algorithm."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    PyTorchObs,
    ReplayBufferSamples,
    Schedule,
)
from stable_baselines3.dqn.policies import DQNPolicy
from torch.nn import functional as F

from sb3_d3ql.d3ql.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_d3ql.exploration import WeightedDiscrete
from sb3_d3ql.semi_mdp import SemiMDPReplayBuffer

SelfD3QL = TypeVar("SelfD3QL", bound="D3QL")


class D3QL(DQN):
    """Deep Dueling Double Q-Learning (D3QL).

    SB3's :class:`~stable_baselines3.DQN` with

    - a dueling Q-network by default (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``
      are the dueling policies of :mod:`sb3_d3ql.d3ql.policies`; choose the aggregation with
      ``policy_kwargs=dict(dueling_aggregation="mean" | "max")``);
    - the double-Q target (eq. 16): the online network picks ``a* = argmax_a Q(s', a)``,
      the target network evaluates it:
      ``G = r + gamma^k (1 - done) Q_target(s', a*)`` (``k`` = steps of the n-step return);
    - optionally, the advantage-learning target of Bellemare et al. (2016):
      ``G_AL = G - al_alpha * (max_b Q_target(s, b) - Q_target(s, a))``.

    Everything else is SB3's DQN, unchanged (n-step returns, Polyak ``tau``,
    ``target_update_interval``, exploration schedule, ``max_grad_norm``, learning-rate schedules,
    ``optimize_memory_usage``, Dict observations, several envs, ``train_freq`` in steps or
    episodes, Huber loss, save/load).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param double_q: ``True``: double-Q target (eq. 16); ``False``: the max target of DQN,
        ``max_a Q_target(s', a)`` (dueling DQN, for ablations)
    :param al_alpha: advantage-learning coefficient in ``[0, 1)``; ``0`` (default) turns it off.
        It costs one more forward pass of the target network per gradient step.
    :param semi_mdp: ``True`` bootstraps each transition with ``gamma ** info["slots"]``
        (:class:`~sb3_d3ql.semi_mdp.SemiMDPReplayBuffer`), for temporally extended decisions
        such as :class:`envs.wrappers.DecisionWrapper`'s; with ``n_steps > 1`` the n-step
        returns run over decisions, discounted by ``gamma ** slots`` of each.
    :param exploration_weights: relative probabilities of the actions when exploring (the
        ``learning_starts`` warm-up and epsilon-greedy draws); ``None`` is uniform, as in DQN.
        E.g. ``(0.05, 1, 1, 1)`` rarely draws the UAV's costly return action.
    :param kwargs: every other parameter of :class:`~stable_baselines3.DQN`, same meaning and
        defaults (``learning_rate``, ``buffer_size``, ``learning_starts``, ``batch_size``, ``tau``,
        ``gamma``, ``train_freq``, ``gradient_steps``, ``replay_buffer_class``,
        ``replay_buffer_kwargs``, ``optimize_memory_usage``, ``n_steps``,
        ``target_update_interval``, ``exploration_fraction``, ``exploration_initial_eps``,
        ``exploration_final_eps``, ``max_grad_norm``, ``stats_window_size``, ``tensorboard_log``,
        ``policy_kwargs``, ``verbose``, ``seed``, ``device``, ``_init_setup_model``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = 10000,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float = 10,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        double_q: bool = True,
        al_alpha: float = 0.0,
        semi_mdp: bool = False,
        exploration_weights: Sequence[float] | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        if not isinstance(double_q, (bool, np.bool_)):
            raise ValueError(f"double_q must be True or False, got {double_q!r}")
        if not (
            isinstance(al_alpha, numbers.Real)
            and not isinstance(al_alpha, bool)
            and 0.0 <= al_alpha < 1.0
        ):
            raise ValueError(f"al_alpha must be a number in [0, 1), got {al_alpha!r}")
        self.double_q = bool(double_q)
        self.al_alpha = float(al_alpha)
        if not isinstance(semi_mdp, (bool, np.bool_)):
            raise ValueError(f"semi_mdp must be True or False, got {semi_mdp!r}")
        self.semi_mdp = bool(semi_mdp)
        if self.semi_mdp:
            if replay_buffer_class not in (None, SemiMDPReplayBuffer):
                raise ValueError(
                    "semi_mdp=True uses SemiMDPReplayBuffer; got replay_buffer_class="
                    f"{replay_buffer_class.__name__}"
                )
            # The semi-MDP buffer computes (and validates) the n-step returns over decisions.
            replay_buffer_class = SemiMDPReplayBuffer
            replay_buffer_kwargs = {
                **(replay_buffer_kwargs or {}),
                "gamma": gamma,
                "n_steps": n_steps,
            }
        self.exploration_weights = (
            None if exploration_weights is None else tuple(float(w) for w in exploration_weights)
        )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        n_steps = self.n_steps
        if self.semi_mdp:
            # SemiMDPReplayBuffer does the n-step returns (replay_buffer_kwargs): SB3 must not
            # swap in its NStepReplayBuffer nor warn that n_steps is ignored.
            self.n_steps = 1
        try:
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        if self.exploration_weights is not None:
            self.exploration_weights = tuple(float(w) for w in self.exploration_weights)
            if not isinstance(self.action_space, spaces.Discrete):
                raise ValueError(
                    f"exploration_weights needs a Discrete action space, got {self.action_space}"
                )
            # SB3 explores with action_space.sample() (warm-up and epsilon-greedy): weight it.
            self.action_space = WeightedDiscrete(
                int(self.action_space.n),
                self.exploration_weights,
                start=int(self.action_space.start),
            )
            if self.seed is not None:
                self.action_space.seed(self.seed)

    def compute_target_q_values(
        self, replay_data: ReplayBufferSamples, online_next_q_values: th.Tensor | None = None
    ) -> th.Tensor:
        """TD targets ``G`` of a batch, shape ``(batch, 1)``, without gradient.

        Double-Q (eq. 16) if ``double_q``, else the max target; minus the advantage-learning
        gap if ``al_alpha > 0``. Rewards and ``discounts`` (``gamma^k``) come from the replay
        buffer, so n-step returns need nothing more.

        :param replay_data: a batch of the replay buffer
        :param online_next_q_values: ``Q(s', .)`` of the online network, ``(batch, n_actions)``,
            if already computed (``train`` does, in the same pass as ``Q(s, .)``); else computed
            here when ``double_q``.
        """
        # For n-step replay, the discount factor is gamma**n_steps (when no early termination)
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_q_values = self.q_net_target(replay_data.next_observations)
            if self.double_q:
                # The online network selects the action, the target network evaluates it
                if online_next_q_values is None:
                    online_next_q_values = self.q_net(replay_data.next_observations)
                next_actions = online_next_q_values.argmax(dim=1, keepdim=True)
                next_q_values = th.gather(next_q_values, dim=1, index=next_actions)
            else:
                next_q_values = next_q_values.max(dim=1, keepdim=True).values
            target_q_values = (
                replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            )
            if self.al_alpha > 0.0:
                q_values = self.q_net_target(replay_data.observations)
                action_gap = q_values.max(dim=1, keepdim=True).values - th.gather(
                    q_values, dim=1, index=replay_data.actions.long()
                )
                target_q_values = target_q_values - self.al_alpha * action_gap
        return target_q_values

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Same structure as DQN.train; only the target differs (compute_target_q_values)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            if self.double_q:
                # One pass of the online network over s and s' (the s' half, used only through
                # its argmax, carries no gradient)
                q_values = self.q_net(
                    _concat_observations(replay_data.observations, replay_data.next_observations)
                )
                current_q_values, online_next_q_values = q_values.split(len(q_values) // 2)
                online_next_q_values = online_next_q_values.detach()
            else:
                current_q_values = self.q_net(replay_data.observations)
                online_next_q_values = None
            target_q_values = self.compute_target_q_values(replay_data, online_next_q_values)

            # Q-values of the actions taken, from the online network
            current_q_values = th.gather(current_q_values, dim=1, index=replay_data.actions.long())

            # Huber loss (less sensitive to outliers), as SB3's DQN
            loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()
            # (the online network's parameters: the target network's have no gradient)
            th.nn.utils.clip_grad_norm_(self.q_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    def learn(
        self: SelfD3QL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "D3QL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfD3QL:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


def _concat_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Stack two observation batches (tensors, or dicts of tensors) along the batch axis."""
    if isinstance(first, dict):
        return {key: th.cat((first[key], second[key])) for key in first}  # type: ignore[index]
    return th.cat((first, second))

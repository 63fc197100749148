"""D3QL: deep dueling double Q-learning (paper Section IV-B, Algorithm 2) as an SB3 algorithm."""

from __future__ import annotations

import io
import math
import numbers
import pathlib
import warnings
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
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.dqn.policies import DQNPolicy
from torch.nn import functional as F

from sb3_d3ql.common.buffers import SemiMDPReplayBuffer, decision_format_items
from sb3_d3ql.common.checks import check_number, check_train_freq, is_number
from sb3_d3ql.common.exploration import WeightedDiscrete
from sb3_d3ql.common.files import save_atomically
from sb3_d3ql.common.imports import import_object
from sb3_d3ql.common.prioritized import PrioritizedReplayBuffer
from sb3_d3ql.common.saved_files import SavedFilesMixin
from sb3_d3ql.d3ql.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

SelfD3QL = TypeVar("SelfD3QL", bound="D3QL")


class D3QL(SavedFilesMixin, DQN):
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

    Decision-level envs: an env (or wrapper) with a ``decision_format`` attribute, such as
    :class:`envs.wrappers.DecisionWrapper`, makes one step a decision of ``info["slots"]``
    slots. D3QL then learns it as a semi-MDP (``semi_mdp``), refuses a ``gamma`` other than the
    env's (at construction and in :meth:`set_env`; a ``DecisionWrapper(gamma=None)`` gets the
    learner's), and saves the format with the model. ``predict`` acts at the level of the
    observations it is given:

    - observations of the model's own decision-level env (the ones :meth:`get_env` returned
      last, e.g. in ``evaluate_policy(model, model.get_env())`` or SB3's
      ``obs = vec_env.reset(); model.predict(obs)`` loop): one call, one decision, as in the
      learner's own rollouts. The model knows them by identity: its decision-level env's
      ``reset`` and ``step_wait`` keep what they returned (:data:`LAST_OBSERVATIONS`, an
      attribute of that VecEnv, which stays the user's object and type);
    - any other observations are the plain per-slot env's (one step, one slot): ``predict``
      replays each decision for its slots through SB3's recurrent-policy protocol (``state``
      carries the current decision and its progress, ``episode_start`` ends it at a reset;
      ``evaluate_policy``, ``envs.evaluate`` and rl-zoo3's enjoy thread both), so a loaded
      ``.zip`` alone scores right on the plain env. Called without ``state`` (outside an
      episode start) it takes a new decision at every call, and with ``state`` but without
      ``episode_start`` a decision in progress carries over resets: each warns once
      (``UserWarning``);
    - :meth:`predict_decision` takes one decision per call on any observations: for a
      decision-level env stepped by hand, or another decision-level env (e.g. an
      ``EvalCallback``'s, which ``predict`` would read as per-slot observations).

    Everything else is SB3's DQN, unchanged (n-step returns, Polyak ``tau``,
    ``target_update_interval``, exploration schedule, ``max_grad_norm``, learning-rate schedules,
    ``optimize_memory_usage``, Dict observations, several envs, ``train_freq`` in steps or
    episodes, Huber loss, save/load; :meth:`load` refuses, naming it, a file of another
    algorithm such as SB3's DQN or sb3-contrib's QR-DQN).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param double_q: ``True``: double-Q target (eq. 16); ``False``: the max target of DQN,
        ``max_a Q_target(s', a)`` (dueling DQN, for ablations)
    :param al_alpha: advantage-learning coefficient in ``[0, 1)``; ``0`` (default) turns it off.
        It costs one more forward pass of the target network per gradient step.
    :param semi_mdp: ``True`` bootstraps each transition with ``gamma ** info["slots"]``
        (:class:`~sb3_d3ql.common.buffers.SemiMDPReplayBuffer`), for temporally extended
        decisions such as :class:`envs.wrappers.DecisionWrapper`'s; with ``n_steps > 1`` the
        n-step returns run over decisions, discounted by ``gamma ** slots`` of each. ``None``
        (default): ``True`` exactly when the env is decision-level (it has a
        ``decision_format`` attribute, see below).
    :param prioritized_replay: ``True`` samples by TD error
        (:class:`~sb3_d3ql.common.prioritized.PrioritizedReplayBuffer`; its ``alpha``, ``beta``,
        ``final_beta``, ``epsilon`` through ``replay_buffer_kwargs``) and weights the loss by
        the importance-sampling weights; ``beta`` anneals with the training progress.
    :param reward_centering: ``True`` learns an average reward per slot ``r_bar`` and
        subtracts it from every slot's reward in the targets (reward centering, Naik, Wan,
        Tomar and Sutton, 2024): ``G = R - r_bar D + gamma^k Q_target(s', a*)``,
        ``D = (1 - gamma^k) / (1 - gamma)`` the discounted number of slots of the sample.
        ``r_bar`` is the reward rate of the replayed experience: after each gradient step
        ``r_bar += centering_step_size * (sum(w R) / sum(w D) - r_bar)`` (``R`` the samples'
        rewards, within-decision and n-step discounted; ``w`` the importance weights or 1),
        so it tracks the reward per discounted slot of the transitions in the replay buffer
        (those of the behaviour policies, exploration included, not the greedy policy's
        gain), the offset under which the centered rewards ``R - r_bar D`` average zero over
        the replay. It depends on the data only, not on the Q-values nor on its initial value
        (an estimate driven by the TD errors is not identified: the TD errors stay the same
        when ``r_bar`` rises by ``c`` and every Q-value falls by ``c / (1 - gamma)``). In a
        continuing task any constant offset leaves the optimal policy unchanged; with
        terminations it is a cost per slot. Needs ``gamma < 1``. The estimate is
        ``average_reward`` (saved with the model, logged as ``train/average_reward``).
    :param centering_step_size: step size of ``r_bar``, in ``[0, 1]``; ``0``: not learned,
        ``average_reward`` is set from outside (a callback of :mod:`sb3_d3ql.common.reward_rate`).
    :param initial_average_reward: the first ``r_bar``.
    :param exploration_weights: relative probabilities of the actions when exploring (the
        ``learning_starts`` warm-up and epsilon-greedy draws); ``None`` is uniform, as in DQN.
        E.g. ``(0.05, 1, 1, 1)`` rarely draws the UAV's costly return action.
    :param kwargs: every other parameter of :class:`~stable_baselines3.DQN`, same meaning and
        defaults (``learning_rate``, ``buffer_size``, ``learning_starts``, ``batch_size``, ``tau``,
        ``gamma``, ``train_freq``, ``gradient_steps``, ``replay_buffer_class``,
        ``replay_buffer_kwargs``, ``optimize_memory_usage``, ``n_steps``,
        ``target_update_interval``, ``exploration_fraction``, ``exploration_initial_eps``,
        ``exploration_final_eps``, ``max_grad_norm``, ``stats_window_size``, ``tensorboard_log``,
        ``policy_kwargs``, ``verbose``, ``seed``, ``device``, ``_init_setup_model``). Out of
        its range (e.g. ``batch_size=0``, ``gamma=1.5``, ``train_freq=0``) a value is refused
        before anything is built, with a ``ValueError`` that names it.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    saved_by_marker = "double_q"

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
        semi_mdp: bool | None = None,
        exploration_weights: Sequence[float] | None = None,
        prioritized_replay: bool = False,
        reward_centering: bool = False,
        centering_step_size: float = 0.05,
        initial_average_reward: float = 0.0,
        _init_setup_model: bool = True,
    ) -> None:
        # SB3's arguments, checked before anything is built (SB3 takes them as they come).
        if not callable(learning_rate) and not (
            is_number(learning_rate) and 0.0 <= learning_rate < math.inf
        ):
            raise ValueError(
                "learning_rate must be a finite number >= 0 or a schedule (a callable of the "
                f"remaining progress), got {learning_rate!r}"
            )
        check_number("buffer_size", buffer_size, 1, integer=True)
        check_number("learning_starts", learning_starts, 0)
        check_number("batch_size", batch_size, 1, integer=True)
        check_number("tau", tau, 0.0, 1.0, low_open=True)
        check_number("gamma", gamma, 0.0, 1.0)
        check_train_freq(train_freq)
        if not (is_number(gradient_steps, integer=True) and gradient_steps >= -1):
            raise ValueError(
                "gradient_steps must be an integer >= 0, or -1 (as many as the env steps of "
                f"the rollout), got {gradient_steps!r}"
            )
        check_number("n_steps", n_steps, 1, integer=True)
        check_number("target_update_interval", target_update_interval, 1)
        check_number("exploration_fraction", exploration_fraction, 0.0, 1.0)
        check_number("exploration_initial_eps", exploration_initial_eps, 0.0, 1.0)
        check_number("exploration_final_eps", exploration_final_eps, 0.0, 1.0)
        check_number("max_grad_norm", max_grad_norm, 0.0, low_open=True)
        if not isinstance(double_q, (bool, np.bool_)):
            raise ValueError(f"double_q must be True or False, got {double_q!r}")
        check_number("al_alpha", al_alpha, 0.0, 1.0, high_open=True)
        self.double_q = bool(double_q)
        self.al_alpha = float(al_alpha)
        if semi_mdp is not None and not isinstance(semi_mdp, (bool, np.bool_)):
            raise ValueError(f"semi_mdp must be None, True or False, got {semi_mdp!r}")
        self.semi_mdp = None if semi_mdp is None else bool(semi_mdp)
        for name, value in (
            ("prioritized_replay", prioritized_replay),
            ("reward_centering", reward_centering),
        ):
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {value!r}")
        self.prioritized_replay = bool(prioritized_replay)
        self.reward_centering = bool(reward_centering)
        check_number("centering_step_size", centering_step_size, 0.0, 1.0)
        if self.reward_centering and not gamma < 1.0:
            raise ValueError(f"reward_centering needs gamma < 1, got gamma={gamma!r}")
        if not (
            isinstance(initial_average_reward, numbers.Real) and np.isfinite(initial_average_reward)
        ):
            raise ValueError(
                f"initial_average_reward must be a finite number, got {initial_average_reward!r}"
            )
        self.centering_step_size = float(centering_step_size)
        #: The learned average reward per slot, ``r_bar`` (with ``reward_centering``).
        self.average_reward = float(initial_average_reward)
        #: How the env's steps are decisions (``None``: one step, one decision), see above.
        self.decision_format: dict[str, Any] | None = None
        self._deciding = False
        self._replay: Any = None
        self._warned: set[str] = set()
        #: ``None``, or a callable giving the training progress remaining in ``[0, 1]`` that
        #: replaces SB3's ``1 - num_timesteps / total_timesteps`` (exploration, PER's beta,
        #: schedules): e.g. ``StopTrainingOnSlotBudget(progress=True)`` sets one in slots.
        self.progress_source: Any = None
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

    @staticmethod
    def _env_decision_format(env: VecEnv | None) -> dict[str, Any] | None:
        """The ``decision_format`` of ``env`` (``None``: no env, or a per-step env)."""
        if env is None or not env.has_attr("decision_format"):
            return None
        formats = env.get_attr("decision_format")
        if any(f != formats[0] for f in formats[1:]):
            raise ValueError(f"the envs have different decision formats: {formats}")
        return dict(formats[0])

    def _check_decision_env(self, env: VecEnv | None) -> dict[str, Any] | None:
        """The decision format of ``env`` once this learner may run on it (``None``: a per-step
        env, or no env).

        A wrapper without a decision gamma (``DecisionWrapper(gamma=None)``) gets the learner's
        ``gamma``; ``semi_mdp=False`` and a decision gamma other than ``gamma`` are refused.
        """
        env_format = self._env_decision_format(env)
        if env_format is not None and env_format.get("gamma") is None:
            # The env takes the learner's discount inside its decisions.
            env.env_method("set_decision_gamma", self.gamma)  # type: ignore[union-attr]
            env_format = self._env_decision_format(env)
        if env_format is None:
            return None
        if self.semi_mdp is False:
            raise ValueError(
                "semi_mdp=False with a decision-level env (it has a decision_format): each "
                "decision would bootstrap with gamma instead of gamma ** slots. A new D3QL "
                "takes semi_mdp=True (or None, resolved from the env it is built on); a model "
                "built on a per-slot env (semi_mdp=None became False) cannot learn on decisions: "
                "build a new D3QL on the decision-level env"
            )
        env_gamma = float(env_format["gamma"])
        if abs(env_gamma - self.gamma) > 1e-12:
            raise ValueError(
                f"gamma={self.gamma!r} of the learner differs from the env's decision "
                f"gamma={env_gamma!r} (the discount inside its decisions, e.g. "
                "DecisionWrapper(gamma=...)): set both to the same value"
            )
        return env_format

    def _resolve_replay_buffer(self) -> None:
        """Choose the replay buffer from ``semi_mdp``, ``prioritized_replay`` and the env."""
        env_format = self._check_decision_env(self.env)
        if env_format is not None:
            self.decision_format = env_format
        if self.semi_mdp is None:
            self.semi_mdp = self.decision_format is not None
        needed = PrioritizedReplayBuffer if self.prioritized_replay else SemiMDPReplayBuffer
        if self.prioritized_replay or self.semi_mdp:
            option = "prioritized_replay" if self.prioritized_replay else "semi_mdp"
            if self.optimize_memory_usage:
                raise ValueError(
                    f"optimize_memory_usage=True does not go with {option}=True (its "
                    f"{needed.__name__} keeps the next observations): set one of them to False"
                )
            cls = self.replay_buffer_class
            if cls is not None and not (isinstance(cls, type) and issubclass(cls, needed)):
                raise ValueError(
                    f"{option}=True uses {needed.__name__} (or a subclass); got "
                    f"replay_buffer_class={getattr(cls, '__name__', cls)}. A saved model keeps "
                    f"the buffer class it was built with: to load one built without {option} "
                    f"(e.g. with sb3-d3ql train -i and an entry that sets it), pass "
                    f"{option}=False (-params {option}:False)"
                )
            self.replay_buffer_class = cls or needed
        cls = self.replay_buffer_class
        if isinstance(cls, type) and issubclass(cls, SemiMDPReplayBuffer):
            # The semi-MDP buffer computes (and validates) the n-step returns over decisions.
            self.replay_buffer_kwargs = {
                **(self.replay_buffer_kwargs or {}),
                "gamma": self.gamma,
                "n_steps": self.n_steps,
            }

    def _setup_model(self) -> None:
        self._resolve_replay_buffer()
        n_steps = self.n_steps
        cls = self.replay_buffer_class
        if isinstance(cls, type) and issubclass(cls, SemiMDPReplayBuffer):
            # SemiMDPReplayBuffer does the n-step returns (replay_buffer_kwargs): SB3 must not
            # swap in its NStepReplayBuffer nor warn that n_steps is ignored.
            self.n_steps = 1
        try:
            super()._setup_model()
        finally:
            self.n_steps = n_steps
        # The buffer records what its transitions are (for experience transfer).
        self.replay_buffer.decision_format = self.decision_format  # type: ignore[union-attr]
        self._mark_decision_env()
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
            if self.al_alpha > 0.0:
                # One pass of the target network over s' and s (the gap is of Q_target(s, .))
                both = self.q_net_target(
                    _concat_observations(replay_data.next_observations, replay_data.observations)
                )
                next_q_values, q_values = both.split(len(both) // 2)
            else:
                next_q_values = self.q_net_target(replay_data.next_observations)
            if self.double_q:
                # The online network selects the action, the target network evaluates it
                if online_next_q_values is None:
                    online_next_q_values = self.q_net(replay_data.next_observations)
                next_actions = online_next_q_values.argmax(dim=1, keepdim=True)
                next_q_values = th.gather(next_q_values, dim=1, index=next_actions)
            else:
                next_q_values = next_q_values.max(dim=1, keepdim=True).values
            rewards = replay_data.rewards
            if self.reward_centering:
                rewards = rewards - self.average_reward * self._durations(replay_data)
            target_q_values = rewards + (1 - replay_data.dones) * discounts * next_q_values
            if self.al_alpha > 0.0:
                action_gap = q_values.max(dim=1, keepdim=True).values - th.gather(
                    q_values, dim=1, index=replay_data.actions.long()
                )
                target_q_values = target_q_values - self.al_alpha * action_gap
        return target_q_values

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Same structure as DQN.train; the target differs (compute_target_q_values), and
        # prioritized replay weights the loss and updates the priorities
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        if hasattr(self.replay_buffer, "set_progress"):
            self.replay_buffer.set_progress(1.0 - self._current_progress_remaining)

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

            # Huber loss (less sensitive to outliers), as SB3's DQN; importance-weighted
            # under prioritized replay
            weights = getattr(replay_data, "weights", None)
            if weights is None:
                loss = F.smooth_l1_loss(current_q_values, target_q_values)
            else:
                elementwise = F.smooth_l1_loss(current_q_values, target_q_values, reduction="none")
                loss = (weights * elementwise).mean()
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()
            # (the online network's parameters: the target network's have no gradient)
            th.nn.utils.clip_grad_norm_(self.q_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

            td_errors = (target_q_values - current_q_values).detach()
            if weights is not None:
                self.replay_buffer.update_priorities(  # type: ignore[union-attr]
                    replay_data.indices, td_errors.cpu().numpy().reshape(-1)
                )
            if self.reward_centering and self.centering_step_size > 0:
                # The batch's reward per discounted slot (importance-weighted): r_bar tracks
                # the reward rate of the replayed experience, whatever the Q-values.
                w = th.ones_like(td_errors) if weights is None else weights
                rate = float(
                    (w * replay_data.rewards).sum() / (w * self._durations(replay_data)).sum()
                )
                self.average_reward += self.centering_step_size * (rate - self.average_reward)

        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))
        if self.reward_centering:
            self.logger.record("train/average_reward", self.average_reward)

    def _durations(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """Discounted steps ``(1 - gamma^k) / (1 - gamma)`` of each sample, ``(batch, 1)``
        (``gamma^k`` its ``discounts``, else ``gamma``): what a per-step reward offset costs."""
        discounts = replay_data.discounts
        if discounts is None:
            return th.ones_like(replay_data.rewards)
        return (1.0 - discounts) / (1.0 - self.gamma)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for ``observation`` (epsilon-greedy unless ``deterministic``).

        Without a ``decision_format``: as DQN, ``state`` unused (``None``).

        With a ``decision_format`` (trained on a decision-level env), see the class docstring:

        - observations that the model's own decision-level env (:meth:`get_env`) returned
          last: one call, one decision (:meth:`predict_decision`), ``state`` ``None``;
        - any other observations are the plain env's, one per slot: each decision is replayed
          for its slots. ``state`` carries the current decisions and their progress: pass back
          what was returned, and ``episode_start`` ``(n_envs,)`` (``True`` where the env was
          reset since the last call), as ``evaluate_policy`` does. Without ``state`` the call
          takes a new decision; without ``episode_start`` a decision in progress carries over
          a reset. Each of the two warns once (``UserWarning``).

        :param observation: ``(n_envs, *obs_shape)``, or one observation ``obs_shape``
        :return: the actions ``(n_envs,)`` (or one action) and the next ``state``
        """
        if self.decision_format is None or self._deciding:
            return super().predict(observation, state, episode_start, deterministic)
        if self.env is not None and observation is getattr(self.env, LAST_OBSERVATIONS, None):
            return self.predict_decision(observation, deterministic)
        if state is None and (episode_start is None or not np.all(episode_start)):
            self._warn_once(
                "stateless",
                "D3QL.predict without state on a model trained on decisions (decision_format) "
                "takes a new decision at every call: on the per-slot env pass back the state "
                "it returns, with episode_start (action, state = model.predict(obs, "
                "state=state, episode_start=episode_start), as evaluate_policy does); for "
                "observations of the decision-level env (one call, one decision) call "
                "model.predict_decision(obs)",
            )
        elif state is not None and episode_start is None:
            self._warn_once(
                "episode_start",
                "D3QL.predict got a state but no episode_start: a decision in progress "
                "carries over an env reset; pass episode_start (True where the env was reset "
                "since the last call)",
            )
        single = np.asarray(observation).ndim == len(self.observation_space.shape)
        actions, state = self._decision_replay().predict(
            observation, state, episode_start, deterministic
        )
        return (actions[0] if single else actions), state

    def predict_decision(
        self, observation: np.ndarray | dict[str, np.ndarray], deterministic: bool = False
    ) -> tuple[np.ndarray, None]:
        """The decisions for observations of the decision-level env: one call, one decision.

        What the learner does in its own rollouts (epsilon-greedy unless ``deterministic``);
        for a loop over a decision-level env, e.g. ``DecisionWrapper``, stepped by hand.

        :param observation: ``(n_envs, *obs_shape)``, or one observation ``obs_shape``
        :return: the actions ``(n_envs,)`` (or one action) and ``None`` (no state)
        """
        actions, _ = DQN.predict(self, observation, None, None, deterministic)
        return actions, None

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, UserWarning, stacklevel=3)

    def _decision_replay(self) -> Any:
        """The per-slot replay of :attr:`decision_format` (its ``replay`` class), built once."""
        if self._replay is None:
            replay_class = import_object(self.decision_format["replay"])
            self._replay = replay_class(
                _DecisionPolicy(self), **self.decision_format.get("replay_kwargs", {})
            )
        return self._replay

    def _mark_decision_env(self) -> None:
        """Make a decision-level :attr:`env` keep the observations it returns last, so that
        ``predict`` knows them."""
        if self._env_decision_format(self.env) is not None:
            _keep_last_observations(self.env)  # type: ignore[arg-type]

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Set the env to learn on: SB3's checks (spaces, number of envs) and those of
        construction for a decision-level env (the learner's ``gamma`` to a
        ``DecisionWrapper(gamma=None)``; ``semi_mdp=False`` and another decision gamma refused,
        ``ValueError``), whose format then becomes :attr:`decision_format`; another format than
        the model's is refused while its replay buffer holds transitions (``ValueError``: they
        would be learned as decisions of the new format; ``replay_buffer.reset()`` empties it).
        """
        env = self._wrap_env(env, self.verbose)
        env_format = self._check_decision_env(env)
        buffer = self.replay_buffer
        if env_format is not None and buffer is not None and buffer.size() > 0:
            ours = decision_format_items(self.decision_format)
            theirs = decision_format_items(env_format)
            if theirs != ours:
                raise ValueError(
                    f"set_env: the env's decision format {theirs} is not this model's {ours} "
                    f"(None: per slot), and its replay buffer holds {buffer.size()} transitions "
                    "of the model's: learning would mix them. Give an env of the model's "
                    "format, or empty the buffer first (model.replay_buffer.reset())"
                )
        super().set_env(env, force_reset)
        if env_format is not None:
            self.decision_format = env_format
            self._replay = None
            if buffer is not None:
                buffer.decision_format = env_format  # type: ignore[attr-defined]
        self._mark_decision_env()

    def _sample_action(self, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        # The learner's own rollouts run on the decision-level env: one call, one decision.
        self._deciding = True
        try:
            return super()._sample_action(*args, **kwargs)
        finally:
            self._deciding = False

    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
        super()._update_current_progress_remaining(num_timesteps, total_timesteps)
        if self.progress_source is not None:
            self._current_progress_remaining = float(self.progress_source())

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_replay",
            "_deciding",
            "_warned",
            "progress_source",
        ]

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """SB3's ``save_replay_buffer``, written atomically as :meth:`save` (``.pkl`` added to
        a path without suffix)."""
        save_atomically(path, ".pkl", lambda target: super(D3QL, self).save_replay_buffer(target))

    def load_replay_buffer(
        self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True
    ) -> None:
        """SB3's ``load_replay_buffer``, refusing (``ValueError``; the model keeps its buffer) a
        buffer this model would learn from wrongly: one of another class than its own (its
        ``prioritized_replay`` and ``semi_mdp`` choose it), of another observation or action
        space (a no-return env's action 0 is the slowest speed, this one's may be the return),
        or of transitions of another decision format (per slot against decisions, another
        gamma, reward offset, segment or hold, zone ends)."""
        previous = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj)
        loaded, problem = self.replay_buffer, None
        spaces = [
            (name, getattr(loaded, name, None), getattr(self, name))
            for name in ("observation_space", "action_space")
        ]
        wrong = [(name, theirs, ours) for name, theirs, ours in spaces if theirs != ours]
        if wrong:
            name, theirs, ours = wrong[0]
            problem = f"of {name} {theirs}, this model's {ours}"
        elif previous is not None and type(loaded) is not type(previous):
            problem = (
                f"a {type(loaded).__name__}, this model's a {type(previous).__name__} "
                f"(prioritized_replay={self.prioritized_replay}, semi_mdp={self.semi_mdp})"
            )
        else:
            theirs = decision_format_items(getattr(loaded, "decision_format", None))
            ours = decision_format_items(self.decision_format)
            if theirs != ours:
                problem = f"of decision format {theirs}, this model's {ours} (None: per slot)"
        if problem is not None:
            self.replay_buffer = previous
            raise ValueError(f"load_replay_buffer({str(path)!r}): the buffer is {problem}")

    def learn(
        self: SelfD3QL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "D3QL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfD3QL:
        if (
            self.decision_format is not None
            and self.env is not None
            and self._env_decision_format(self.env) is None
        ):
            # Per-slot transitions would land in a buffer of decisions and be learned with
            # decision durations (the model predicts by replaying decisions per slot).
            raise ValueError(
                "this model was trained on decisions (it has a decision_format) and its env "
                "is per slot: learn on the decision-level env it was trained on (e.g. "
                "envs.wrappers.make_decision_env or the zoo entry's DecisionWrapper); a "
                "per-slot env serves for predict and evaluation only"
            )
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


class _DecisionPolicy:
    """A model's decision-level ``predict`` (what the per-slot replay asks at each decision)."""

    def __init__(self, model: D3QL) -> None:
        self.model = model

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, None]:
        return self.model.predict_decision(observation, deterministic)


#: The attribute of a model's decision-level VecEnv that holds the observations it returned
#: last (by :meth:`VecEnv.reset` or :meth:`VecEnv.step_wait`).
LAST_OBSERVATIONS = "_d3ql_last_observations"


class _KeepingLastObservations:
    """A VecEnv's ``reset`` or ``step_wait`` (its class's) that also keeps the observations
    it returns in the env's :data:`LAST_OBSERVATIONS`. An instance attribute of the env: the
    env keeps its type, and pickles (the env with it) as any module-level object."""

    def __init__(self, env: VecEnv, method: str) -> None:
        self.env, self.method = env, method

    def __call__(self) -> Any:
        result = getattr(type(self.env), self.method)(self.env)
        setattr(self.env, LAST_OBSERVATIONS, result if self.method == "reset" else result[0])
        return result


def _keep_last_observations(env: VecEnv) -> None:
    """Make ``env`` keep the observations that its ``reset`` and ``step_wait`` return."""
    if LAST_OBSERVATIONS not in vars(env):  # (a VecEnvWrapper forwards getattr inwards)
        setattr(env, LAST_OBSERVATIONS, None)
        for method in ("reset", "step_wait"):
            setattr(env, method, _KeepingLastObservations(env, method))


def _concat_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Stack two observation batches (tensors, or dicts of tensors) along the batch axis."""
    if isinstance(first, dict):
        return {key: th.cat((first[key], second[key])) for key in first}  # type: ignore[index]
    return th.cat((first, second))

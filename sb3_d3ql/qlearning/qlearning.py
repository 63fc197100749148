"""Tabular Q-learning (the paper's Algorithm 1) as a Stable-Baselines3 algorithm.

The Q-table has one row per distinct observation met, keyed by the observation's bytes (in the
observation space's dtype), so it works for any environment with finitely many observations,
``Discrete`` or ``Box`` alike (the UAV env has ``L (E + 1) + 1`` of them). Each slot:

``Q(s, a) <- Q(s, a) + beta [r + gamma (1 - terminated) max_a' Q(s', a') - Q(s, a)]``

with an epsilon-greedy behaviour policy whose epsilon decays linearly (SB3's
:class:`~stable_baselines3.common.utils.LinearSchedule`) from 1 to 0.01. Truncations (time
limits) bootstrap from the final observation, as in SB3's DQN.

An observation never met reads as a row of ``initial_q`` (0 by default, as in Algorithm 1), so
the greedy action there is action 0 (ties go to the lowest index, as ``numpy.argmax``).
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.dqn import DQN

from sb3_d3ql.common.checks import check_number
from sb3_d3ql.common.saved_files import SavedFilesMixin

SelfQLearning = TypeVar("SelfQLearning", bound="QLearning")

#: Observation spaces with a fixed dtype and shape, whose observations can key a table.
_TABULAR_SPACES = (spaces.Discrete, spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)


class TabularQPolicy(BasePolicy):
    """A Q-table over observations: rows added as observations are met, greedy ``_predict``.

    The table (keys and Q-values) is the module's extra state, so ``state_dict()`` and SB3's
    ``save``/``load`` carry it as two tensors (``weights_only``-safe).

    :param observation_space: a ``Discrete``, ``Box``, ``MultiDiscrete`` or ``MultiBinary`` space.
    :param action_space: a ``Discrete`` space.
    :param initial_q: the Q-value of every action of an observation not met yet.
    :param max_entries: the most distinct observations the table holds, >= 1. Meeting one more
        raises ``ValueError``: a continuous observation (CartPole's) never repeats, so its table
        would grow without bound. The exact solver counts 266 250 UAV states at E = 1000.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        initial_q: float = 0.0,
        max_entries: int = 1_000_000,
    ) -> None:
        super().__init__(observation_space, action_space)
        if not isinstance(observation_space, _TABULAR_SPACES):
            raise ValueError(
                "observation_space must be Discrete, Box, MultiDiscrete or MultiBinary for a "
                f"Q-table, got {observation_space}"
            )
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"action_space must be Discrete, got {action_space}")
        if isinstance(max_entries, bool) or not isinstance(max_entries, (int, np.integer)):
            raise ValueError(f"max_entries must be an integer >= 1, got {max_entries!r}")
        if max_entries < 1:
            raise ValueError(f"max_entries must be an integer >= 1, got {max_entries}")
        self.initial_q = float(initial_q)
        self.max_entries = int(max_entries)
        self.n_actions = int(action_space.n)
        self._dtype = np.dtype(observation_space.dtype)
        self._obs_size = int(np.prod(observation_space.shape, dtype=np.int64))
        self._index: dict[bytes, int] = {}
        self._q = np.full((64, self.n_actions), self.initial_q)

    # ------------------------------------------------------------------ the table
    @property
    def n_entries(self) -> int:
        """Number of distinct observations in the table."""
        return len(self._index)

    @property
    def q_table(self) -> np.ndarray:
        """``(n_entries, n_actions)`` Q-values, rows in the order the observations were met."""
        return self._q[: self.n_entries]

    def keys(self, observation: np.ndarray) -> list[bytes]:
        """The table key of each observation of a batch ``(n, *obs_shape)``."""
        rows = np.ascontiguousarray(observation, dtype=self._dtype).reshape(-1, self._obs_size)
        return [row.tobytes() for row in rows]

    def row(self, key: bytes) -> int:
        """Row index of ``key``, adding a row of ``initial_q`` if it is new."""
        index = self._index.get(key)
        if index is None:
            index = len(self._index)
            if index >= self.max_entries:
                raise ValueError(
                    f"the Q-table holds max_entries={self.max_entries} distinct observations and "
                    f"met another, {np.frombuffer(key, dtype=self._dtype)}: a table needs "
                    "finitely many observations (a continuous Box never repeats); discretise "
                    "the observations or raise policy_kwargs max_entries"
                )
            if index == len(self._q):
                grown = np.full((2 * index, self.n_actions), self.initial_q)
                grown[:index] = self._q
                self._q = grown
            self._index[key] = index
        return index

    def values(self, key: bytes) -> np.ndarray:
        """Q-values ``(n_actions,)`` of ``key`` (a row of ``initial_q`` if not met; not a view)."""
        index = self._index.get(key)
        if index is None:
            return np.full(self.n_actions, self.initial_q)
        return self._q[index].copy()

    def q_values(self, observation: np.ndarray) -> np.ndarray:
        """Q-values ``(n, n_actions)`` of a batch of observations."""
        return np.stack([self.values(key) for key in self.keys(observation)])

    def greedy(self, key: bytes) -> int:
        """``argmax_a Q(key, a)``, lowest index on ties (action 0 for a key not met)."""
        index = self._index.get(key)
        return 0 if index is None else int(np.argmax(self._q[index]))

    def update(self, key: bytes, action: int, target: float, learning_rate: float) -> float:
        """``Q += learning_rate * (target - Q)`` at ``(key, action)``; returns the TD error."""
        index = self.row(key)  # may grow (replace) the array: index it afterwards
        q = self._q[index]
        td_error = target - q[action]
        q[action] += learning_rate * td_error
        return float(td_error)

    # ------------------------------------------------------------------ SB3 policy API
    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        obs = observation.cpu().numpy()  # type: ignore[union-attr]
        actions = [self.greedy(key) for key in self.keys(obs)]
        return th.as_tensor(actions, dtype=th.int64)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "initial_q": self.initial_q,
            "max_entries": self.max_entries,
        }

    def get_extra_state(self) -> dict[str, th.Tensor]:
        width = self._dtype.itemsize * self._obs_size
        keys = np.frombuffer(b"".join(self._index), dtype=np.uint8).reshape(-1, width)
        return {"keys": th.from_numpy(keys.copy()), "q_values": th.from_numpy(self.q_table.copy())}

    def set_extra_state(self, state: dict[str, th.Tensor]) -> None:
        keys = state["keys"].cpu().numpy()
        q_values = state["q_values"].cpu().numpy().astype(np.float64)
        width = self._dtype.itemsize * self._obs_size
        if (
            keys.ndim != 2
            or keys.shape[1] != width
            or q_values.shape
            != (
                len(keys),
                self.n_actions,
            )
        ):
            raise ValueError(
                f"Q-table state does not fit this policy: keys {keys.shape} (expected (n, "
                f"{width})), q_values {q_values.shape} (expected (n, {self.n_actions}))"
            )
        self._index = {row.tobytes(): i for i, row in enumerate(keys)}
        self._q = np.full((max(64, len(keys)), self.n_actions), self.initial_q)
        self._q[: len(keys)] = q_values


class QLearning(SavedFilesMixin, BaseAlgorithm):
    """Tabular Q-learning, the paper's Algorithm 1, with SB3's ``learn``/``predict``/``save``.

    :param policy: ``"TabularPolicy"`` (or the class :class:`TabularQPolicy`).
    :param env: the environment (finitely many observations), or its Gymnasium id.
    :param learning_rate: ``beta``, in (0, 1], or a schedule of the progress remaining (1 -> 0).
    :param gamma: the discount factor ``zeta``, in [0, 1].
    :param exploration_fraction: fraction of ``total_timesteps`` over which epsilon decays
        linearly from ``exploration_initial_eps`` to ``exploration_final_eps`` (the paper only
        says "decrease epsilon"; 0.5 is this implementation's choice).
    :param exploration_initial_eps: epsilon at the start (the paper: 1).
    :param exploration_final_eps: epsilon at the end (the paper: 0.01).
    :param stats_window_size: episodes averaged in the ``rollout/`` statistics.
    :param tensorboard_log: TensorBoard log directory (``None``: no TensorBoard).
    :param policy_kwargs: passed to the policy, e.g. ``{"initial_q": 0.0}``.
    :param verbose: 0 silent, 1 info, 2 debug.
    :param seed: seed of the exploration and the environment.
    :param device: kept for SB3 compatibility; the table lives in numpy.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"TabularPolicy": TabularQPolicy}
    saved_by_policy_module = TabularQPolicy.__module__
    policy: TabularQPolicy
    exploration_schedule: Schedule

    def __init__(
        self,
        policy: str | type[TabularQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 0.1,
        gamma: float = 0.9,
        exploration_fraction: float = 0.5,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.01,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Discrete,),
        )
        check_number("gamma", gamma, 0.0, 1.0)
        check_number("exploration_fraction", exploration_fraction, 0.0, 1.0, low_open=True)
        check_number("exploration_initial_eps", exploration_initial_eps, 0.0, 1.0)
        check_number("exploration_final_eps", exploration_final_eps, 0.0, 1.0)
        if not callable(learning_rate):
            check_number("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
        self.gamma = float(gamma)
        self.exploration_fraction = float(exploration_fraction)
        self.exploration_initial_eps = float(exploration_initial_eps)
        self.exploration_final_eps = float(exploration_final_eps)
        self.exploration_rate = self.exploration_initial_eps
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._check_per_step_env(self.env)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )

    @staticmethod
    def _check_per_step_env(env: Any) -> None:
        """``ValueError`` for a decision-level env (one with a ``decision_format``, such as
        ``envs.wrappers.DecisionWrapper``): Algorithm 1 bootstraps every step with ``gamma``,
        where a decision of ``k`` slots needs ``gamma ** k``."""
        if env is not None and env.has_attr("decision_format"):
            raise ValueError(
                "QLearning learns per-step transitions (Algorithm 1), and this env is "
                "decision-level (it has a decision_format): a decision of k slots would be "
                "discounted by gamma instead of gamma ** k. Use the per-slot env, or D3QL, "
                "which learns decisions as a semi-MDP"
            )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; a decision-level env is refused, before the model changes (see
        :meth:`_check_per_step_env`)."""
        wrapped = self._wrap_env(env, self.verbose)  # as SB3's set_env wraps it (idempotent)
        self._check_per_step_env(wrapped)
        super().set_env(wrapped, force_reset)

    # SB3's own implementations, which only use BaseAlgorithm attributes: epsilon-greedy
    # ``predict`` (DQN) and the ``time/`` and ``rollout/`` logs (off-policy algorithms).
    predict = DQN.predict
    dump_logs = OffPolicyAlgorithm.dump_logs

    def learn(
        self: SelfQLearning,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "QLearning",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfQLearning:
        """Run Algorithm 1 for ``total_timesteps`` slots (summed over the envs).

        :param log_interval: dump the logs every ``log_interval`` episodes.
        The other parameters are SB3's (:meth:`BaseAlgorithm.learn`).
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        callback.on_rollout_start()
        assert self.env is not None and self._last_obs is not None
        env, table = self.env, self.policy
        keys = table.keys(self._last_obs)  # type: ignore[arg-type]
        td_errors: list[float] = []
        while self.num_timesteps < total_timesteps:
            actions = np.array([self._behaviour_action(key) for key in keys])
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += env.num_envs
            learning_rate = self.lr_schedule(self._current_progress_remaining)
            new_keys = table.keys(new_obs)  # type: ignore[arg-type]
            for i, key in enumerate(keys):
                next_key, terminated = new_keys[i], False
                if dones[i]:
                    terminated = not infos[i].get("TimeLimit.truncated", False)
                    final = infos[i].get("terminal_observation")
                    if final is not None:
                        next_key = table.keys(final)[0]
                bootstrap = 0.0 if terminated else self.gamma * table.values(next_key).max()
                td_errors.append(
                    table.update(key, int(actions[i]), float(rewards[i]) + bootstrap, learning_rate)
                )
            self._n_updates += env.num_envs
            self._last_obs, keys = new_obs, new_keys
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
            self._update_info_buffer(infos, dones)
            callback.update_locals(locals())
            if not callback.on_step():
                break
            for done in dones:
                if done:
                    self._episode_num += 1
                    if log_interval is not None and self._episode_num % log_interval == 0:
                        self._record_train(learning_rate, td_errors)
                        td_errors = []
                        self.dump_logs()
        callback.on_rollout_end()
        callback.on_training_end()
        return self

    def _behaviour_action(self, key: bytes) -> int:
        """Epsilon-greedy: uniform with probability epsilon (the action space's seeded RNG)."""
        if self.action_space.np_random.random() < self.exploration_rate:
            return int(self.action_space.sample())
        return self.policy.greedy(key)

    def _record_train(self, learning_rate: float, td_errors: list[float]) -> None:
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("train/learning_rate", learning_rate)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/n_states", self.policy.n_entries)
        if td_errors:
            self.logger.record("train/td_error_abs", float(np.mean(np.abs(td_errors))))

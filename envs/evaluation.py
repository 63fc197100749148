"""The UAV metrics of the paper (Section V): per-slot averages over one long episode."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from envs.config import UAVConfig, as_config
from envs.uav_env import UAVDataCollectionEnv


class Policy(Protocol):
    """Anything with SB3's ``predict``: trained agents, baselines, the exact optimum."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


@dataclass(frozen=True)
class EvaluationResult:
    """Metrics of one evaluation. Rates are averaged over all slots, replenishing included.

    :param average_reward: eq. 5, reward per slot.
    :param throughput: packets collected per slot.
    :param energy_per_slot: energy units consumed per slot.
    :param voluntary_returns: number of returns the policy chose (action 0).
    :param forced_returns: number of returns forced by an empty battery.
    :param mean_energy_at_return: mean energy (units) at the start of a return, over all
        returns (forced ones count 0); ``nan`` without any return.
    :param n_slots: slots simulated per environment copy; :param n_envs: number of copies.
    :param seed: seed of copy 0 (copy ``i`` uses ``seed + i``).
    :param per_env: the result of each copy when ``n_envs > 1`` (else empty).
    """

    average_reward: float
    throughput: float
    energy_per_slot: float
    voluntary_returns: int
    forced_returns: int
    mean_energy_at_return: float
    n_slots: int
    n_envs: int = 1
    seed: int | None = None
    per_env: tuple[EvaluationResult, ...] = ()

    def as_dict(self) -> dict[str, float | int | None]:
        """The scalar metrics as a flat dict (for tables, CSV and loggers)."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "per_env"
        }


def check_policy(policy: Any, config: UAVConfig) -> None:
    """Refuse (``ValueError``) a policy that was not built for ``config``: its own
    ``check_config(config)`` if it has one (fixed speeds, the exact optimum), and an
    ``observation_space`` or ``action_space`` (an SB3 model has both) other than the env's,
    or an object without ``predict``."""
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(
            "policy must have SB3's predict(observation, state, episode_start, deterministic) "
            f"(a model, envs.fixed_speed_policies(), envs.solve(...).policy), got {policy!r}"
        )
    check = getattr(policy, "check_config", None)
    if callable(check):
        check(config)
    env = UAVDataCollectionEnv(config)
    for name in ("observation_space", "action_space"):
        space, env_space = getattr(policy, name, None), getattr(env, name)
        if isinstance(space, gym.Space) and space != env_space:
            raise ValueError(
                f"the policy was built for another env: its {name} is {space}, this env's "
                f"{env_space} (allow_return={config.allow_return})"
            )


def evaluate(
    policy: Policy,
    config_or_env: UAVConfig | str | gym.Env | None = None,
    n_slots: int = 100_000,
    seed: int | None = 0,
    n_envs: int = 1,
    deterministic: bool = True,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
) -> EvaluationResult:
    """Run ``policy`` for ``n_slots`` slots of one continuing episode and report the metrics.

    The episode starts at ``s = 0``, ``e = E`` and is never cut by a time limit (a passed env
    is unwrapped). With ``n_envs > 1`` that many copies run in lockstep, copy ``i`` seeded
    ``seed + i``, with one batched ``predict`` call per slot; copy ``i`` gives exactly the
    numbers of a single-copy evaluation with seed ``seed + i``.

    :param policy: an object with SB3's ``predict(obs, state, episode_start, deterministic)``;
        it receives observations of shape ``(n_envs, 3)``. A policy not built for the scenario
        is refused (:func:`check_policy`; e.g. a model without the return action on an env
        with it).
    :param config_or_env: a :class:`UAVConfig`, a scenario name, a UAV env, or ``None``
        (``M_S``).
    :param n_slots: slots per copy (>= 1).
    :param seed: seed of the packet arrivals of copy 0.
    :param n_envs: number of independent copies (>= 1).
    :param on_step: called after each slot of each copy as ``on_step(i, info)``, ``i`` the
        copy's index and ``info`` the env's info dict of that slot (position, energy, returns:
        :class:`~envs.uav_env.UAVDataCollectionEnv`), e.g. to log where the returns start.
    """
    if not isinstance(n_slots, (int, np.integer)) or n_slots < 1:
        raise ValueError(f"n_slots must be an integer >= 1, got {n_slots!r}")
    if not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    config = _config_of(config_or_env)
    check_policy(policy, config)
    envs = [UAVDataCollectionEnv(config) for _ in range(n_envs)]
    seeds = [None if seed is None else seed + i for i in range(n_envs)]
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    totals = np.zeros((n_envs, 6))  # reward, packets, energy, voluntary, forced, e at return
    state, episode_start = None, np.ones(n_envs, dtype=bool)
    for _ in range(n_slots):
        actions, state = policy.predict(obs, state, episode_start, deterministic)
        actions = np.asarray(actions).reshape(n_envs)
        episode_start[:] = False
        for i, env in enumerate(envs):
            obs[i], reward, _, _, info = env.step(actions[i])
            row = totals[i]
            row[0] += reward
            row[1] += info["packets"]
            row[2] += info["energy_used"]
            if info["voluntary_return"] or info["forced_return"]:
                row[3] += info["voluntary_return"]
                row[4] += info["forced_return"]
                row[5] += info["energy_at_return"]
            if on_step is not None:
                on_step(i, info)
    per_env = tuple(_result(row[None], n_slots, s) for row, s in zip(totals, seeds, strict=True))
    result = _result(totals, n_slots, seeds[0])
    if n_envs == 1:
        return result
    return dataclasses.replace(result, per_env=per_env)


def _result(totals: np.ndarray, n_slots: int, seed: int | None) -> EvaluationResult:
    reward, packets, energy, voluntary, forced, energy_at_return = totals.sum(axis=0)
    slots = n_slots * len(totals)
    returns = voluntary + forced
    return EvaluationResult(
        average_reward=float(reward / slots),
        throughput=float(packets / slots),
        energy_per_slot=float(energy / slots),
        voluntary_returns=int(voluntary),
        forced_returns=int(forced),
        mean_energy_at_return=float(energy_at_return / returns) if returns else float("nan"),
        n_slots=n_slots,
        n_envs=len(totals),
        seed=seed,
    )


def _config_of(config_or_env: UAVConfig | str | gym.Env | None) -> UAVConfig:
    if config_or_env is None or isinstance(config_or_env, (UAVConfig, str)):
        return as_config(config_or_env)
    env = getattr(config_or_env, "unwrapped", None)
    if isinstance(env, UAVDataCollectionEnv):
        return env.config
    raise ValueError(
        "config_or_env must be a UAVConfig, a scenario name, a UAVDataCollectionEnv "
        f"(possibly wrapped) or None, got {type(config_or_env).__name__}"
    )

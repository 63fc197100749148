"""One run of the evaluation: algorithm name -> train (if a learner) + evaluate.

A :class:`RunSpec` names one point of an experiment's grid (experiment, setting, algorithm,
seed, budgets); :func:`execute` runs it and returns a JSON-serialisable record: the
``envs.evaluate`` metrics of the final policy (per-slot averages over one long episode), the
learning curve (Fig. 6a) and the energy trace (Fig. 6b) when asked for, and the wall time.

:data:`ALGORITHMS` is the algorithm table: the fixed speeds, the exact optima of
``envs.solve`` (average reward, without return, discounted), Q-learning, D3QL, D3QL-NoRA and
D3QL-TL, each under its CSV ``algorithm`` name; :func:`get_algorithm` looks a name up.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import envs
from envs import UAVConfig, UAVDataCollectionEnv, evaluate, fixed_speed_policies, solve
from envs.solver import build_transition_table, policy_gain
from sb3_d3ql import D3QL, LearningCurveCallback, QLearning
from sb3_d3ql.experiments.presets import sweep_config
from sb3_d3ql.experiments.transfer import d3ql_tl_callback

#: Seeds of the evaluation episodes are offset from the training seeds.
EVAL_SEED_OFFSET = 10_000
#: Per-slot D3QL hyperparameters of the committed results (docs/results): the paper's learning
#: rate 1e-4 and epsilon 1 -> 0.01, with the per-slot ``zoo_configs/d3ql.yml`` entry of the
#: time (gamma 0.99, target update 1 000, ...). Pinned here because that zoo entry has since
#: become the semi-MDP setting, which needs its own env wrapper.
PER_SLOT_D3QL_HYPERPARAMETERS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "gamma": 0.99,
    "batch_size": 64,
    "buffer_size": 100_000,
    "learning_starts": 1_000,
    "exploration_fraction": 0.3,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.01,
    "target_update_interval": 1_000,
    "train_freq": 4,
    "gradient_steps": 1,
    "double_q": True,
    "policy_kwargs": {"net_arch": [64, 64], "dueling_aggregation": "mean"},
}
#: Paper Section V-A: Q-learning with learning rate 0.1 and gamma 0.9.
PAPER_Q_LEARNING_HYPERPARAMETERS: dict[str, Any] = {"gamma": 0.9, "learning_rate": 0.1}


@dataclass(frozen=True)
class RunSpec:
    """One point of a grid; everything that changes the result is part of :attr:`key`.

    :param experiment: ``"convergence"``, ``"policy"``, a sweep name or ``"discount"``.
    :param algorithm: a key of :data:`ALGORITHMS`.
    :param seed: training seed (the evaluation episode uses ``seed + EVAL_SEED_OFFSET``).
    :param sweep: the swept parameter (``"t_b"``, ``"v_r"``, ``"p3"``, ``"E"``) or ``None``
        (``M_S``).
    :param value: the swept value (or, for ``"discount"``, the discount factor).
    :param budget: training steps (slots) of a learner; 0 for the fixed speeds and the solver.
    :param eval_slots: slots of the final ``envs.evaluate`` episode.
    :param curve_points: evaluations along the learning curve (0: none).
    :param curve_eval_slots: slots of each learning-curve evaluation.
    :param trace_slots: slots of the recorded energy trace (0: none).
    :param hyperparameters: overrides of the learner's hyperparameters, as sorted items.
    """

    experiment: str
    algorithm: str
    seed: int = 0
    sweep: str | None = None
    value: float | None = None
    budget: int = 0
    eval_slots: int = 50_000
    curve_points: int = 0
    curve_eval_slots: int = 0
    trace_slots: int = 0
    hyperparameters: tuple[tuple[str, Any], ...] = ()

    @property
    def setting(self) -> str:
        """Human-readable setting, e.g. ``"M_S"``, ``"t_b=5"``, ``"gamma=0.9"``."""
        if self.sweep is not None:
            return f"{self.sweep}={self.value:g}"
        if self.value is not None:
            return f"gamma={self.value:g}"
        return "M_S"

    @property
    def key(self) -> str:
        """Stable identity of the run (storage and file name safe)."""
        parts = [self.experiment, self.setting, self.algorithm, f"seed{self.seed}"]
        parts += [f"steps{self.budget}", f"eval{self.eval_slots}"]
        if self.curve_points:
            parts.append(f"curve{self.curve_points}x{self.curve_eval_slots}")
        if self.trace_slots:
            parts.append(f"trace{self.trace_slots}")
        if self.hyperparameters:
            parts.append("hp" + ",".join(f"{k}={v}" for k, v in self.hyperparameters))
        return "|".join(parts)

    def config(self) -> UAVConfig:
        """The scenario of this run (``M_S`` or a sweep point)."""
        if self.sweep is None:
            return UAVConfig.source()
        return sweep_config(self.sweep, float(self.value))


@dataclass(frozen=True)
class Algorithm:
    """An entry of the algorithm table.

    :param name: key (CSV ``algorithm`` column); :param label: legend label.
    :param run: ``run(spec) -> (policy, config evaluated on, extra metrics, curve)``.
    :param learner: whether it trains (spends ``budget``).
    """

    name: str
    label: str
    run: Callable[[RunSpec], tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]]
    learner: bool = False


# ---------------------------------------------------------------------- non-learners
def _fixed(level: str) -> Callable[[RunSpec], Any]:
    def run(spec: RunSpec) -> tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]:
        config = spec.config()
        policy = fixed_speed_policies(config)[level]
        extra = {}
        if spec.experiment == "discount":  # the exact reference of that comparison
            actions = np.full((config.loop_length, config.E + 1), policy.action, dtype=np.int64)
            extra["exact_gain"] = float(policy_gain(build_transition_table(config), actions))
        return policy, config, extra, []

    return run


def _optimum(criterion: str, allow_return: bool = True) -> Callable[[RunSpec], Any]:
    def run(spec: RunSpec) -> tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]:
        config = spec.config().replace(allow_return=allow_return)
        gamma = None
        if criterion == "discounted":
            gamma = 0.9 if spec.value is None or spec.sweep is not None else float(spec.value)
        result = solve(config, criterion=criterion, gamma=gamma)
        # Exact average reward per slot of the policy from (0, E) (eq. 5, whatever criterion).
        gain = result.gain if criterion == "average" else result.policy_gain()
        extra = {"exact_gain": float(gain)}
        return result.policy, config, extra, []

    return run


# ---------------------------------------------------------------------- learners
def _train_env(config: UAVConfig, seed: int) -> gym.Env:
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(gym.wrappers.TimeLimit(UAVDataCollectionEnv(config), envs.MAX_EPISODE_STEPS))
    env.reset(seed=seed)
    return env


def _curve_callback(spec: RunSpec, config: UAVConfig) -> Any:
    """``LearningCurveCallback`` with ``spec.curve_points`` evaluations (step 0 included)."""
    if spec.curve_points < 1:
        return None
    every = max(1, spec.budget // max(1, spec.curve_points - 1))
    return LearningCurveCallback(
        config, eval_freq=every, n_slots=spec.curve_eval_slots, seed=spec.seed + EVAL_SEED_OFFSET
    )


def _curve(callback: Any) -> list[list[float]]:
    if callback is None:
        return []
    return [
        [int(s), float(r.average_reward)]
        for s, r in zip(callback.steps, callback.results, strict=True)
    ]


def _learn(model: Any, spec: RunSpec, config: UAVConfig, *callbacks: Any) -> list[list[float]]:
    curve = _curve_callback(spec, config)
    chain = [c for c in (*callbacks, curve) if c is not None]
    model.learn(spec.budget, callback=chain or None)
    return _curve(curve)


def d3ql_kwargs(spec: RunSpec) -> dict[str, Any]:
    """D3QL hyperparameters: :data:`PER_SLOT_D3QL_HYPERPARAMETERS`, then the spec's."""
    return {**PER_SLOT_D3QL_HYPERPARAMETERS, **dict(spec.hyperparameters)}


def _d3ql(allow_return: bool) -> Callable[[RunSpec], Any]:
    def run(spec: RunSpec) -> tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]:
        config = spec.config().replace(allow_return=allow_return)
        kwargs = d3ql_kwargs(spec)
        model = D3QL("MlpPolicy", _train_env(config, spec.seed), seed=spec.seed, **kwargs)
        return model, config, {"hyperparameters": repr(kwargs)}, _learn(model, spec, config)

    return run


def _q_learning(spec: RunSpec) -> tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]:
    config = spec.config()
    kwargs = {**PAPER_Q_LEARNING_HYPERPARAMETERS, **dict(spec.hyperparameters)}
    model = QLearning("TabularPolicy", _train_env(config, spec.seed), seed=spec.seed, **kwargs)
    return model, config, {"hyperparameters": repr(kwargs)}, _learn(model, spec, config)


def _d3ql_tl(spec: RunSpec) -> tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]:
    """D3QL-TL as in the paper's Section V-B: experience transfer of the experiences that a
    D3QL gathered near the station while learning the same MDP (``budget`` steps) into a new
    D3QL, which then learns for ``budget`` steps (the curve is the new learner's)."""
    config = spec.config()
    kwargs = d3ql_kwargs(spec)
    source = D3QL("MlpPolicy", _train_env(config, spec.seed), seed=spec.seed, **kwargs)
    source.learn(spec.budget)
    target_seed = spec.seed + 1
    model = D3QL("MlpPolicy", _train_env(config, target_seed), seed=target_seed, **kwargs)
    transfer = d3ql_tl_callback([source], config, seed=target_seed)
    extra = {"source_steps": spec.budget, "hyperparameters": repr(kwargs)}
    return model, config, extra, _learn(model, spec, config, transfer)


#: The algorithm table (CSV ``algorithm`` names). Add an entry to plug in a new algorithm.
ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm("lowest", "lowest speed", _fixed("lowest")),
        Algorithm("middle", "middle speed", _fixed("middle")),
        Algorithm("highest", "highest speed", _fixed("highest")),
        Algorithm("optimum", "exact optimum (average reward)", _optimum("average")),
        Algorithm(
            "optimum_nora",
            "exact optimum without return (NoRA)",
            _optimum("average", allow_return=False),
        ),
        Algorithm(
            "optimum_discounted", "exact optimum (discounted, gamma)", _optimum("discounted")
        ),
        Algorithm("q_learning", "Q-learning", _q_learning, learner=True),
        Algorithm("d3ql", "D3QL", _d3ql(True), learner=True),
        Algorithm("d3ql_nora", "D3QL-NoRA", _d3ql(False), learner=True),
        Algorithm("d3ql_tl", "D3QL-TL", _d3ql_tl, learner=True),
    )
}
FIXED_SPEEDS = ("lowest", "middle", "highest")
LEARNERS = ("q_learning", "d3ql", "d3ql_nora", "d3ql_tl")


def get_algorithm(name: str) -> Algorithm:
    """The table entry ``name``; ``ValueError`` naming the accepted ones otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; accepted: {sorted(ALGORITHMS)}") from None


# ---------------------------------------------------------------------- one run
def policy_trace(policy: Any, config: UAVConfig, n_slots: int, seed: int) -> list[dict[str, Any]]:
    """The first ``n_slots`` slots of ``policy`` from ``s = 0, e = E`` (Fig. 6b).

    One dict per slot: ``slot``, ``position`` (m), ``zone`` (0-based, -1 while away),
    ``energy`` (units at the start of the slot, -1 while away), ``action``, ``speed`` (m/slot,
    0 for a return or idle slot), ``reward``, ``voluntary_return``, ``forced_return``.
    """
    env = UAVDataCollectionEnv(config)
    obs, _ = env.reset(seed=seed)
    first_speed = int(config.allow_return)
    rows = []
    for slot in range(n_slots):
        s, e, slots_left = env.state
        action = int(np.asarray(policy.predict(obs[None], deterministic=True)[0]).reshape(-1)[0])
        obs, reward, _, _, info = env.step(action)
        away = slots_left > 0
        flying = not away and e > 0 and action >= first_speed
        rows.append(
            {
                "slot": slot,
                "position": int(s),
                "zone": -1 if away else int(config.model.zone[s]),
                "energy": -1 if away else int(e),
                "action": action,
                "speed": int(config.speeds[action - first_speed]) if flying else 0,
                "reward": float(reward),
                "voluntary_return": bool(info["voluntary_return"]),
                "forced_return": bool(info["forced_return"]),
            }
        )
    return rows


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run ``spec``: train (learners), evaluate with ``envs.evaluate``, return the record.

    The record holds the spec's fields, ``setting``, ``key``, the metrics of
    :meth:`envs.EvaluationResult.as_dict` (plus algorithm extras such as ``exact_gain``),
    ``wall_time_s``, ``curve`` (``[[step, average_reward], ...]``) and ``trace``.
    """
    algorithm = get_algorithm(spec.algorithm)
    start = time.perf_counter()
    policy, config, extra, curve = algorithm.run(spec)
    result = evaluate(policy, config, n_slots=spec.eval_slots, seed=spec.seed + EVAL_SEED_OFFSET)
    trace = policy_trace(policy, config, spec.trace_slots, spec.seed) if spec.trace_slots else []
    metrics = {k: v for k, v in result.as_dict().items() if k not in ("n_envs", "seed", "n_slots")}
    metrics.update(extra)
    return {
        "key": spec.key,
        "experiment": spec.experiment,
        "setting": spec.setting,
        "sweep": spec.sweep,
        "value": spec.value,
        "algorithm": spec.algorithm,
        "seed": spec.seed,
        "budget": spec.budget,
        "eval_slots": spec.eval_slots,
        **{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()},
        "wall_time_s": time.perf_counter() - start,
        "curve": curve,
        "trace": trace,
    }

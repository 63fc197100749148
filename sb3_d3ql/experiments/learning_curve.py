"""Learning curves: the greedy policy's UAV metrics every ``eval_freq`` steps of training.

Each evaluation runs :func:`envs.evaluate` (one continuing episode of ``n_slots`` slots, per-slot
averages, the metric of the paper's convergence figures) on the model's greedy policy, records
the metrics under ``eval/`` in the SB3 logger (``eval/average_reward``, ``eval/throughput``,
``eval/energy_per_slot``, ...) and rewrites the CSV file atomically.
"""

from __future__ import annotations

import csv
import io
import os
import pathlib
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from envs import EvaluationResult, UAVConfig, evaluate
from envs.config import as_config
from sb3_d3ql.common.callbacks import step_slots
from sb3_d3ql.common.files import atomic_write_bytes
from sb3_d3ql.transfer.metrics import LearningCurve

#: Metrics logged under ``eval/`` (fields of :class:`envs.EvaluationResult`).
LOGGED_METRICS = (
    "average_reward",
    "throughput",
    "energy_per_slot",
    "voluntary_returns",
    "forced_returns",
    "mean_energy_at_return",
)


#: What ``eval_freq`` counts.
UNITS = ("steps", "slots")


class LearningCurveCallback(BaseCallback):
    """Evaluate the greedy policy every ``eval_freq`` environment steps and keep the curve.

    :param eval_config_or_env: what to evaluate on: a :class:`envs.UAVConfig`, a scenario
        name (``"M_T1"``) or a UAV env (as :func:`envs.evaluate` accepts).
    :param eval_freq: training steps (``model.num_timesteps``) between evaluations (>= 1), or
        time slots with ``unit="slots"``.
    :param n_slots: slots per evaluation (>= 1).
    :param seed: seed of every evaluation (the same packet arrivals each time, so points
        differ only by the policy).
    :param n_envs: copies evaluated in lockstep (see :func:`envs.evaluate`).
    :param eval_at_start: also evaluate at step 0, when training starts (after the callbacks
        placed before this one in a ``CallbackList``, e.g. a ``TransferCallback``).
    :param log_path: CSV file (columns ``timesteps`` and the metrics), rewritten atomically
        after every evaluation; ``None`` keeps the curve in memory only.
    :param unit: what ``eval_freq`` counts: ``"steps"`` (model steps) or ``"slots"`` (time slots,
        ``info["slots"]`` per step of a decision-level env, 1 per step otherwise; summed over
        the envs). The training slots at each evaluation are kept in ``slots`` either way.
    :param verbose: 1 prints each evaluation.

    ``steps``, ``results`` (one :class:`envs.EvaluationResult` each) and :attr:`curve`.
    """

    def __init__(
        self,
        eval_config_or_env: UAVConfig | str | gym.Env,
        eval_freq: int,
        n_slots: int = 10_000,
        seed: int | None = 0,
        n_envs: int = 1,
        eval_at_start: bool = True,
        log_path: str | os.PathLike | None = None,
        unit: str = "steps",
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if unit not in UNITS:
            raise ValueError(f"unit must be one of {UNITS}, got {unit!r}")
        for name, value in (("eval_freq", eval_freq), ("n_slots", n_slots), ("n_envs", n_envs)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if log_path is not None and pathlib.Path(log_path).suffix != ".csv":
            raise ValueError(f"log_path must end in '.csv', got {str(log_path)!r}")
        if not isinstance(eval_config_or_env, gym.Env):
            try:  # a bad scenario fails here, not at the first evaluation
                as_config(eval_config_or_env)
            except ValueError as error:
                raise ValueError(f"eval_config_or_env: {error}") from None
        self.eval_config_or_env = eval_config_or_env
        self.eval_freq = int(eval_freq)
        self.n_slots = int(n_slots)
        self.seed = seed
        self.n_envs = int(n_envs)
        self.eval_at_start = eval_at_start
        self.log_path = None if log_path is None else pathlib.Path(log_path)
        self.unit = unit
        self.steps: list[int] = []
        self.slots: list[int] = []
        self._slots = 0
        self.results: list[EvaluationResult] = []
        self._next_eval = 0

    @property
    def curve(self) -> LearningCurve:
        """The average reward per slot against the training step."""
        return LearningCurve(
            np.array(self.steps), np.array([r.average_reward for r in self.results])
        )

    def _count(self) -> int:
        return self._slots if self.unit == "slots" else self.num_timesteps

    def _on_training_start(self) -> None:
        self._next_eval = self._count() + self.eval_freq
        if self.eval_at_start:
            self._evaluate()

    def _on_step(self) -> bool:
        self._slots += step_slots(self.locals.get("infos", ()))
        if self._count() >= self._next_eval:
            self._evaluate()
            while self._next_eval <= self._count():
                self._next_eval += self.eval_freq
        return True

    def _evaluate(self) -> None:
        result = evaluate(
            self.model,
            self.eval_config_or_env,
            n_slots=self.n_slots,
            seed=self.seed,
            n_envs=self.n_envs,
        )
        self.steps.append(int(self.num_timesteps))
        self.slots.append(self._slots)
        self.results.append(result)
        for name in LOGGED_METRICS:
            self.logger.record(f"eval/{name}", getattr(result, name))
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if self.log_path is not None:
            atomic_write_bytes(self.log_path, self.to_csv().encode())
        if self.verbose:
            print(f"step {self.num_timesteps}: average reward/slot {result.average_reward:.4f}")

    def to_csv(self) -> str:
        """The curve as CSV text: ``timesteps`` and every scalar metric."""
        out = io.StringIO()
        rows: list[dict[str, Any]] = [
            {"timesteps": step, "slots": slots, **result.as_dict()}
            for step, slots, result in zip(self.steps, self.slots, self.results, strict=True)
        ]
        first = ("timesteps", "slots")
        fields = [*first, *[k for k in (rows[0] if rows else {}) if k not in first]]
        writer = csv.DictWriter(out, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
        return out.getvalue()

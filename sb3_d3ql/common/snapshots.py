"""Keep the best of a learner's snapshots, by a score of its own greedy policy.

:class:`KeepBestSnapshot` scores the greedy policy every ``every_slots`` training slots and,
when training ends, puts back the policy (online and target networks) and the reward rate of
the best-scored snapshot, so that the model ``learn`` returns (and rl-zoo3 saves) is that one.
The score is any function of the model, for example a greedy evaluation in a separate copy of
the env: it must not touch the training env or the global random state, or the training
trajectory changes. The snapshots are scored, never trained on: with a score that leaves the
training alone, the last snapshot is exactly the model a run without this callback ends with.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_d3ql.common.callbacks import step_slots
from sb3_d3ql.common.checks import as_count


class KeepBestSnapshot(BaseCallback):
    """Score the greedy policy every ``every_slots`` training slots (``info["slots"]`` per
    decision, summed over the envs; at the first step past each multiple) and at the end of
    training; put back the best snapshot when training ends.

    Only a strictly higher score replaces the kept snapshot, so a tie keeps the earlier one.
    The optimizer's state is left as it is (a later ``learn`` continues from the kept
    networks with the last moments). Each score is logged as ``snapshot/score``, the best so
    far as ``snapshot/best_score``.

    :param every_slots: training slots between two scores (>= 1).
    :param score: ``score(model) -> float``, higher is better; ``None``: :meth:`score` (a
        subclass's).
    """

    def __init__(
        self,
        every_slots: int,
        score: Callable[[BaseAlgorithm], float] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.every_slots = as_count("every_slots", every_slots)
        self._score = score
        self._on_training_start()

    def score(self, model: BaseAlgorithm) -> float:
        """The score of ``model``'s greedy policy (higher is better)."""
        if self._score is None:
            raise NotImplementedError("give score= or override KeepBestSnapshot.score")
        return float(self._score(model))

    def _on_training_start(self) -> None:
        #: ``(training slots, score)`` of every scored snapshot of the last ``learn``.
        self.scores: list[tuple[int, float]] = []
        self.best_score = -math.inf
        #: Training slots of the kept snapshot (``None`` before the first score).
        self.best_slots: int | None = None
        self._best: dict[str, Any] | None = None
        self._slots, self._next = 0, self.every_slots
        # (training slots, gradient updates) of the last scored snapshot
        self._taken: tuple[int, Any] | None = None

    def _on_step(self) -> bool:
        self._slots += step_slots(self.locals.get("infos", ()))
        if self._slots >= self._next:
            self._take()
            self._next = (self._slots // self.every_slots + 1) * self.every_slots
        return True

    def _on_training_end(self) -> None:
        if self._slots > 0 and self._taken != self._version():
            # the last snapshot is a candidate too (a score at the last step came before that
            # step's gradient updates)
            self._take()
        if self._best is not None:
            self.model.policy.load_state_dict(self._best["policy"])
            if "average_reward" in self._best:
                self.model.average_reward = self._best["average_reward"]

    def _version(self) -> tuple[int, Any]:
        """Training slots and gradient updates (SB3's ``_n_updates``) of the model now."""
        return self._slots, getattr(self.model, "_n_updates", None)

    def _take(self) -> None:
        self._taken = self._version()
        value = self.score(self.model)
        if not math.isfinite(value):
            raise ValueError(f"the snapshot score must be a finite number, got {value!r}")
        self.scores.append((self._slots, value))
        if value > self.best_score:
            self.best_score, self.best_slots = value, self._slots
            self._best = {"policy": copy.deepcopy(self.model.policy.state_dict())}
            if hasattr(self.model, "average_reward"):
                self._best["average_reward"] = self.model.average_reward
        self.logger.record("snapshot/score", value)
        self.logger.record("snapshot/best_score", self.best_score)
        if self.verbose >= 1:
            print(
                f"snapshot at {self._slots} slots: score {value:.4f} (best {self.best_score:.4f})"
            )

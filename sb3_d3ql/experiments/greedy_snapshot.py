"""Keep the best snapshot of a UAV learner by a greedy evaluation in its own setting."""

from __future__ import annotations

from stable_baselines3.common.base_class import BaseAlgorithm

from envs import evaluate
from sb3_d3ql.common.checks import as_count
from sb3_d3ql.common.snapshots import KeepBestSnapshot

#: Arrival seed of the snapshot evaluations by default: one episode for every snapshot (the
#: scores are paired), apart from the seeds the experiments score final models with
#: (``runners.EVAL_SEED_OFFSET + seed``, 10 000 and up; ``benchmarks/screen.py``, 1 000 and up).
SNAPSHOT_SEED = 5_000_000


class GreedyEvaluationSnapshot(KeepBestSnapshot):
    """:class:`~sb3_d3ql.common.snapshots.KeepBestSnapshot` scored by the greedy policy's
    average reward per slot over ``n_slots`` slots from ``s = 0, e = E`` of the training env's
    own setting (:func:`envs.evaluate`, a separate env: the training env and its random state
    are untouched). The evaluation slots are extra env interaction (:attr:`evaluation_slots`),
    not in the training budget. No exact solve is read.

    With rl-zoo3, in the entry: ``callback: [..., {sb3_d3ql.experiments.greedy_snapshot.
    GreedyEvaluationSnapshot: {every_slots: 10000, n_slots: 10000}}]``.

    :param every_slots: training slots between two evaluations (>= 1).
    :param n_slots: slots of each evaluation (>= 1).
    :param seed: arrival seed of every evaluation.
    """

    def __init__(
        self,
        every_slots: int = 10_000,
        n_slots: int = 10_000,
        seed: int = SNAPSHOT_SEED,
        verbose: int = 0,
    ) -> None:
        super().__init__(every_slots, verbose=verbose)
        self.n_slots, self.seed = as_count("n_slots", n_slots), seed

    @property
    def evaluation_slots(self) -> int:
        """Slots of the evaluations of the last ``learn`` (outside its training budget)."""
        return self.n_slots * len(self.scores)

    def score(self, model: BaseAlgorithm) -> float:
        config = self.training_env.get_attr("config")[0]
        return evaluate(model, config, n_slots=self.n_slots, seed=self.seed).average_reward

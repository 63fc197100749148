"""Keeping the best snapshot: ``KeepBestSnapshot`` and its UAV evaluation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch as th

import envs
from envs.wrappers import make_decision_env
from sb3_d3ql import D3QL
from sb3_d3ql.common.snapshots import KeepBestSnapshot
from sb3_d3ql.experiments.greedy_snapshot import GreedyEvaluationSnapshot


def _model(seed: int = 0) -> D3QL:
    return D3QL(
        "MlpPolicy",
        make_decision_env("M_S"),
        learning_starts=50,
        buffer_size=2_000,
        gradient_steps=1,
        seed=seed,
    )


def _parameters(model: D3QL) -> list[th.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


def _equal(a: list[th.Tensor], b: list[th.Tensor]) -> bool:
    return all(th.equal(x, y) for x, y in zip(a, b, strict=True))


def test_the_best_scored_snapshot_is_put_back_and_a_later_tie_does_not_replace_it():
    model = _model()
    seen: list[list[th.Tensor]] = []
    scores = itertools.chain([1.0, 3.0, 2.0, 3.0], itertools.repeat(0.0))

    def score(m: D3QL) -> float:
        seen.append(_parameters(m))
        return next(scores)

    callback = KeepBestSnapshot(every_slots=500, score=score)
    model.learn(400, callback=callback)
    assert len(callback.scores) >= 5
    assert [s for _, s in callback.scores[:4]] == [1.0, 3.0, 2.0, 3.0]
    # the snapshots differ (training went on between them), the second is the one kept
    assert not _equal(seen[1], seen[-1])
    assert _equal(_parameters(model), seen[1])
    assert callback.best_slots == callback.scores[1][0]
    # one score at the first step past each 500 training slots, and one at the end
    slots = [s for s, _ in callback.scores]
    assert [s // 500 for s in slots[:-1]] == list(range(1, len(slots)))


def test_scoring_snapshots_leaves_the_training_as_it_was():
    plain = _model(seed=3).learn(300)
    callback = GreedyEvaluationSnapshot(every_slots=400, n_slots=300)
    scored = _model(seed=3)
    # the last snapshot scoring highest: the model is the last one, as without the callback
    callback.score = lambda m: float(len(callback.scores))  # type: ignore[method-assign]
    scored.learn(300, callback=callback)
    assert len(callback.scores) >= 3
    assert _equal(_parameters(scored), _parameters(plain))
    size = plain.replay_buffer.size()
    assert np.array_equal(
        scored.replay_buffer.observations[:size], plain.replay_buffer.observations[:size]
    )


def test_a_score_at_the_last_step_is_not_the_model_training_ends_with():
    # A score at every step: the last one comes before that step's gradient update, so the
    # model after it is scored too, and (scoring highest) kept.
    plain = _model(seed=2).learn(120)
    callback = KeepBestSnapshot(every_slots=1, score=lambda m: float(len(callback.scores)))
    scored = _model(seed=2).learn(120, callback=callback)
    assert callback.scores[-1][0] == callback.scores[-2][0]  # the same slots, one more update
    assert _equal(_parameters(scored), _parameters(plain))


def test_the_uav_snapshot_score_is_the_greedy_evaluation_of_the_kept_model():
    plain = _model(seed=1).learn(300)
    model = _model(seed=1)  # (construction seeds the global random state)
    callback = GreedyEvaluationSnapshot(every_slots=300, n_slots=500, seed=7)
    model.learn(300, callback=callback)
    assert len(callback.scores) >= 3 and callback.evaluation_slots == 500 * len(callback.scores)
    # the evaluations do not disturb the training: the replay is the run's without them
    size = plain.replay_buffer.size()
    assert np.array_equal(
        model.replay_buffer.observations[:size], plain.replay_buffer.observations[:size]
    )
    again = envs.evaluate(model, "M_S", n_slots=500, seed=7).average_reward
    assert again == callback.best_score == max(s for _, s in callback.scores)


@pytest.mark.parametrize("every_slots", [0, -5, 1.5, True, "10"])
def test_a_snapshot_interval_that_is_not_a_positive_integer_is_refused(every_slots):
    with pytest.raises(ValueError, match="every_slots must be an integer >= 1"):
        KeepBestSnapshot(every_slots=every_slots, score=lambda m: 0.0)


def test_the_uav_snapshot_refuses_an_evaluation_length_below_one_slot():
    with pytest.raises(ValueError, match="n_slots must be an integer >= 1"):
        GreedyEvaluationSnapshot(n_slots=0)

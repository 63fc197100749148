"""The one rule for claims: the 95% interval of the paired per-seed difference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_d3ql.experiments.verdicts import interval, paired_differences, t_quantile, verdict


def test_the_interval_is_students_t_of_the_mean():
    found = interval([0.1, 0.3, 0.2, 0.4, 0.0])
    half = 2.776 * np.std([0.1, 0.3, 0.2, 0.4, 0.0], ddof=1) / math.sqrt(5)
    assert found.mean == pytest.approx(0.2) and found.n == 5
    assert (found.low, found.high) == pytest.approx((0.2 - half, 0.2 + half))
    assert t_quantile(4) == pytest.approx(2.776) and t_quantile(100) == pytest.approx(1.96)
    assert math.isnan(interval([0.5]).low)


@pytest.mark.parametrize(
    ("differences", "direction", "expected"),
    [
        ([0.05, 0.06, 0.04, 0.05, 0.07], "greater", "holds"),
        ([0.05, 0.06, 0.04, 0.05, 0.07], "less", "does not reproduce"),
        ([-0.05, -0.06, -0.04], "less", "holds"),
        ([-0.037, 0.045, 0.01, -0.02, 0.03], "greater", "inconclusive"),  # a tie
        ([0.05], "greater", "inconclusive"),  # one seed is no evidence
    ],
)
def test_verdicts_follow_the_interval(differences, direction, expected):
    assert verdict(differences, direction) == expected


def test_a_claim_beyond_the_optimum_does_not_reproduce_whatever_the_seeds():
    assert verdict([0.1, 0.2, 0.3], "greater", possible=False) == "does not reproduce"


def test_differences_pair_seeds_and_levels():
    learner = {10: 0.96, 11: 0.95, 12: 0.97}
    assert paired_differences(learner, {11: 0.90, 12: 0.93, 13: 0.5}) == pytest.approx([0.05, 0.04])
    assert paired_differences(learner, 0.95) == pytest.approx([0.01, 0.0, 0.02])
    with pytest.raises(ValueError, match="share no seed"):
        paired_differences(learner, {1: 0.5})
    with pytest.raises(ValueError, match="direction must be one of"):
        verdict([0.1, 0.2], "above")

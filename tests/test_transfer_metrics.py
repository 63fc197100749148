"""TL metrics (Taylor & Stone 2009) on synthetic learning curves with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_d3ql import LearningCurve, asymptotic_gain, jump_start, time_to_threshold
from sb3_d3ql.transfer import steps_to_threshold

STEPS = np.arange(0, 1001, 100)  # 11 evaluations


def _ramp(start, end, reach_at):
    """A curve rising linearly from ``start`` to ``end`` at step ``reach_at``, flat after."""
    return LearningCurve(STEPS, start + (end - start) * np.minimum(STEPS / reach_at, 1.0))


def test_jump_start_and_asymptotic_gain_known_values():
    base = _ramp(0.2, 0.4, 1000)  # 0.2 at step 0, 0.4 at the end
    tl = _ramp(0.5, 0.6, 500)
    js = jump_start(tl, base)
    assert (js.transfer, js.baseline) == pytest.approx((0.5, 0.2))
    assert js.absolute == pytest.approx(0.3) and js.percent == pytest.approx(150.0)
    ag = asymptotic_gain(tl, base)
    assert ag.absolute == pytest.approx(0.2) and ag.percent == pytest.approx(50.0)
    # Windows average the first / last evaluations: base last 3 = 0.36, 0.38, 0.40.
    ag3 = asymptotic_gain(tl, base, window=3)
    assert ag3.baseline == pytest.approx(0.38) and ag3.transfer == pytest.approx(0.6)
    js2 = jump_start(tl, base, window=2)
    assert js2.baseline == pytest.approx(0.21) and js2.transfer == pytest.approx(0.51)


def test_percentages_use_the_magnitude_of_a_negative_baseline():
    base = LearningCurve([0, 1], [-0.5, -0.2])
    tl = LearningCurve([0, 1], [0.5, -0.1])
    assert jump_start(tl, base).percent == pytest.approx(200.0)  # +1.0 over |-0.5|
    assert asymptotic_gain(tl, base).percent == pytest.approx(50.0)
    worse = jump_start(LearningCurve([0], [-1.0]), LearningCurve([0], [-0.5]))
    assert worse.absolute == pytest.approx(-0.5) and worse.percent == pytest.approx(-100.0)
    assert math.isnan(jump_start(tl, LearningCurve([0, 1], [0.0, 0.0])).percent)


def test_time_to_threshold_known_values():
    base = _ramp(0.0, 1.0, 800)  # reaches 0.5 at step 400
    tl = _ramp(0.0, 1.0, 200)  # reaches 0.5 at step 100
    assert steps_to_threshold(base, 0.5) == 400 and steps_to_threshold(tl, 0.5) == 100
    tt = time_to_threshold(tl, base, 0.5)
    assert (tt.transfer, tt.baseline, tt.absolute) == (100.0, 400.0, 300.0)
    assert tt.percent == pytest.approx(75.0)
    # Tuples (steps, values) are accepted too; slower transfer saves negative time.
    slow = time_to_threshold((base.steps, base.values), (tl.steps, tl.values), 0.5)
    assert slow.absolute == -300.0 and slow.percent == pytest.approx(-300.0)


def test_time_to_threshold_when_a_curve_never_reaches_it():
    base, tl = _ramp(0.0, 0.4, 500), _ramp(0.0, 1.0, 500)
    tt = time_to_threshold(tl, base, 0.9)
    assert math.isinf(tt.baseline) and tt.transfer == 500 and tt.absolute == math.inf
    assert math.isnan(tt.percent)
    never = time_to_threshold(base, base, 0.9)
    assert math.isnan(never.absolute) and math.isinf(never.transfer)
    lost = time_to_threshold(base, tl, 0.9)
    assert lost.absolute == -math.inf


def test_bad_inputs():
    with pytest.raises(ValueError, match="as many steps as values"):
        LearningCurve([0, 1], [0.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        LearningCurve([1, 0], [0.0, 0.0])
    with pytest.raises(ValueError, match="window"):
        jump_start(_ramp(0, 1, 10), _ramp(0, 1, 10), window=0)
    with pytest.raises(ValueError, match="threshold"):
        time_to_threshold(_ramp(0, 1, 10), _ramp(0, 1, 10), math.nan)


def test_mean_over_seeds():
    a, b = LearningCurve([0, 10], [0.0, 1.0]), LearningCurve([0, 10], [1.0, 3.0])
    np.testing.assert_allclose(LearningCurve.mean([a, b]).values, [0.5, 2.0])
    with pytest.raises(ValueError, match="different steps"):
        LearningCurve.mean([a, LearningCurve([0, 20], [0.0, 1.0])])

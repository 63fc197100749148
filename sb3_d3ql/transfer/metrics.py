"""Transfer-learning metrics (Taylor & Stone, 2009, as used in the paper's Section V-B).

Each compares a learning curve *with* transfer to one *without* (the baseline). A curve is a
:class:`LearningCurve` (or a ``(steps, values)`` pair): evaluation steps (environment steps of
the target) and the performance measured there (the paper: average reward per slot).

- :func:`jump_start`: initial performance, mean of the first ``window`` evaluations;
- :func:`asymptotic_gain`: final performance, mean of the last ``window`` evaluations;
- :func:`time_to_threshold`: the first step at which a curve reaches ``threshold``.

Each returns a :class:`TransferGain`: both sides, the absolute difference and the
percentage. For performance: ``absolute = transfer - baseline``,
``percent = 100 * absolute / |baseline|`` (the paper's "x % greater than D3QL"). For time:
``absolute = baseline - transfer`` (steps saved), ``percent = 100 * absolute / baseline``.
Undefined percentages (zero baseline, a curve that never reaches the threshold) are ``nan``;
a transfer curve reaching the threshold when the baseline never does saves ``inf`` steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LearningCurve:
    """Performance measured at evaluation steps.

    :param steps: environment steps of the target at each evaluation, shape ``(k,)``,
        non-decreasing.
    :param values: performance at those steps (average reward per slot), shape ``(k,)``.
    """

    steps: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        steps = np.asarray(self.steps, dtype=np.float64).reshape(-1)
        values = np.asarray(self.values, dtype=np.float64).reshape(-1)
        if len(steps) != len(values) or len(steps) == 0:
            raise ValueError(
                f"a learning curve needs as many steps as values (>= 1), got {len(steps)} "
                f"steps and {len(values)} values"
            )
        if np.any(np.diff(steps) < 0):
            raise ValueError("learning curve steps must be non-decreasing")
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "values", values)

    @classmethod
    def mean(cls, curves: list[LearningCurve]) -> LearningCurve:
        """Pointwise mean of curves evaluated at the same steps (e.g. over seeds)."""
        if not curves:
            raise ValueError("LearningCurve.mean needs at least one curve")
        n = min(len(c.steps) for c in curves)
        if any(not np.array_equal(c.steps[:n], curves[0].steps[:n]) for c in curves):
            raise ValueError("LearningCurve.mean: curves were evaluated at different steps")
        return cls(curves[0].steps[:n], np.mean([c.values[:n] for c in curves], axis=0))


CurveLike = LearningCurve | tuple


@dataclass(frozen=True)
class TransferGain:
    """One TL metric: the value with and without transfer, their difference and percentage."""

    transfer: float
    baseline: float
    absolute: float
    percent: float


def _curve(curve: CurveLike) -> LearningCurve:
    if isinstance(curve, LearningCurve):
        return curve
    steps, values = curve
    return LearningCurve(steps, values)


def _check_window(window: int) -> None:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")


def _performance_gain(transfer: float, baseline: float) -> TransferGain:
    absolute = transfer - baseline
    percent = 100.0 * absolute / abs(baseline) if baseline != 0 else math.nan
    return TransferGain(float(transfer), float(baseline), float(absolute), float(percent))


def jump_start(transfer: CurveLike, baseline: CurveLike, window: int = 1) -> TransferGain:
    """Initial-performance improvement: mean of the first ``window`` evaluations of each."""
    _check_window(window)
    t, b = _curve(transfer), _curve(baseline)
    return _performance_gain(t.values[:window].mean(), b.values[:window].mean())


def asymptotic_gain(transfer: CurveLike, baseline: CurveLike, window: int = 1) -> TransferGain:
    """Final-performance improvement: mean of the last ``window`` evaluations of each."""
    _check_window(window)
    t, b = _curve(transfer), _curve(baseline)
    return _performance_gain(t.values[-window:].mean(), b.values[-window:].mean())


def steps_to_threshold(curve: CurveLike, threshold: float) -> float:
    """The first evaluation step at which ``curve`` reaches ``threshold`` (``inf`` if never)."""
    c = _curve(curve)
    reached = np.flatnonzero(c.values >= threshold)
    return float(c.steps[reached[0]]) if len(reached) else math.inf


def time_to_threshold(transfer: CurveLike, baseline: CurveLike, threshold: float) -> TransferGain:
    """Steps saved by transfer in reaching ``threshold`` (performance units)."""
    if not np.isfinite(threshold):
        raise ValueError(f"threshold must be a finite number, got {threshold!r}")
    t = steps_to_threshold(transfer, threshold)
    b = steps_to_threshold(baseline, threshold)
    if math.isinf(b):
        absolute = math.inf if math.isfinite(t) else math.nan
        percent = math.nan
    elif math.isinf(t):
        absolute, percent = -math.inf, math.nan
    else:
        absolute = b - t
        percent = 100.0 * absolute / b if b > 0 else math.nan
    return TransferGain(t, b, absolute, percent)

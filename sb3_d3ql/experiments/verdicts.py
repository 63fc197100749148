"""One rule for every claim of the paper: a 95% interval of the per-seed paired difference.

A claim compares a learner with a baseline (or with a level, such as "within 5% of the
optimum": the ratio against 0.95) over the same seeds. Its verdict, :func:`verdict`:

- ``"holds"``: the two-sided 95% t-interval of the mean paired difference excludes 0 in the
  claimed direction;
- ``"does not reproduce"``: the interval excludes 0 the other way, or the claimed value is
  outside what the exact optimum allows (``possible=False``);
- ``"inconclusive"``: otherwise (the interval contains 0, or fewer than 2 seeds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: 0.975 quantiles of Student's t with 1..30 degrees of freedom (two-sided 95% intervals).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip

#: The claimed directions of a difference (``learner - baseline``).
DIRECTIONS = ("greater", "less")
VERDICTS = ("holds", "does not reproduce", "inconclusive")


def t_quantile(dof: int | Sequence[int] | np.ndarray) -> np.ndarray:
    """The 0.975 quantile of Student's t per entry of ``dof`` (>= 1; 1.96 beyond 30)."""
    dof = np.asarray(dof, dtype=np.int64)
    table = np.array(_T975)
    return np.where(dof > 30, 1.96, table[np.clip(dof, 1, 30) - 1])


@dataclass(frozen=True)
class Interval:
    """Mean of ``n`` values and its two-sided 95% t-interval ``[low, high]`` (``nan`` bounds
    for ``n < 2``)."""

    n: int
    mean: float
    low: float
    high: float

    def __str__(self) -> str:
        if self.n < 2:
            return f"{self.mean:+.3f} (n={self.n})"
        return f"{self.mean:+.3f} [{self.low:+.3f}, {self.high:+.3f}] (n={self.n})"


def signed(found: Interval, digits: int = 3) -> str:
    """``"+0.304 [+0.240, +0.368]"``: the signed mean and its interval (the mean alone for
    ``n < 2``), to ``digits`` decimals."""
    text = f"{found.mean:+.{digits}f}"
    if found.n > 1:
        text += f" [{found.low:+.{digits}f}, {found.high:+.{digits}f}]"
    return text


def interval(values: Sequence[float]) -> Interval:
    """The mean of ``values`` with its 95% t-interval."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"values must be a non-empty sequence of finite numbers, got {values!r}")
    mean = float(x.mean())
    if x.size < 2:
        return Interval(int(x.size), mean, math.nan, math.nan)
    half = float(t_quantile(x.size - 1)) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return Interval(int(x.size), mean, mean - half, mean + half)


def paired_differences(
    learner: Mapping[int, float], baseline: Mapping[int, float] | float
) -> list[float]:
    """``learner[seed] - baseline[seed]`` over the seeds both have (sorted), or
    ``learner[seed] - baseline`` for a level; ``ValueError`` when no seed is shared."""
    if isinstance(baseline, Mapping):
        seeds = sorted(set(learner) & set(baseline))
        if not seeds:
            raise ValueError(
                f"learner and baseline share no seed: {sorted(learner)} vs {sorted(baseline)}"
            )
        return [float(learner[s]) - float(baseline[s]) for s in seeds]
    return [float(learner[s]) - float(baseline) for s in sorted(learner)]


def verdict(differences: Sequence[float], direction: str, possible: bool = True) -> str:
    """The verdict of a claim that ``differences`` (learner - baseline, one per seed) are
    ``direction`` (``"greater"`` or ``"less"``) than 0; see the module docstring.

    :param possible: ``False`` when the claimed value exceeds what the exact optimum allows
        (the claim cannot hold in this model, whatever the seeds).
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    if not possible:
        return "does not reproduce"
    found = interval(differences)
    if found.n < 2:
        return "inconclusive"
    sign = 1.0 if direction == "greater" else -1.0
    low, high = sorted((sign * found.low, sign * found.high))
    if low > 0:
        return "holds"
    if high < 0:
        return "does not reproduce"
    return "inconclusive"

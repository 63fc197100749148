"""Weighted random actions for epsilon-greedy exploration, e.g. to draw the return less often.

SB3's DQN explores with ``self.action_space.sample()`` (during ``learning_starts`` and with
probability ``exploration_rate`` afterwards): uniform over the actions. On the UAV env a random
return is the costliest draw there is (a replenishment of up to ~180 slots far from the
station, and eq. 4's floor penalty); :class:`WeightedDiscrete` is a ``Discrete`` space whose
``sample()`` draws with given weights, so the same exploration code draws it less often.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces


class WeightedDiscrete(spaces.Discrete):
    """``Discrete(n)`` whose ``sample()`` draws action ``i`` with probability ``weights[i]``.

    It equals ``Discrete(n)`` for every other purpose (``contains``, ``==``, shape), so SB3's
    checks of a loaded model against an env's space still hold.

    :param n: number of actions; :param weights: ``n`` non-negative relative weights, not all 0.
    """

    def __init__(self, n: int, weights: Sequence[float], seed: int | None = None, start: int = 0):
        super().__init__(n, seed=seed, start=start)
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (int(n),) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError(
                f"exploration weights must be {int(n)} finite non-negative numbers, not all 0, "
                f"got {list(weights)!r}"
            )
        self.weights = tuple(float(x) for x in w)
        self._probability = (w / w.sum()).astype(np.float64)

    def sample(self, mask: Any = None, probability: Any = None) -> np.int64:
        """A weighted draw (``mask`` or ``probability``, if given, take precedence)."""
        if mask is None and probability is None:
            probability = self._probability
        return super().sample(mask=mask, probability=probability)

    def __repr__(self) -> str:
        return f"WeightedDiscrete({self.n}, weights={list(self.weights)})"

"""Which experiences to transfer: selectors (paper Section V-A).

A selector decides which experiences are *eligible* (:meth:`ExperienceSelector.mask`);
:func:`select_experiences` then draws ``n_experiences`` of them uniformly without replacement
(seeded) and returns their indices in the source's time order.

- :class:`UniformSelector`: every experience is eligible (plain uniform sampling);
- :class:`PredicateSelector`: any user rule, a vectorised predicate on the experiences;
- any object with the same ``mask`` and ``describe`` methods, e.g. the UAV domain's
  :class:`envs.selection.NearStationSelector` (the paper's choice: experiences gathered near
  the charging station).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sb3_d3ql.transfer.transitions import Experiences

#: A vectorised predicate: experiences -> bool mask of shape ``(n,)``.
Predicate = Callable[[Experiences], np.ndarray]


class ExperienceSelector:
    """Base selector: :meth:`mask` marks the eligible experiences (all by default)."""

    def mask(self, experiences: Experiences) -> np.ndarray:
        """Bool array ``(n,)``: ``True`` for the experiences that may be transferred."""
        return np.ones(len(experiences), dtype=bool)

    def describe(self) -> str:
        """A short description for error messages and tables."""
        return type(self).__name__


class UniformSelector(ExperienceSelector):
    """Every experience is eligible; the choice among them is uniform (seeded)."""

    def describe(self) -> str:
        return "uniform"


@dataclass(frozen=True)
class PredicateSelector(ExperienceSelector):
    """Experiences for which ``predicate(experiences)`` (a bool array ``(n,)``) is ``True``."""

    predicate: Predicate
    name: str = "predicate"

    def mask(self, experiences: Experiences) -> np.ndarray:
        mask = np.asarray(self.predicate(experiences))
        if mask.shape != (len(experiences),) or mask.dtype != bool:
            raise ValueError(
                f"selector predicate must return a bool array of shape ({len(experiences)},), "
                f"got {mask.dtype} {mask.shape}"
            )
        return mask

    def describe(self) -> str:
        return self.name


def as_selector(selector: ExperienceSelector | Predicate | None) -> ExperienceSelector:
    """``None`` -> :class:`UniformSelector`; a callable -> :class:`PredicateSelector`; an
    :class:`ExperienceSelector`, or any object with its ``mask`` and ``describe`` methods, as is."""
    if selector is None:
        return UniformSelector()
    if isinstance(selector, ExperienceSelector) or (
        callable(getattr(selector, "mask", None)) and callable(getattr(selector, "describe", None))
    ):
        return selector
    if callable(selector):
        return PredicateSelector(selector, name=getattr(selector, "__name__", "predicate"))
    raise ValueError(
        f"selector must be an ExperienceSelector, a predicate (Experiences -> bool array) or "
        f"None, got {type(selector).__name__}"
    )


def select_experiences(
    experiences: Experiences,
    n_experiences: int | None = None,
    selector: ExperienceSelector | Predicate | None = None,
    seed: int | None = 0,
) -> np.ndarray:
    """Indices of ``n_experiences`` eligible experiences, drawn uniformly, in time order.

    :param experiences: the candidates.
    :param n_experiences: how many (integer >= 1), or ``None`` for every eligible one.
    :param selector: see :func:`as_selector`.
    :param seed: seed of the uniform draw (``None``: fresh entropy).
    :raises ValueError: if no experience is eligible, or fewer than ``n_experiences`` are.
    """
    selector = as_selector(selector)
    if n_experiences is not None and (
        isinstance(n_experiences, bool)
        or not isinstance(n_experiences, (int, np.integer))
        or n_experiences < 1
    ):
        raise ValueError(f"n_experiences must be an integer >= 1 or None, got {n_experiences!r}")
    eligible = np.flatnonzero(selector.mask(experiences))
    if len(eligible) == 0:
        raise ValueError(
            f"the selection ({selector.describe()}) leaves no experience out of "
            f"{len(experiences)}: nothing to transfer"
        )
    if n_experiences is None:
        return eligible
    if n_experiences > len(eligible):
        raise ValueError(
            f"n_experiences={n_experiences} but only {len(eligible)} experiences (of "
            f"{len(experiences)}) pass the selection ({selector.describe()}); "
            f"accepted: 1..{len(eligible)}"
        )
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(eligible, size=n_experiences, replace=False))

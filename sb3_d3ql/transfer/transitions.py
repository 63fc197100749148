"""The :class:`Experiences` container: ``n`` transitions ``<s, a, r, s'>`` with their flags.

The data type shared by :mod:`sb3_d3ql.transfer.experiences` (loading and the ``.npz``
export, which re-exports :class:`Experiences` and :data:`FIELDS`) and
:mod:`sb3_d3ql.transfer.selection` (choosing among them). It lives in its own module so that
both can import it and the dependency goes one way: experiences -> selection -> transitions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

#: The arrays of an experience file, in order.
FIELDS = ("observations", "actions", "rewards", "next_observations", "dones", "timeouts")


@dataclass(frozen=True)
class Experiences:
    """``n`` transitions, one row each (time order of the source).

    :param observations: ``s``, shape ``(n, *obs_shape)``.
    :param actions: ``a``, shape ``(n, *action_shape)`` (``(n,)`` for ``Discrete``).
    :param rewards: ``r``, shape ``(n,)``.
    :param next_observations: ``s'``, shape ``(n, *obs_shape)``.
    :param dones: ``(n,)`` bool, the episode ended after the transition.
    :param timeouts: ``(n,)`` bool, it ended by a time limit (``s'`` is not terminal).
    :param observation_space: the source's observation space, when known (else ``None``).
    :param action_space: the source's action space, when known (else ``None``).
    :param slots: ``(n,)`` int, slots each transition lasted (semi-MDP decisions of
        :class:`envs.wrappers.DecisionWrapper`, stored by
        :class:`~sb3_d3ql.common.buffers.SemiMDPReplayBuffer`); ``None``: one step each.
    :param decision_format: how the source's steps were decisions (its learner's
        ``decision_format``); ``None``: per-step experiences.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    dones: np.ndarray
    timeouts: np.ndarray
    observation_space: spaces.Space | None = field(default=None, compare=False)
    action_space: spaces.Space | None = field(default=None, compare=False)
    slots: np.ndarray | None = field(default=None, compare=False)
    decision_format: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        n = len(self.observations)
        for name in FIELDS:
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"Experiences.{name} has {len(getattr(self, name))} rows, "
                    f"observations has {n}: every field needs one row per experience"
                )
        if self.next_observations.shape != self.observations.shape:
            raise ValueError(
                f"Experiences.next_observations has shape {self.next_observations.shape}, "
                f"observations {self.observations.shape}: they must match"
            )
        for name in ("rewards", "dones", "timeouts"):
            if getattr(self, name).ndim != 1:
                raise ValueError(
                    f"Experiences.{name} must have shape (n,), got {getattr(self, name).shape}"
                )

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        """Shape of one observation."""
        return tuple(self.observations.shape[1:])

    def subset(self, indices: np.ndarray) -> Experiences:
        """The experiences at ``indices`` (integer array), in that order."""
        return Experiences(
            *(getattr(self, name)[indices] for name in FIELDS),
            observation_space=self.observation_space,
            action_space=self.action_space,
            slots=None if self.slots is None else self.slots[indices],
            decision_format=self.decision_format,
        )

    @classmethod
    def concatenate(cls, parts: Sequence[Experiences]) -> Experiences:
        """All experiences of ``parts``, in order (observation shapes must agree)."""
        if not parts:
            raise ValueError("experiences: an empty list of experience sources")
        shapes = {p.observation_shape for p in parts}
        if len(shapes) > 1:
            raise ValueError(f"experiences: sources with different observation shapes {shapes}")
        known = {}
        for side in ("observation_space", "action_space"):
            values = [getattr(p, side) for p in parts if getattr(p, side) is not None]
            if any(v != values[0] for v in values[1:]):
                raise ValueError(f"experiences: sources with different {side}s {values}")
            known[side] = values[0] if len(values) == len(parts) else None
        formats = [p.decision_format for p in parts]
        if any(f != formats[0] for f in formats[1:]):
            raise ValueError(f"experiences: sources with different decision formats {formats}")
        slots = None
        if any(p.slots is not None for p in parts):
            slots = np.concatenate(
                [np.ones(len(p), np.int64) if p.slots is None else p.slots for p in parts]
            )
        return cls(
            *(np.concatenate([getattr(p, name) for p in parts]) for name in FIELDS),
            **known,
            slots=slots,
            decision_format=formats[0],
        )

"""Temporally extended decisions for the UAV env: a semi-MDP view of the per-slot MDP.

:class:`DecisionWrapper` turns one agent decision into one or more slots of the per-slot MDP:

- a speed decision is held for ``hold`` slots (fewer if the battery runs out);
- a return decision, and a forced return at an empty battery, span the whole replenishment,
  so the next observation is the resumed working state ``(x, y, 1)``, never the aliased
  ``(-1, -1, -1)`` whose true value depends on a countdown the agent cannot see.

Each step's ``info["slots"]`` says how many slots it took; the reward is the sum of the slots'
rewards discounted within the decision by ``gamma`` (``gamma=1``: plain sum). Learn with
:class:`sb3_d3ql.semi_mdp.SemiMDPReplayBuffer`, which bootstraps with ``gamma ** slots``, so the
learner optimises exactly the per-slot discounted criterion. The policy is still scored in the
per-slot MDP: with ``hold=1`` the learned Q-network acts per slot as it is; with ``hold > 1``
:class:`HoldPolicy` repeats each decision for ``hold`` slots in the per-slot env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.uav_env import UAVDataCollectionEnv

#: ``info`` keys summed over the slots of a decision.
SUMMED_KEYS = ("packets", "energy_used")
#: ``info`` keys that are true if they were true in any slot of a decision.
ANY_KEYS = ("voluntary_return", "forced_return")


class DecisionWrapper(gym.Wrapper):
    """Hold speeds for ``hold`` slots and make each replenishment part of one decision.

    :param env: a UAV env (possibly wrapped, e.g. by ``gym.make``'s time limit; a truncation
        inside a decision ends it).
    :param hold: slots a speed decision lasts (>= 1).
    :param gamma: per-slot discount applied to rewards inside a decision, in (0, 1].
    """

    def __init__(self, env: gym.Env, hold: int = 1, gamma: float = 1.0) -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, UAVDataCollectionEnv):
            raise ValueError(
                f"DecisionWrapper needs a UAVDataCollectionEnv, got {type(env.unwrapped).__name__}"
            )
        if not isinstance(hold, (int, np.integer)) or hold < 1:
            raise ValueError(f"hold must be an integer >= 1 slot, got {hold!r}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.hold = int(hold)
        self.gamma = float(gamma)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run one decision: ``hold`` slots of a speed, or a whole return and replenishment."""
        uav: UAVDataCollectionEnv = self.env.unwrapped
        total, discount, slots = 0.0, 1.0, 0
        sums = dict.fromkeys(SUMMED_KEYS, 0)
        flags = dict.fromkeys(ANY_KEYS, False)
        while True:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += discount * reward
            discount *= self.gamma
            slots += 1
            for key in SUMMED_KEYS:
                sums[key] += info[key]
            for key in ANY_KEYS:
                flags[key] = flags[key] or info[key]
            if terminated or truncated:
                break
            if uav.replenishing:
                continue  # idle through the replacement: it belongs to this decision
            if flags["voluntary_return"] or flags["forced_return"] or slots >= self.hold:
                break
        info = {**info, **sums, **flags, "slots": slots}
        return obs, total, terminated, truncated, info


class HoldPolicy:
    """Run a policy trained with :class:`DecisionWrapper` (``hold`` slots) in the per-slot env.

    A new decision is asked of ``policy`` when the previous one has run ``hold`` slots, or when
    the UAV is back from a replenishment; the slot counter is carried in ``predict``'s ``state``.

    :param policy: anything with SB3's ``predict``; :param hold: as in the wrapper.
    """

    def __init__(self, policy: Any, hold: int) -> None:
        if not isinstance(hold, (int, np.integer)) or hold < 1:
            raise ValueError(f"hold must be an integer >= 1 slot, got {hold!r}")
        self.policy = policy
        self.hold = int(hold)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, np.ndarray] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Actions for a batch ``(n, 3)``; ``state`` = (last actions, slots they have run)."""
        observation = np.asarray(observation).reshape(-1, 3)
        n = len(observation)
        if state is None:
            last, age = np.zeros(n, dtype=np.int64), np.full(n, self.hold)
        else:
            last, age = (x.copy() for x in state)
        if episode_start is not None:
            age[np.asarray(episode_start, dtype=bool)] = self.hold
        replenishing = (observation == -1).all(axis=1)
        age[replenishing] = self.hold  # a new decision once back on the loop
        new = ~replenishing & (age >= self.hold)
        if new.any():
            actions, _ = self.policy.predict(observation[new], deterministic=deterministic)
            last[new] = np.asarray(actions).reshape(-1)
            age[new] = 0
        age[~replenishing] += 1
        return last.copy(), (last, age)

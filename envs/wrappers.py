"""Temporally extended decisions for the UAV env: a semi-MDP view of the per-slot MDP.

:class:`DecisionWrapper` turns one agent decision into one or more slots of the per-slot MDP:

- a speed decision is held for ``hold`` slots, or, with ``segment``, until the UAV has flown
  ``segment`` metres (fewer if the battery runs out). With a segment that every speed divides
  (15 m for speeds 1, 3, 5), decisions fall on a fixed grid of positions that contains the
  station and the zone boundaries;
- a return decision, and a forced return at an empty battery, span the whole replenishment,
  so the next observation is the resumed working state ``(x, y, 1)``, never the aliased
  ``(-1, -1, -1)`` whose true value depends on a countdown the agent cannot see.

Each step's ``info["slots"]`` says how many slots it took and ``info["slot_reward_sum"]`` the
plain sum of their rewards; the reward returned is the sum of the slots' rewards (less
``reward_offset`` each) discounted within the decision by ``gamma`` (``gamma=1``: plain sum).
Learn with ``D3QL(..., semi_mdp=True)`` (:class:`sb3_d3ql.semi_mdp.SemiMDPReplayBuffer`), which
bootstraps with ``gamma ** slots``, so the learner optimises the per-slot discounted criterion
over the policies that decide this way.
The policy is still scored in the per-slot MDP: :class:`HoldPolicy` replays each decision for
its slots in the per-slot env (with ``hold=1`` and no segment, the Q-network acts per slot as
it is).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.config import UAVConfig
from envs.uav_env import UAVDataCollectionEnv

#: ``info`` keys summed over the slots of a decision.
SUMMED_KEYS = ("packets", "energy_used")
#: ``info`` keys that are true if they were true in any slot of a decision.
ANY_KEYS = ("voluntary_return", "forced_return")


def _check_duration(hold: Any, segment: Any) -> tuple[int, int | None]:
    if not isinstance(hold, (int, np.integer)) or hold < 1:
        raise ValueError(f"hold must be an integer >= 1 slot, got {hold!r}")
    if segment is not None:
        if not isinstance(segment, (int, np.integer)) or segment < 1:
            raise ValueError(f"segment must be None or an integer >= 1 metre, got {segment!r}")
        if hold != 1:
            raise ValueError(f"give hold (slots) or segment (metres), not both: {hold}, {segment}")
        segment = int(segment)
    return int(hold), segment


class DecisionWrapper(gym.Wrapper):
    """Hold speeds for ``hold`` slots (or ``segment`` metres); one decision per replenishment.

    :param env: a UAV env (possibly wrapped, e.g. by ``gym.make``'s time limit; a truncation
        inside a decision ends it).
    :param hold: slots a speed decision lasts (>= 1).
    :param segment: metres a speed decision lasts (>= 1), instead of ``hold``.
    :param gamma: per-slot discount applied to rewards inside a decision, in (0, 1].
    :param reward_offset: a constant subtracted from every slot's reward, replenishing slots
        included (reward centering). In the continuing task every policy loses the same
        ``offset / (1 - gamma)``, so the optimal policy is unchanged, while the Q-values the
        network must fit shrink from about ``0.6 / (1 - gamma)`` to their differences.
    """

    def __init__(
        self,
        env: gym.Env,
        hold: int = 1,
        segment: int | None = None,
        gamma: float = 1.0,
        reward_offset: float = 0.0,
    ) -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, UAVDataCollectionEnv):
            raise ValueError(
                f"DecisionWrapper needs a UAVDataCollectionEnv, got {type(env.unwrapped).__name__}"
            )
        self.hold, self.segment = _check_duration(hold, segment)
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        if not np.isfinite(reward_offset):
            raise ValueError(f"reward_offset must be a finite number, got {reward_offset!r}")
        self.reward_offset = float(reward_offset)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run one decision: a held speed, or a whole return and replenishment."""
        uav: UAVDataCollectionEnv = self.env.unwrapped
        total, discount, slots, metres, raw, energy_at_return = 0.0, 1.0, 0, 0, 0.0, -1
        sums = dict.fromkeys(SUMMED_KEYS, 0)
        flags = dict.fromkeys(ANY_KEYS, False)
        while True:
            s_before = uav.state[0]
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += discount * (reward - self.reward_offset)
            raw += reward
            if info["energy_at_return"] >= 0:
                energy_at_return = info["energy_at_return"]
            discount *= self.gamma
            slots += 1
            metres += (info["position"] - s_before) % uav.model.L if info["energy_used"] else 0
            for key in SUMMED_KEYS:
                sums[key] += info[key]
            for key in ANY_KEYS:
                flags[key] = flags[key] or info[key]
            if terminated or truncated:
                break
            if uav.replenishing:
                continue  # idle through the replacement: it belongs to this decision
            if flags["voluntary_return"] or flags["forced_return"]:
                break
            if (metres >= self.segment) if self.segment else (slots >= self.hold):
                break
        info = {
            **info,
            **sums,
            **flags,
            "energy_at_return": energy_at_return,
            "slots": slots,
            "slot_reward_sum": raw,
        }
        return obs, total, terminated, truncated, info


class HoldPolicy:
    """Run a policy trained with :class:`DecisionWrapper` in the per-slot env.

    A new decision is asked of ``policy`` when the previous one has run ``hold`` slots (or
    flown ``segment`` metres), or when the UAV is back from a replenishment; the progress of
    the current decision is carried in ``predict``'s ``state``.

    :param policy: anything with SB3's ``predict``; :param hold, segment: as in the wrapper.
    :param config: the scenario (its speeds measure a segment); needed with ``segment``.
    """

    def __init__(
        self,
        policy: Any,
        hold: int = 1,
        segment: int | None = None,
        config: UAVConfig | None = None,
    ) -> None:
        self.policy = policy
        self.hold, self.segment = _check_duration(hold, segment)
        config = config or UAVConfig()
        # Metres flown per slot by each action (the return action flies none).
        self._metres = np.array([0] * int(config.allow_return) + list(config.speeds))

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, np.ndarray] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Actions for a batch ``(n, 3)``; ``state`` = (current actions, their progress)."""
        observation = np.asarray(observation).reshape(-1, 3)
        n = len(observation)
        limit = self.segment or self.hold
        if state is None:
            last, progress = np.zeros(n, dtype=np.int64), np.full(n, limit)
        else:
            last, progress = (x.copy() for x in state)
        if episode_start is not None:
            progress[np.asarray(episode_start, dtype=bool)] = limit
        working = ~(observation == -1).all(axis=1)
        progress[~working] = limit  # a new decision once back on the loop
        new = working & (progress >= limit)
        if new.any():
            actions, _ = self.policy.predict(observation[new], deterministic=deterministic)
            last[new] = np.asarray(actions).reshape(-1)
            progress[new] = 0
        progress[working] += self._metres[last[working]] if self.segment else 1
        return last.copy(), (last, progress)

"""Temporally extended decisions for the UAV env: a semi-MDP view of the per-slot MDP.

:class:`DecisionWrapper` turns one agent decision into one or more slots of the per-slot MDP:

- a speed decision is held for ``hold`` slots, or, with ``segment``, until the UAV has flown
  ``segment`` metres (fewer if the battery runs out). With a segment that every speed divides
  (15 m for speeds 1, 3, 5), decisions fall on a fixed grid of positions that contains the
  station and the zone boundaries;
- a return decision, and a forced return at an empty battery, span the whole replenishment,
  so the next observation is the resumed working state ``(x, y, 1)``, never the aliased
  ``(-1, -1, -1)`` whose true value depends on a countdown the agent cannot see. A time
  limit (gymnasium ``TimeLimit``) below the wrapper that would fall inside a replacement is
  moved to the replacement's last slot for that episode: the step is truncated there, on the
  working state the UAV resumes in, and every slot runs through the wrappers below (SB3's
  ``Monitor`` counts each one; its episode is then longer than the limit by those idle slots).

Each step's ``info["slots"]`` says how many slots it took and ``info["slot_reward_sum"]`` the
plain sum of their rewards; the reward returned is the sum of the slots' rewards (less
``reward_offset`` each) discounted within the decision by ``gamma`` (``gamma=1``: plain sum).
Learn with ``D3QL``: it reads the wrapper's ``decision_format``, learns a semi-MDP with
:class:`sb3_d3ql.common.buffers.SemiMDPReplayBuffer` (bootstrap with ``gamma ** slots``, so the
learner optimises the per-slot discounted criterion over the policies that decide this way)
and saves the format with the model.
The policy is still scored in the per-slot MDP: :class:`HoldPolicy` replays each decision for
its slots in the per-slot env (``D3QL.predict`` does so for a model trained on decisions).
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import operator
from typing import Any

import gymnasium as gym
import numpy as np

from envs.config import UAVConfig
from envs.uav_env import RETURN, UAVDataCollectionEnv

#: ``info`` keys summed over the slots of a decision.
SUMMED_KEYS = ("packets", "energy_used")
#: ``info`` keys that are true if they were true in any slot of a decision.
ANY_KEYS = ("voluntary_return", "forced_return")
#: ``info`` keys that describe the state after the step (taken from the last slot).
RESUMED_KEYS = ("position", "zone", "energy", "replenishing", "slots_left")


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


def _check_zone_ends(zone_ends: Any, segment: int | None) -> bool:
    """``zone_ends`` as a bool; ``ValueError`` unless a bool, or if ``True`` without a segment."""
    zone_ends = _check_flag("zone_ends", zone_ends)
    if zone_ends and segment is None:
        raise ValueError("zone_ends=True ends segments at zone boundaries: give segment (metres)")
    return zone_ends


def _check_flag(name: str, value: Any) -> bool:
    """``value`` as a bool; ``ValueError`` naming ``name`` unless it is ``True`` or ``False``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _plain(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` as JSON would give it back (tuples as lists): equal before and after saving."""
    return json.loads(json.dumps(data))


def decision_lattice(
    config: UAVConfig, hold: int = 1, segment: int | None = None
) -> tuple[int, int]:
    """The strides ``(metres, units)`` of the working states that decisions of ``hold`` slots
    (or ``segment`` metres) reach from ``(0, E)`` while the battery lasts: positions on
    multiples of ``metres`` (the gcd of ``L`` and the metres of a decision at each speed),
    energies ``E - k units`` (the gcd of the energy of a decision at each speed, at most
    ``E``). 15-m decisions at speeds 1, 3, 5 m/slot and costs 2, 3, 4 units/slot on a 240-m loop:
    ``(15, 3)``. A battery that runs out inside a decision leaves the UAV between lattice
    positions, where it resumes after the forced return."""
    slots = [hold if segment is None else -(-segment // v) for v in config.speeds]
    metres = math.gcd(config.model.L, *(v * n for v, n in zip(config.speeds, slots, strict=True)))
    units = math.gcd(*(m * n for m, n in zip(config.costs, slots, strict=True)))
    return metres, min(units, config.E)


class DecisionWrapper(gym.Wrapper):
    """Hold speeds for ``hold`` slots (or ``segment`` metres); one decision per replenishment.

    :param env: a UAV env (possibly wrapped, e.g. by ``gym.make``'s time limit and SB3's
        ``Monitor``). A truncation inside a speed decision ends it; a ``TimeLimit`` among these
        wrappers that would cut a replacement truncates at the replacement's last slot instead
        (the wrapper raises that limit's step count until then and restores it at the cut or
        the next ``reset``). A truncation from another wrapper ends the step where it falls.
    :param hold: slots a speed decision lasts (>= 1).
    :param segment: metres a speed decision lasts (>= 1), instead of ``hold``.
    :param gamma: per-slot discount applied to rewards inside a decision, in (0, 1]; the
        learner's ``gamma`` must be the same (``D3QL`` refuses a mismatch). ``None`` (default):
        the learner's, which ``D3QL`` sets (:meth:`set_decision_gamma`) before the first step.
    :param reward_offset: a constant subtracted from every slot's reward, replenishing slots
        included (reward centering). In the continuing task every policy loses the same
        ``offset / (1 - gamma)``, so the optimal policy is unchanged, while the Q-values the
        network must fit shrink from about ``0.6 / (1 - gamma)`` to their differences.
    :param aligned_starts: with ``True``, the exploring starts of a ``random_start`` env are
        drawn from the states these decisions reach from ``(0, E)``
        (:func:`decision_lattice`, set as the env's ``start_lattice``) instead of from every
        working state: a decision taken from another position stays off the positions it
        would take from ``(0, E)``, the station among them. ``False`` (default): the env's own.
    :param forced_returns_in_decision: with ``True``, a decision that empties the battery
        exactly as its segment ends goes on through the forced return and the replenishment
        that follow whatever the action (as one that empties it earlier does): no decision is
        asked at an empty battery, where every action is the same, so the learner need not
        tell that state's value (a forced return, reward 0) from the neighbouring states'
        with a little energy left (a chosen return). ``False`` (default): a decision ends
        there and the next one, at the empty battery, is the forced return.
    :param zone_ends: with ``True`` (needs ``segment``), a speed decision also ends once the UAV
        reaches or passes the end of the zone it started in (the next zone's first position;
        the station after the last zone), whichever comes first: every zone boundary is a
        decision point, whether or not the segment divides the zone lengths (15 m and the
        80-m zones of ``M_T1``). Where every zone length is a multiple of ``segment``, nothing
        changes while decisions start on that grid (an exploring start off it, or a battery
        that runs out inside a segment, leaves it). Not with ``aligned_starts`` (decisions that
        end at a boundary leave the segment's lattice). ``False`` (default): ``segment`` metres
        only.
    """

    def __init__(
        self,
        env: gym.Env,
        hold: int = 1,
        segment: int | None = None,
        gamma: float | None = None,
        reward_offset: float = 0.0,
        aligned_starts: bool = False,
        forced_returns_in_decision: bool = False,
        zone_ends: bool = False,
    ) -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, UAVDataCollectionEnv):
            raise ValueError(
                f"DecisionWrapper needs a UAVDataCollectionEnv, got {type(env.unwrapped).__name__}"
            )
        self.hold, self.segment = _check_duration(hold, segment)
        self.aligned_starts = _check_flag("aligned_starts", aligned_starts)
        self.forced_returns_in_decision = _check_flag(
            "forced_returns_in_decision", forced_returns_in_decision
        )
        self.zone_ends = _check_zone_ends(zone_ends, self.segment)
        if self.zone_ends and self.aligned_starts:
            raise ValueError(
                "zone_ends=True is not for aligned_starts=True: decisions that end at a zone "
                "boundary leave the lattice of the segment's positions"
            )
        if self.aligned_starts:
            uav = env.unwrapped
            if not uav.random_start:
                raise ValueError(
                    "aligned_starts=True aligns the exploring starts of an env with "
                    "random_start=True; this env has random_start=False (it starts at (0, E))"
                )
            uav.set_start_lattice(*decision_lattice(uav.config, self.hold, self.segment))
        self.gamma: float | None = None
        if gamma is not None:
            self.set_decision_gamma(gamma)
        if (
            isinstance(reward_offset, (bool, np.bool_))
            or not isinstance(reward_offset, numbers.Real)
            or not math.isfinite(reward_offset)
        ):
            raise ValueError(f"reward_offset must be a finite number, got {reward_offset!r}")
        self.reward_offset = float(reward_offset)
        self._limits = _time_limits(env)
        # (time limit, its own max_episode_steps) for each limit moved to a replacement's end.
        self._moved: list[tuple[gym.wrappers.TimeLimit, int]] = []

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env below (a time limit moved in the last episode gets its own back)."""
        self._restore_limits()
        return self.env.reset(seed=seed, options=options)

    def set_decision_gamma(self, gamma: float) -> None:
        """Set the discount inside decisions (a learner's ``gamma``), in (0, 1]."""
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)

    @property
    def decision_format(self) -> dict[str, Any]:
        """How this wrapper turns decisions into slots, as plain data (JSON-serialisable).

        ``gamma`` and ``reward_offset`` as given; ``replay`` names the per-slot replay class
        (``"module:Class"``) and ``replay_kwargs`` its keyword arguments, so that a learner
        that saves this dict can act in the per-slot env without this wrapper (``D3QL`` does:
        its ``predict`` replays decisions per slot).
        """
        uav: UAVDataCollectionEnv = self.env.unwrapped
        return _plain(
            {
                "gamma": self.gamma,
                "reward_offset": self.reward_offset,
                "replay": f"{HoldPolicy.__module__}:{HoldPolicy.__qualname__}",
                "replay_kwargs": {
                    "hold": self.hold,
                    "segment": self.segment,
                    "config": dataclasses.asdict(uav.config),
                    # only when set: the formats of models saved without it stay as they were
                    **({"forced_returns_in_decision": True} if self.forced_returns_in_decision
                       else {}),
                    **({"zone_ends": True} if self.zone_ends else {}),
                },
            }
        )  # fmt: skip

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run one decision: a held speed, or a whole return and replenishment."""
        if self.gamma is None:
            raise ValueError(
                "DecisionWrapper(gamma=None) takes the learner's gamma: learn with D3QL (it sets "
                "it), or give gamma"
            )
        uav: UAVDataCollectionEnv = self.env.unwrapped
        try:
            return_chosen = uav.config.allow_return and operator.index(action) == RETURN
        except TypeError:
            return_chosen = False  # not an action: the env's step says so
        total, discount, slots, metres, raw, energy_at_return = 0.0, 1.0, 0, 0, 0.0, -1
        # metres of this speed decision: the segment, or less to the end of the zone
        segment = self.segment
        if self.zone_ends and not uav.replenishing:
            segment = min(segment, int(uav.model.to_zone_end[uav.state[0]]))
        sums = dict.fromkeys(SUMMED_KEYS, 0)
        flags = dict.fromkeys(ANY_KEYS, False)
        while True:
            if self._limits and (not slots or not uav.replenishing):
                self._move_limits_out_of_a_replacement(uav, return_chosen)
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += discount * (reward - self.reward_offset)
            raw += reward
            if info["energy_at_return"] >= 0:
                energy_at_return = info["energy_at_return"]
            discount *= self.gamma
            slots += 1
            if info["energy_used"]:  # flew the speed of the action (a whole lap at speed L)
                metres += int(uav.model.speeds[operator.index(action) - uav.config.allow_return])
            for key in SUMMED_KEYS:
                sums[key] += info[key]
            for key in ANY_KEYS:
                flags[key] = flags[key] or info[key]
            if terminated or truncated:
                break
            if uav.replenishing:
                continue  # idle through the replacement: it belongs to this decision
            if self.forced_returns_in_decision and uav.state[1] == 0:
                continue  # an empty battery: the forced return belongs to this decision
            if flags["voluntary_return"] or flags["forced_return"]:
                break
            if (metres >= segment) if segment else (slots >= self.hold):
                break
        if terminated or truncated:
            self._restore_limits()
        info = {
            **info,
            **sums,
            **flags,
            "energy_at_return": energy_at_return,
            "slots": slots,
            "slot_reward_sum": raw,
        }
        return obs, total, terminated, truncated, info

    def _move_limits_out_of_a_replacement(
        self, uav: UAVDataCollectionEnv, return_chosen: bool
    ) -> None:
        """Before a slot: a time limit that would truncate inside the replacement this slot
        starts (a chosen or forced return) or continues is moved to the replacement's last slot."""
        s, e, slots_left = uav.state
        if slots_left:
            remaining = slots_left  # slots until the UAV works again, this one included
        elif e == 0 or return_chosen:
            remaining = int(uav.model.t_e[s])
        else:
            return
        for limit in self._limits:
            elapsed, cap = limit._elapsed_steps, limit._max_episode_steps
            if elapsed is not None and elapsed < cap < elapsed + remaining:
                self._moved.append((limit, cap))
                limit._max_episode_steps = elapsed + remaining

    def _restore_limits(self) -> None:
        """Give every moved time limit its own ``max_episode_steps`` back."""
        while self._moved:
            limit, cap = self._moved.pop()
            limit._max_episode_steps = cap


def _time_limits(env: gym.Env) -> tuple[gym.wrappers.TimeLimit, ...]:
    """The gymnasium ``TimeLimit`` wrappers between ``env`` and its unwrapped env."""
    limits = []
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            limits.append(env)
        env = env.env
    return tuple(limits)


class HoldPolicy:
    """Run a policy trained with :class:`DecisionWrapper` in the per-slot env.

    A new decision is asked of ``policy`` when the previous one has run ``hold`` slots (or
    flown ``segment`` metres), after a return (voluntary, or forced by an empty battery) and
    when the UAV is back from a replenishment, exactly where :class:`DecisionWrapper` ends a
    decision; the current decision and its progress are carried in ``predict``'s ``state``
    (SB3's recurrent-policy protocol, so ``evaluate_policy`` threads it).

    :param policy: anything with SB3's ``predict``; :param hold, segment,
        forced_returns_in_decision, zone_ends: as in the wrapper (with ``zone_ends`` the
        position of a decision's start is the loop position whose observation is nearest).
    :param config: the scenario (a :class:`UAVConfig`, or a dict of its fields); its speeds
        (metres per slot) measure a segment and its ``allow_return`` says whether action 0 is
        the return. Required with ``segment``.
    """

    def __init__(
        self,
        policy: Any,
        hold: int = 1,
        segment: int | None = None,
        config: UAVConfig | dict[str, Any] | None = None,
        forced_returns_in_decision: bool = False,
        zone_ends: bool = False,
    ) -> None:
        self.policy = policy
        self.hold, self.segment = _check_duration(hold, segment)
        self.forced_returns_in_decision = _check_flag(
            "forced_returns_in_decision", forced_returns_in_decision
        )
        if isinstance(config, dict):
            config = UAVConfig(**config)
        if config is None:
            if segment is not None:
                raise ValueError(
                    "HoldPolicy with segment needs config (its speeds measure the segment)"
                )
            config = UAVConfig()
        self.zone_ends = _check_zone_ends(zone_ends, self.segment)
        self.config = config
        self._return_action = RETURN if config.allow_return else -1
        # Metres flown per slot by each action (the return action flies none).
        self._metres = np.array([0] * int(config.allow_return) + list(config.speeds))

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, np.ndarray] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Actions ``(n,)`` for observations ``(n, 3)``; ``state`` = (current actions ``(n,)``,
        their progress ``(n,)`` in slots or metres)."""
        observation = np.asarray(observation).reshape(-1, 3)
        n = len(observation)
        limit = self.segment or self.hold
        if state is None:
            last, progress = np.zeros(n, dtype=np.int64), np.full(n, limit)
        else:
            last, progress = (np.array(x, copy=True) for x in state)
        if episode_start is not None:
            progress[np.asarray(episode_start, dtype=bool).reshape(-1)] = limit
        working = ~(observation == -1).all(axis=1)
        progress[~working] = limit  # a new decision once back on the loop
        new = working & (progress >= limit)
        if self.forced_returns_in_decision:
            # An empty battery starts no decision: its forced return ends the current one.
            new &= observation[:, 2] > 0
        if new.any():
            # A model that decides at the decision level says so (D3QL's predict_decision).
            decide = getattr(self.policy, "predict_decision", self.policy.predict)
            actions, _ = decide(observation[new], deterministic=deterministic)
            last[new] = np.asarray(actions).reshape(-1)
            progress[new] = 0
            if self.zone_ends:  # a zone end nearer than the segment: less of it to fly
                to_end = self.config.model.to_zone_end[self._positions(observation[new])]
                progress[new] = np.maximum(limit - to_end, 0)
        progress[working] += self._metres[last[working]] if self.segment else 1
        # A return (chosen, or forced at an empty battery) ends the decision after its slot.
        returning = working & ((last == self._return_action) | (observation[:, 2] <= 0))
        progress[returning] = limit
        return last.copy(), (last, progress)

    def _positions(self, observation: np.ndarray) -> np.ndarray:
        """Loop positions ``(n,)`` (metres) of working observations ``(n, 3)``: the nearest
        point of the loop in ``(x, y)``."""
        xy = self.config.model.obs_xy
        gaps = ((observation[:, None, :2] - xy[None, :, :]) ** 2).sum(axis=2)
        return gaps.argmin(axis=1)


def make_decision_env(
    config: UAVConfig | str | None = None,
    segment: int | None = 15,
    hold: int = 1,
    gamma: float | None = None,
    reward_offset: float = 0.0,
    random_start: bool = True,
    max_episode_steps: int | None = 300,
    zone_ends: bool = True,
    **overrides: Any,
) -> DecisionWrapper:
    """The decision-level UAV env of the shipped D3QL setting (``UAVDataCollectionDecisions-v0``).

    :class:`DecisionWrapper` (15-m decisions that also end at zone ends, the learner's
    ``gamma``, no reward offset: the shipped learner subtracts a reward rate of its own,
    ``GreedyRewardRate``) over the per-slot
    env with exploring starts, cut after ``max_episode_steps`` slots (the time limit counts
    slots, inside the wrapper; a cut that would fall inside a battery replacement comes at its
    last slot). For training; evaluate the trained model on the plain per-slot env (e.g.
    ``UAVDataCollection-v0``), where its ``predict`` replays the
    decisions. ``zone_ends`` applies to segments (``segment=None``: decisions of ``hold`` slots
    only). ``overrides`` are config fields (``t_b=20``).
    """
    env: gym.Env = UAVDataCollectionEnv(config, random_start=random_start, **overrides)
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps)
    return DecisionWrapper(
        env,
        hold=hold,
        segment=segment,
        gamma=gamma,
        reward_offset=reward_offset,
        zone_ends=zone_ends and segment is not None,
    )

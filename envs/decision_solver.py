"""The exact optimum of the decision view: speeds held for a segment, as a semi-MDP.

:class:`envs.wrappers.DecisionWrapper` with ``segment`` lets a learner choose a speed only
every ``segment`` metres (and once per return with its replacement): a restriction of the
per-slot MDP. Its best policy can be below :func:`envs.solve`'s. :func:`solve_decisions`
computes it from the same per-slot graph (:func:`envs.solver.build_transition_table`):

- each decision from a working state ``(s, e)`` is rolled out slot by slot exactly where the
  wrapper ends it (``segment`` metres flown, or the end of the replacement after a voluntary or
  forced return), giving its successor, expected reward ``R`` and duration ``tau`` in slots;
- the best reward per slot of that semi-MDP, ``g = max_pi R(cycle) / tau(cycle)`` from
  ``(0, E)``, by Dinkelbach's iteration: Howard's policy iteration on the per-decision rewards
  ``R - g tau`` (:func:`envs.solver._policy_iteration`), then ``g`` is set to the ratio of the
  cycle that policy reaches, until no policy has a positive mean of ``R - g tau``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.config import UAVConfig, as_config
from envs.solver import TransitionTable, _policy_iteration, build_transition_table


@dataclass(frozen=True)
class DecisionTable:
    """The decision view's semi-MDP over the per-slot states.

    :param slots: the per-slot graph it was rolled out from.
    :param next_state: ``(N, n_actions)`` int64, the state where each decision ends.
    :param reward: ``(N, n_actions)`` float64, its expected reward (sum over its slots).
    :param duration: ``(N, n_actions)`` int64, its slots (>= 1).
    """

    slots: TransitionTable
    next_state: np.ndarray
    reward: np.ndarray
    duration: np.ndarray


def build_decision_table(
    config: UAVConfig,
    segment: int = 15,
    forced_returns_in_decision: bool = False,
    zone_ends: bool = False,
) -> DecisionTable:
    """Roll every (state, action) of the per-slot graph out to the end of its decision.

    :param segment: metres a speed decision lasts (>= 1), as in ``DecisionWrapper(segment=)``.
    :param forced_returns_in_decision: as in ``DecisionWrapper``: a decision that ends at an
        empty battery goes on through the forced return and the replenishment.
    :param zone_ends: as in ``DecisionWrapper``: a speed decision also ends at the end of the
        zone it started in.
    """
    if isinstance(segment, bool) or not isinstance(segment, (int, np.integer)) or segment < 1:
        raise ValueError(f"segment must be an integer >= 1 metre, got {segment!r}")
    table = build_transition_table(config)
    model = config.model
    n, n_actions = table.next_state.shape
    E = config.E
    first_speed = int(config.allow_return)
    state = np.repeat(np.arange(n)[:, None], n_actions, axis=1)
    action = np.repeat(np.arange(n_actions)[None, :], n, axis=0)
    reward = np.zeros((n, n_actions))
    duration = np.zeros((n, n_actions), dtype=np.int64)
    metres = np.zeros((n, n_actions), dtype=np.int64)
    returned = np.zeros((n, n_actions), dtype=bool)
    active = np.ones((n, n_actions), dtype=bool)
    metres_per_slot = np.array([0] * first_speed + list(model.speeds), dtype=np.int64)
    # Metres each decision flies: the segment, or less to the end of its start's zone
    limit = np.full((n, n_actions), segment, dtype=np.int64)
    if zone_ends:
        starts = np.arange(table.n_working) // (E + 1)
        limit[: table.n_working] = np.minimum(segment, model.to_zone_end[starts])[:, None]
    while active.any():
        x, a = state[active], action[active]
        working = x < table.n_working
        energy = np.where(working, x % (E + 1), -1)
        # A slot that starts a return: the return action, or a depleted UAV (forced).
        starts_return = working & ((energy == 0) | ((a == 0) & bool(config.allow_return)))
        flies = working & ~starts_return
        reward[active] += table.reward[x, a]
        duration[active] += 1
        metres[active] += np.where(flies, metres_per_slot[a], 0)
        returned[active] |= starts_return
        state[active] = table.next_state[x, a]
        # The decision ends at a working state once a return's replacement is over, or once
        # the segment is flown.
        after = state[active]
        back = after < table.n_working
        flown = metres[active] >= limit[active]
        if forced_returns_in_decision:
            flown &= after % (E + 1) != 0  # an empty battery: its forced return comes next
        done = back & (returned[active] | flown)
        still = active.copy()
        still[active] = ~done
        active = still
    return DecisionTable(table, state, reward, duration)


@dataclass(frozen=True)
class DecisionSolution:
    """The best decision-view policy from ``(0, E)``.

    :param gain: its reward per slot.
    :param policy: ``(N,)`` its action in every state (decisions start at working states).
    :param iterations: Dinkelbach iterations.
    """

    gain: float
    policy: np.ndarray
    iterations: int


def decision_policy_gain(decisions: DecisionTable, policy: np.ndarray, start: int) -> float:
    """Reward per slot of the cycle that ``policy`` reaches from state ``start``."""
    rows = np.arange(len(policy))
    succ = decisions.next_state[rows, policy]
    x = start
    for _ in range(len(policy)):  # walk onto the cycle
        x = succ[x]
    head, total_reward, total_slots = x, 0.0, 0
    while True:
        total_reward += decisions.reward[x, policy[x]]
        total_slots += int(decisions.duration[x, policy[x]])
        x = succ[x]
        if x == head:
            return total_reward / total_slots


def solve_decisions(
    config: UAVConfig | str | None = None,
    segment: int = 15,
    tol: float = 1e-9,
    max_iter: int = 50,
    forced_returns_in_decision: bool = False,
    zone_ends: bool = False,
) -> DecisionSolution:
    """The exact optimum of the decision view of ``config`` (reward per slot from ``(0, E)``).

    :param segment: metres per speed decision, as in ``DecisionWrapper(segment=)``.
    :param tol: stop when no policy's mean ``R - g tau`` per decision exceeds it.
    :param forced_returns_in_decision: as in ``DecisionWrapper`` (the optimum is the same:
        an empty battery offers no choice).
    :param zone_ends: as in ``DecisionWrapper``: speed decisions also end at zone ends.
    """
    config = as_config(config)
    decisions = build_decision_table(config, segment, forced_returns_in_decision, zone_ends)
    slots = decisions.slots
    start = int(slots.working_index(0, config.E))
    # Start from "always the lowest speed".
    policy = np.full(slots.n_states, int(config.allow_return), dtype=np.int64)
    gain = decision_policy_gain(decisions, policy, start)
    for iteration in range(1, max_iter + 1):
        parametric = TransitionTable(
            config,
            decisions.next_state,
            decisions.reward - gain * decisions.duration,
            slots.n_working,
            slots.countdown_start,
        )
        _, _, policy, mean, *_ = _policy_iteration(parametric, tol / 10, 1000, start_state=start)
        if mean[start] <= tol:
            return DecisionSolution(gain, policy, iteration)
        gain = decision_policy_gain(decisions, policy, start)
    raise RuntimeError(f"solve_decisions did not converge in {max_iter} iterations")

"""The exact optimum of the UAV MDP by dynamic programming (spec ``uav-mdp.md``).

Given the action, the dynamics are deterministic; only the packet count ``d`` is random, and it
enters the reward linearly. So the MDP is a finite graph: every (state, action) pair has one
successor and an expected reward ``Omega + w1 p(s) - w2 m_k`` (flying) or eq. 4 (returning).
:func:`solve` builds that graph from the same :attr:`UAVConfig.model <envs.config.UAVConfig.model>`
tables the environment steps with, and solves it:

- ``criterion="average"`` (eq. 5, reward per slot): Howard's multichain policy iteration. Each
  deterministic policy is a functional graph; its gain is the mean reward of the cycle a state
  falls into and its bias is accumulated along the path to that cycle, both computed exactly by
  pointer doubling in ``O(N log N)``. Policy iteration stops when no action improves the gain or
  the bias by more than ``tol / 2``; then ``T h - h <= g + tol / 2`` everywhere, so the gain is
  within ``tol / 2`` of the optimum, and :attr:`SolverResult.gain_bounds` certifies it.
- ``criterion="discounted"``: value iteration until the Bellman residual ``||T V - V||_inf`` is
  at most ``tol``.

States (``N`` in all): the ``L (E + 1)`` working states ``(s, e)``, index ``s (E + 1) + e``,
then the replenishment countdown states ``(s, k)``: the UAV will resume at ``s`` with ``e = E``
after ``k = 1 .. t_e(s) - 1`` more slots (a replenishment of ``t_e(s) = 1`` slot has none).
:func:`solve` refuses more than ``max_states`` of them (:data:`DEFAULT_MAX_STATES`) before
building anything, and ``verbose=True`` reports its progress on stderr.
"""

from __future__ import annotations

import ast
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from envs.config import UAVConfig, as_config, field_hint
from envs.solver_policy import OptimalPolicy

Criterion = Literal["average", "discounted"]

#: Default cap on the number of states ``N`` :func:`solve` accepts (``max_states``): about
#: 330 MiB at the solver's peak with four actions, ``E`` up to about 4 000 on the 240 m loop.
DEFAULT_MAX_STATES = 1_000_000
#: Peak bytes of a policy-iteration solve per state and per (state, action) pair, measured
#: with tracemalloc (value iteration needs less); :func:`estimated_bytes` uses them.
_BYTES_PER_STATE, _BYTES_PER_STATE_ACTION = 150, 50


def state_count(config: UAVConfig | str | None) -> tuple[int, int]:
    """``(working, countdown)``: the numbers of working states ``L (E + 1)`` and of
    replacement countdown states ``sum_s (t_e(s) - 1)``; the solver's ``N`` is their sum.

    Computed from the per-position tables only (``L`` entries), without building the graph.
    """
    config = as_config(config)
    model = config.model
    return model.L * (config.E + 1), int((model.t_e - 1).sum())


def estimated_bytes(n_states: int, n_actions: int) -> int:
    """Estimated peak memory (bytes) of an average-reward solve of ``n_states`` states with
    ``n_actions`` actions (the transition table, its action-major copy and the iteration's
    arrays); a discounted solve needs about two thirds of it."""
    return int(n_states * (_BYTES_PER_STATE + _BYTES_PER_STATE_ACTION * n_actions))


def _check_size(config: UAVConfig, max_states: int | None) -> None:
    """Refuse a problem of more than ``max_states`` states, naming what makes it large."""
    working, countdown = state_count(config)
    n_states = working + countdown
    if max_states is None or n_states <= max_states:
        return
    L, E = config.loop_length, config.E
    mib = estimated_bytes(n_states, config.n_actions) / 2**20
    largest_E = (max_states - countdown) // L - 1
    if largest_E >= 1:
        lower = f"lower E to at most {largest_E:,} here"
    else:
        lower = (
            f"the {countdown:,} countdown states alone (slots of the replacements, from "
            f"t_b = {config.t_b} slots, v_r = {config.v_r} m/slot and the loop) leave no room: "
            f"lower t_b or raise v_r"
        )
    raise ValueError(
        f"the MDP has {n_states:,} states ({L} x {E + 1:,} working states: L = {L} m, "
        f"E = {E:,} units; plus {countdown:,} replacement countdown states), about "
        f"{mib:,.0f} MiB at the solver's peak, more than max_states = {max_states:,}: {lower}, "
        f"or raise the limit (solve(..., max_states=N) or sb3-d3ql solve --max-states N)"
    )


class _Progress:
    """Progress lines ``solve: ...`` on stderr, silent unless ``enabled``: :meth:`due` says
    whether a line is wanted (at most one per ``interval`` seconds), :meth:`say` prints one."""

    def __init__(self, enabled: bool, interval: float = 1.0) -> None:
        self.enabled = enabled
        self.interval = interval
        self.start = time.perf_counter()
        self._last = self.start

    def due(self) -> bool:
        """Whether a throttled line may be printed now."""
        return self.enabled and time.perf_counter() - self._last >= self.interval

    def say(self, message: str) -> None:
        """Print ``solve: message [elapsed s]`` (if enabled)."""
        if self.enabled:
            self._last = now = time.perf_counter()
            print(f"solve: {message} [{now - self.start:.1f} s]", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class TransitionTable:
    """The deterministic graph of the UAV MDP with expected rewards.

    :param config: the scenario it was built from.
    :param next_state: ``(N, n_actions)`` int64, the successor of each (state, action), actions
        indexed as in the environment (``0`` = return when ``allow_return``).
    :param reward: ``(N, n_actions)`` float64, the expected reward of that slot.
    :param n_working: ``L (E + 1)``, the number of working states (they come first).
    :param countdown_start: ``(L,)`` int64, index of the countdown state ``(s, k = 1)``
        (``(s, k)`` is ``countdown_start[s] + k - 1``); meaningless where ``t_e(s) = 1``.
    """

    config: UAVConfig
    next_state: np.ndarray
    reward: np.ndarray
    n_working: int
    countdown_start: np.ndarray

    @property
    def n_states(self) -> int:
        """``N``: working plus countdown states."""
        return len(self.next_state)

    def working_index(self, s: int | np.ndarray, e: int | np.ndarray) -> np.ndarray:
        """Index of the working state(s) ``(s, e)`` (position in metres, energy in units)."""
        return np.asarray(s) * (self.config.E + 1) + np.asarray(e)


def build_transition_table(config: UAVConfig) -> TransitionTable:
    """The graph of :class:`TransitionTable` for ``config``, vectorised over the states.

    Follows ``UAVDataCollectionEnv.step``: a depleted UAV (``e = 0``) is sent back whatever the
    action, with reward 0; a voluntary return earns eq. 4; both start ``t_e(s)`` slots of
    replenishment (this slot included) after which the UAV resumes at ``s`` with ``e = E``;
    flying at level ``k`` moves to ``((s + v_k) mod L, max(e - m_k, 0))``.
    """
    model = config.model
    L, E = model.L, config.E
    n_working = L * (E + 1)
    t_e = model.t_e
    countdown_len = t_e - 1
    countdown_start = n_working + np.concatenate(([0], np.cumsum(countdown_len)[:-1]))
    n_states = n_working + int(countdown_len.sum())
    full = np.arange(L) * (E + 1) + E  # the working state (s, E) each replenishment ends in
    # Where a return started at s leads: the longest countdown, or straight back to (s, E).
    after_return = np.where(countdown_len > 0, countdown_start + countdown_len - 1, full)

    n_actions = config.n_actions
    first_speed = int(config.allow_return)
    next_state = np.empty((n_states, n_actions), dtype=np.int64)
    reward = np.zeros((n_states, n_actions), dtype=np.float64)

    s, e = np.divmod(np.arange(n_working), E + 1)
    work_next = next_state[:n_working]
    work_reward = reward[:n_working]
    for k in range(config.n_speeds):
        a = first_speed + k
        s_next = (s + model.speeds[k]) % L
        e_next = np.maximum(e - model.costs[k], 0)
        work_next[:, a] = s_next * (E + 1) + e_next
        # Eq. 3 is linear in the packet count: its expectation uses p(s) in place of d.
        work_reward[:, a] = model.speed_reward(k, model.p[s])
    if config.allow_return:
        work_next[:, 0] = after_return[s]
        work_reward[:, 0] = model.return_reward(e, s)
    depleted = e == 0  # forced return, reward 0, whatever the action
    work_next[depleted] = after_return[s[depleted]][:, None]
    work_reward[depleted] = 0.0

    # Countdown (s, k): k > 1 -> (s, k - 1); k = 1 -> (s, E). Every action idles, reward 0.
    cs = np.repeat(np.arange(L), countdown_len)
    cidx = np.arange(n_working, n_states)
    k = cidx - countdown_start[cs] + 1
    next_state[n_working:] = np.where(k > 1, cidx - 1, full[cs])[:, None]
    return TransitionTable(config, next_state, reward, n_working, countdown_start)


@dataclass(frozen=True)
class SolverResult:
    """The exact optimum of one scenario under one criterion.

    Arrays over working states are indexed ``[s, e]`` (``s`` in metres along the loop, ``e`` in
    energy units), with a trailing action axis in the environment's action order.

    :param config: the scenario solved (``allow_return`` as solved).
    :param criterion: ``"average"`` or ``"discounted"``; :param gamma: the discount (discounted).
    :param gain: optimal average reward per slot from the start state ``(0, E)`` (average);
        ``None`` for the discounted criterion.
    :param gain_bounds: ``(lower, upper)``, rigorous bounds on the optimal gain of every state,
        ``min`` and ``max`` of ``T h - h`` (average); ``None`` for the discounted criterion.
    :param values: ``(L, E + 1)``: the bias ``h`` (average; ``h = 0`` at each cycle's
        lowest-index state) or the discounted value ``V`` (reward units).
    :param q_values: ``(L, E + 1, n_actions)``: ``r + gamma V(next)`` (discounted) or the
        relative values ``r - g + h(next)`` (average; their max over actions is ``h``).
    :param actions: ``(L, E + 1)`` int64, the optimal action of each working state.
    :param gain_by_state: ``(L, E + 1)``, the optimal gain of each working state (average);
        constant when every state can reach an optimal cycle (as on ``M_S``).
    :param countdown_values: ``(L, max t_e - 1)``: value (bias or discounted value) of the
        countdown state resuming at ``s`` in ``k`` slots, at ``[s, k - 1]``; ``nan`` beyond
        ``t_e(s) - 1``.
    :param iterations: policy or value iterations run; :param converged: whether the
        tolerance was met within ``max_iter``.
    :param residual: average: ``upper - lower`` of ``gain_bounds`` (or, when the gain differs
        between states, the largest violation of the multichain optimality equations);
        discounted: ``||T V - V||_inf``.
    :param tol: the tolerance asked for; :param seconds: wall time of the solve.
    :param table: the transition graph solved.
    """

    config: UAVConfig
    criterion: Criterion
    gamma: float | None
    gain: float | None
    gain_bounds: tuple[float, float] | None
    values: np.ndarray
    q_values: np.ndarray
    actions: np.ndarray
    gain_by_state: np.ndarray | None
    countdown_values: np.ndarray
    iterations: int
    converged: bool
    residual: float
    tol: float
    seconds: float
    table: TransitionTable = field(repr=False)

    @property
    def policy(self) -> OptimalPolicy:
        """The optimal policy, acting in the real environment through SB3's ``predict``."""
        return OptimalPolicy(self.actions, self.config)

    @property
    def value_error_bound(self) -> float | None:
        """Discounted: ``||V - V*||_inf <= residual / (1 - gamma)``; ``None`` for average."""
        if self.gamma is None:
            return None
        return self.residual / (1.0 - self.gamma)

    def policy_gain(self) -> float:
        """Exact average reward per slot of :attr:`actions` from ``(0, E)`` (for a discounted
        result: how the discount-optimal policy does under eq. 5)."""
        return policy_gain(self.table, self.actions)

    def q(self, s: int, e: int) -> np.ndarray:
        """Q-values ``(n_actions,)`` of the working state ``(s, e)``."""
        self._check_state(s, e)
        return self.q_values[s, e]

    def action(self, s: int, e: int) -> int:
        """Optimal action of the working state ``(s, e)``."""
        self._check_state(s, e)
        return int(self.actions[s, e])

    def _check_state(self, s: int, e: int) -> None:
        """``ValueError`` unless ``(s, e)`` is a working state: metres in ``[0, L)``, energy
        units in ``[0, E]``, both integers."""
        config = self.table.config
        for name, value, high in (("s", s, config.loop_length - 1), ("e", e, config.E)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer in [0, {high}], got {value!r}")
            if not 0 <= value <= high:
                raise ValueError(f"{name} must be an integer in [0, {high}], got {value}")


def solve(
    config: UAVConfig | str | None = None,
    criterion: Criterion = "average",
    gamma: float | None = None,
    tol: float = 1e-8,
    max_iter: int | None = None,
    allow_return: bool | None = None,
    *,
    max_states: int | None = DEFAULT_MAX_STATES,
    verbose: bool = False,
) -> SolverResult:
    """Solve the UAV MDP exactly.

    :param config: a :class:`UAVConfig`, a scenario name (``"M_S"``...) or ``None`` (``M_S``).
    :param criterion: ``"average"`` (reward per slot, eq. 5) or ``"discounted"``.
    :param gamma: discount factor in (0, 1), required for (and only for) ``"discounted"``.
    :param tol: tolerance > 0, reward units: the gain is within ``tol / 2`` of the optimum
        (average) or the Bellman residual at most ``tol`` (discounted).
    :param max_iter: iteration cap (>= 1); default 1000 policy iterations (average) or
        ``100 000`` value iterations (discounted). Hitting it gives ``converged=False``.
    :param allow_return: if given, overrides ``config.allow_return`` (``False`` = NoRA).
    :param max_states: the largest number of states ``N`` (working plus countdown,
        :func:`state_count`) to solve, an integer >= 1, or ``None`` for no limit. A larger
        problem raises ``ValueError`` before anything is built, naming its size, its estimated
        memory (:func:`estimated_bytes`) and the largest ``E`` that fits. Default
        :data:`DEFAULT_MAX_STATES`.
    :param verbose: print progress to stderr: the problem's size, then the iteration, the
        number of improved actions and the gain (average) or the Bellman residual
        (discounted) at most once a second, and the outcome.
    :return: a :class:`SolverResult`.
    """
    config = as_config(config)
    if allow_return is not None:
        if not isinstance(allow_return, bool):
            raise ValueError(f"allow_return must be True, False or None, got {allow_return!r}")
        config = config.replace(allow_return=allow_return)
    if criterion not in ("average", "discounted"):
        raise ValueError(f"criterion must be 'average' or 'discounted', got {criterion!r}")
    if criterion == "discounted":
        if not isinstance(gamma, (int, float)) or isinstance(gamma, bool) or not 0 < gamma < 1:
            raise ValueError(
                f"gamma must be a number in (0, 1) for criterion='discounted', got {gamma!r}"
            )
        gamma = float(gamma)
    elif gamma is not None:
        raise ValueError(f"gamma must be None for criterion='average', got {gamma!r}")
    if not isinstance(tol, (int, float)) or isinstance(tol, bool) or not tol > 0:
        raise ValueError(f"tol must be a number > 0, got {tol!r}")
    if max_iter is None:
        max_iter = 1000 if criterion == "average" else 100_000
    if not isinstance(max_iter, (int, np.integer)) or isinstance(max_iter, bool) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if max_states is not None and (
        not isinstance(max_states, (int, np.integer))
        or isinstance(max_states, bool)
        or max_states < 1
    ):
        raise ValueError(f"max_states must be an integer >= 1 or None, got {max_states!r}")
    if not isinstance(verbose, (bool, np.bool_)):
        raise ValueError(f"verbose must be True or False, got {verbose!r}")
    _check_size(config, max_states)

    start = time.perf_counter()
    progress = _Progress(bool(verbose))
    method = "policy iteration" if criterion == "average" else "value iteration"
    if progress.enabled:
        n_work, n_count = state_count(config)
        mib = estimated_bytes(n_work + n_count, config.n_actions) / 2**20
        progress.say(
            f"{config.name}: {n_work + n_count:,} states ({n_work:,} working, {n_count:,} "
            f"countdown) x {config.n_actions} actions, about {mib:,.0f} MiB; {criterion} "
            f"criterion by {method}"
        )
    table = build_transition_table(config)
    start_state = int(table.working_index(0, config.E))
    if criterion == "average":
        out = _policy_iteration(table, float(tol), int(max_iter), progress, start_state)
    else:
        out = _value_iteration(table, gamma, float(tol), int(max_iter), progress)
    values, q, policy, gain, iterations, converged, residual, bounds = out
    seconds = time.perf_counter() - start
    progress.say(
        f"{'converged' if converged else 'not converged'} after {iterations} iterations of "
        f"{method}, residual {residual:.3g} (tol {tol:g})"
    )

    L, E, n_w = config.model.L, config.E, table.n_working
    t_max = int(config.model.t_e.max()) - 1
    countdown = np.full((L, t_max), np.nan)
    lengths = config.model.t_e - 1
    rows = np.repeat(np.arange(L), lengths)
    cols = np.arange(n_w, table.n_states) - table.countdown_start[rows]
    countdown[rows, cols] = values[n_w:]
    return SolverResult(
        config=config,
        criterion=criterion,
        gamma=gamma,
        gain=None if gain is None else float(gain[start_state]),
        gain_bounds=bounds,
        values=values[:n_w].reshape(L, E + 1),
        q_values=q[:n_w].reshape(L, E + 1, -1),
        actions=policy[:n_w].reshape(L, E + 1),
        gain_by_state=None if gain is None else gain[:n_w].reshape(L, E + 1),
        countdown_values=countdown,
        iterations=iterations,
        converged=converged,
        residual=residual,
        tol=float(tol),
        seconds=seconds,
        table=table,
    )


# ---------------------------------------------------------------------- average reward
def policy_gain(table: TransitionTable, actions: np.ndarray) -> float:
    """Exact average reward per slot, from ``(0, E)``, of a table of actions.

    :param actions: ``(L, E + 1)`` actions over the working states, env action order.
    """
    actions = np.asarray(actions, dtype=np.int64)
    if actions.shape != (table.config.loop_length, table.config.E + 1):
        raise ValueError(
            f"actions must have shape (L, E + 1) = "
            f"{(table.config.loop_length, table.config.E + 1)}, got {actions.shape}"
        )
    if actions.size and not (actions.min() >= 0 and actions.max() < table.config.n_actions):
        raise ValueError(f"actions must be in [0, {table.config.n_actions - 1}]")
    rows = np.arange(table.n_states)
    policy = np.zeros(table.n_states, dtype=np.int64)
    policy[: table.n_working] = actions.ravel()
    gain, _ = evaluate_deterministic(table.next_state[rows, policy], table.reward[rows, policy])
    return float(gain[int(table.working_index(0, table.config.E))])


def evaluate_deterministic(succ: np.ndarray, reward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact gain and bias of a deterministic policy, given as a functional graph.

    :param succ: ``(N,)`` int64, the successor of each state under the policy.
    :param reward: ``(N,)`` float64, the expected reward of each state under the policy.
    :return: ``(gain, bias)``, both ``(N,)``: ``gain[x]`` is the mean reward of the cycle ``x``
        ends in; ``bias`` solves ``h = r - g + h[succ]`` with ``h = 0`` at each cycle's
        lowest-index state.
    """
    n = len(succ)
    doublings = max(1, int(np.ceil(np.log2(n))))  # 2**doublings >= n covers any path
    index = np.arange(n)
    jump, lowest = succ.copy(), index.copy()
    for _ in range(doublings):
        lowest = np.minimum(lowest, lowest[jump])
        jump = jump[jump]
    # jump[x] = succ^(2**doublings)(x) lies on x's cycle, and lowest[c] of a cycle state c
    # is the smallest index on its cycle: the cycle's head.
    head = lowest[jump]
    on_cycle = np.zeros(n, dtype=bool)
    on_cycle[jump] = True
    cyc = np.flatnonzero(on_cycle)
    length = np.bincount(head[cyc], minlength=n)
    total = np.bincount(head[cyc], weights=reward[cyc], minlength=n)
    gain = total[head] / length[head]
    # Bias: sum of (r - g) along the path to the head, the head made absorbing with weight 0.
    is_head = head == index
    step = np.where(is_head, index, succ)
    bias = np.where(is_head, 0.0, reward - gain)
    for _ in range(doublings):
        bias = bias + bias[step]
        step = step[step]
    return gain, bias


def _policy_iteration(
    table: TransitionTable,
    tol: float,
    max_iter: int,
    progress: _Progress | None = None,
    start_state: int = 0,
) -> tuple[np.ndarray, ...]:
    """Howard's multichain policy iteration (Puterman, Sec. 9.2) on the deterministic graph.

    ``progress`` is told each iteration's improved actions and the gain of ``start_state``.
    """
    # Action-major copies: reductions over a short leading axis are several times faster.
    nxt, rew = np.ascontiguousarray(table.next_state.T), np.ascontiguousarray(table.reward.T)
    n = table.n_states
    cols = np.arange(n)
    # Start from "always the lowest speed" (action 0 in countdown and depleted states is moot).
    policy = np.full(n, int(table.config.allow_return), dtype=np.int64)
    threshold = tol / 2
    converged, iterations = False, 0
    for iterations in range(1, max_iter + 1):
        gain, bias = evaluate_deterministic(nxt[policy, cols], rew[policy, cols])
        next_gain = gain[nxt]
        best_gain = next_gain.max(axis=0)
        improves_gain = best_gain > gain + threshold
        # Among the actions reaching the best gain, the best bias (ties keep the current one).
        lookahead = rew + bias[nxt]
        lookahead[next_gain < best_gain - threshold] = -np.inf
        best = lookahead.argmax(axis=0)
        improves_bias = lookahead[best, cols] > lookahead[policy, cols] + threshold
        switch = improves_gain | improves_bias
        if progress is not None and progress.due():
            progress.say(
                f"policy iteration {iterations}: {int(switch.sum()):,} actions improved, "
                f"gain at (0, E) {gain[start_state]:.9g}"
            )
        if not switch.any():
            converged = True
            break
        if iterations < max_iter:  # else keep the policy that gain and bias describe
            policy = np.where(switch, best, policy)
    q = (rew - gain + bias[nxt]).T
    backup = (rew + bias[nxt]).max(axis=0) - bias  # T h - h
    bounds = (float(backup.min()), float(backup.max()))
    if np.ptp(gain) <= threshold:
        residual = bounds[1] - bounds[0]
    else:  # multichain: violations of max g(next) = g and max (r + h(next)) = g + h
        residual = float(
            max(np.abs(best_gain - gain).max(), np.abs(lookahead.max(axis=0) - gain - bias).max())
        )
    converged = converged and residual <= tol
    return bias, q, policy, gain, iterations, converged, residual, bounds


# ---------------------------------------------------------------------- discounted
def _value_iteration(
    table: TransitionTable,
    gamma: float,
    tol: float,
    max_iter: int,
    progress: _Progress | None = None,
) -> tuple[np.ndarray, ...]:
    """Value iteration from ``V = 0`` until ``||T V - V||_inf <= tol``; returns that ``V``.

    ``progress`` is told each iteration's residual.
    """
    # Action-major copies: reductions over a short leading axis are several times faster.
    nxt, rew = np.ascontiguousarray(table.next_state.T), np.ascontiguousarray(table.reward.T)
    values = np.zeros(table.n_states)
    q = np.empty_like(rew)
    converged, residual, iterations = False, np.inf, 0
    for iterations in range(1, max_iter + 1):
        np.take(values, nxt, out=q)
        q *= gamma
        q += rew
        backup = q.max(axis=0)
        residual = float(np.abs(backup - values).max())
        if progress is not None and progress.due():
            progress.say(f"value iteration {iterations}: residual {residual:.3g} (tol {tol:g})")
        if residual <= tol:
            converged = True
            break
        if iterations < max_iter:  # else keep the values that q and residual describe
            values = backup
    policy = q.argmax(axis=0)
    return values, q.T, policy, None, iterations, converged, residual, None


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """:class:`UAVConfig` field overrides from ``FIELD=VALUE`` items (``sb3-d3ql solve --set``).

    ``VALUE`` is read as a Python literal (``500``, ``0.5``, ``(0.1, 0.25, 0.6, 0.15)``,
    ``None``, ``False``), otherwise kept as the string; :class:`UAVConfig` validates it.

    :raises ValueError: an item without ``=``, a name that is not a field (naming the
        accepted ones) or a field given twice.
    """
    names = [f.name for f in dataclasses.fields(UAVConfig)]
    overrides: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set items must be FIELD=VALUE, got {item!r}")
        if key not in names:
            raise ValueError(
                f"--set {item!r}: UAVConfig has no field {key!r}; accepted: {names}"
                + field_hint(key)
            )
        if key in overrides:
            raise ValueError(f"--set gives the field {key!r} twice")
        try:
            overrides[key] = ast.literal_eval(text.strip())
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            overrides[key] = text.strip()
    return overrides


def main(argv: list[str] | None = None) -> int:
    """``sb3-d3ql solve``: print the exact optimum of a scenario (see ``--help``).

    Exit code 0 if converged, 1 if not, 2 for a bad argument (one line on stderr).
    """
    import argparse
    import json

    parser = argparse.ArgumentParser(
        prog="sb3-d3ql solve",
        description="Exact optimum (DP) of a UAV scenario; prints a JSON report on stdout and "
        "progress on stderr.",
        epilog="Example: sb3-d3ql solve --scenario M_T1 --set E=500 t_b=20 v_r=2.0",
    )
    parser.add_argument("--scenario", default="M_S", help="M_S, M_T1 or M_T2 (default M_S)")
    parser.add_argument(
        "--set",
        nargs="+",
        action="extend",
        default=[],
        metavar="FIELD=VALUE",
        help="override UAVConfig fields of the scenario, e.g. --set E=500 t_b=20 v_r=2.0 "
        "'p=(0.1, 0.25, 0.3, 0.15)' r_b_floor=None; any field of envs.UAVConfig (E, t_b, v_r, "
        "p, speeds, costs, omega, w1 .. w6, c, ...); VALUE is a Python literal (else a string)",
    )
    parser.add_argument("--criterion", choices=("average", "discounted"), default="average")
    parser.add_argument("--gamma", type=float, default=None, help="discount (discounted only)")
    parser.add_argument("--tol", type=float, default=1e-8)
    parser.add_argument("--no-return", action="store_true", help="the NoRA variant")
    parser.add_argument(
        "--max-states",
        type=int,
        default=DEFAULT_MAX_STATES,
        metavar="N",
        help=f"refuse a problem of more than N states (default {DEFAULT_MAX_STATES:,}, about "
        "330 MiB at the peak); the report's n_states is the count",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="no progress lines on stderr (about one a second)"
    )
    parser.add_argument(
        "--evaluate-slots",
        type=int,
        default=0,
        help="also simulate the policy over this many slots (envs.evaluate; 0: no simulation)",
    )
    args = parser.parse_args(argv)
    if args.evaluate_slots < 0:
        parser.error(
            f"argument --evaluate-slots: must be an integer >= 0, got {args.evaluate_slots}"
        )
    try:
        overrides = parse_overrides(args.set)
        config = UAVConfig.scenario(args.scenario, **overrides)
        result = solve(
            config,
            args.criterion,
            gamma=args.gamma,
            tol=args.tol,
            allow_return=False if args.no_return else None,
            max_states=args.max_states,
            verbose=not args.quiet,
        )
    except ValueError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    report = {
        "scenario": result.config.name,
        "overrides": overrides,
        "allow_return": result.config.allow_return,
        "criterion": result.criterion,
        "gamma": result.gamma,
        "n_states": result.table.n_states,
        "gain": result.gain,
        "gain_bounds": result.gain_bounds,
        "policy_average_reward": result.policy_gain(),
        "iterations": result.iterations,
        "converged": result.converged,
        "residual": result.residual,
        "seconds": round(result.seconds, 3),
    }
    if args.evaluate_slots > 0:
        from envs.evaluation import evaluate

        simulated = evaluate(result.policy, result.config, n_slots=args.evaluate_slots)
        report["simulated"] = simulated.as_dict()
    print(json.dumps(report, indent=2, default=str))
    return 0 if result.converged else 1

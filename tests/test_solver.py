"""The exact solver against the real env, brute force, the Bellman equation and evaluate()."""

from __future__ import annotations

import numpy as np
import pytest

from envs import UAVConfig, UAVDataCollectionEnv, evaluate, fixed_speed_policies, solve
from envs.solver import build_transition_table, evaluate_deterministic, policy_gain

#: A 4 m square loop with two 2 m zones: t_e = (2, 4, 6, 4) slots, 36 reachable states.
TINY = UAVConfig(
    waypoints=((0, 0), (1, 0), (1, 1), (0, 1)),
    zone_lengths=(2, 2),
    p=(0.2, 0.9),
    speeds=(1, 2),
    costs=(1, 2),
    E=5,
    t_b=2,
    c=3.0,
)


def _key(state: tuple[int, int, int]) -> tuple[int, int, int]:
    """The env's ``(s, e, slots_left)``, with the (irrelevant) energy dropped while replenishing."""
    s, e, k = state
    return (s, -1, k) if k else (s, e, 0)


def env_graph(config: UAVConfig) -> dict[tuple, list[tuple[tuple, float]]]:
    """Every state reachable from ``(0, E)`` -> ``[(next state, expected reward)]`` per action.

    Built only by stepping the real environment from each state (set through its private
    state attributes); the expected reward replaces the sampled packet by its probability.
    """
    env = UAVDataCollectionEnv(config)
    env.reset(seed=0)
    graph: dict[tuple, list[tuple[tuple, float]]] = {}
    frontier = [(0, config.E, 0)]
    while frontier:
        state = frontier.pop()
        if state in graph:
            continue
        outcomes = []
        for action in range(config.n_actions):
            s, e, k = state
            env._s, env._e, env._slots_left = s, (0 if k else e), k
            _, reward, _, _, info = env.step(action)
            flew = info["energy_used"] > 0
            expected = reward + config.w1 * (flew * env.model.p[s] - info["packets"])
            outcomes.append((_key(env.state), expected))
        graph[state] = outcomes
        frontier.extend(nxt for nxt, _ in outcomes)
    return graph


def brute_force_gain(graph: dict[tuple, list[tuple[tuple, float]]], start: tuple) -> float:
    """Best average reward from ``start`` over all deterministic stationary policies.

    A stationary deterministic policy's trajectory is a simple path that closes into a cycle;
    the depth-first search enumerates every such path (one action per state on it) and
    returns the best cycle mean.
    """
    best = -np.inf
    path_rewards: list[float] = []
    position: dict[tuple, int] = {}
    stack = [(start, iter(dict.fromkeys(graph[start])))]
    position[start] = 0
    while stack:
        state, choices = stack[-1]
        step = next(choices, None)
        if step is None:
            stack.pop()
            del position[state]
            if path_rewards:
                path_rewards.pop()
            continue
        nxt, reward = step
        if nxt in position:
            cycle = [*path_rewards[position[nxt] :], reward]
            best = max(best, sum(cycle) / len(cycle))
            continue
        path_rewards.append(reward)
        position[nxt] = len(stack)
        stack.append((nxt, iter(dict.fromkeys(graph[nxt]))))
    return best


def table_state(table, key: tuple) -> int:
    """Index in the solver's table of an env state key from :func:`env_graph`."""
    s, e, k = key
    if k == 0:
        return int(table.working_index(s, e))
    return int(table.countdown_start[s] + k - 1)


@pytest.mark.parametrize(
    "config",
    [TINY, TINY.replace(allow_return=False), UAVConfig.source(E=30, t_b=3)],
    ids=["tiny", "tiny-NoRA", "M_S-E30"],
)
def test_transition_table_matches_env_step(config: UAVConfig) -> None:
    table = build_transition_table(config)
    graph = env_graph(config)
    assert len(graph) > 0
    for key, outcomes in graph.items():
        x = table_state(table, key)
        for action, (nxt, expected) in enumerate(outcomes):
            assert table.next_state[x, action] == table_state(table, nxt), (key, action)
            assert table.reward[x, action] == pytest.approx(expected, abs=1e-12), (key, action)


@pytest.mark.parametrize("allow_return", [True, False], ids=["with-return", "NoRA"])
def test_average_gain_equals_brute_force(allow_return: bool) -> None:
    config = TINY.replace(allow_return=allow_return)
    exact = brute_force_gain(env_graph(config), (0, config.E, 0))
    result = solve(config)
    assert result.converged
    assert result.gain == pytest.approx(exact, abs=1e-9)
    lower, upper = result.gain_bounds
    assert lower - 1e-12 <= exact <= upper + 1e-12
    assert upper - lower <= result.tol


def test_returns_pay_on_tiny_case() -> None:
    # The case is chosen so that voluntary returns matter: NoRA must be strictly worse.
    assert solve(TINY).gain > solve(TINY, allow_return=False).gain + 0.1


def _simulation_tolerance(result, n_slots: int) -> float:
    """Sampling error of an n-slot average plus its transient.

    The trajectory of a deterministic policy does not depend on the packets, so the sum of
    rewards is ``n g + h(x_0) - h(x_n)`` plus ``w1 * (packets - expected packets)``: a sum of
    ``n`` independent Bernoulli deviations, standard deviation <= ``w1 * 0.5 * sqrt(n)``.
    Allow 5 standard deviations (a normal tail of 6e-7) and the transient ``span(h) / n``.
    """
    table = result.table
    rows = np.arange(table.n_states)
    policy = np.zeros(table.n_states, dtype=np.int64)
    policy[: table.n_working] = result.actions.ravel()
    _, bias = evaluate_deterministic(table.next_state[rows, policy], table.reward[rows, policy])
    w1 = result.config.w1
    return 5 * w1 * 0.5 / np.sqrt(n_slots) + np.ptp(bias) / n_slots


def test_optimal_policy_in_env_matches_gain_tiny() -> None:
    result = solve(TINY)
    n_slots = 40_000
    simulated = evaluate(result.policy, TINY, n_slots=n_slots, seed=3).average_reward
    assert abs(simulated - result.gain) <= _simulation_tolerance(result, n_slots)


def test_source_optimum_beats_baselines_and_nora() -> None:
    config = UAVConfig.source()
    result = solve(config)
    nora = solve(config, allow_return=False)
    assert result.converged and nora.converged
    assert np.ptp(result.gain_by_state) <= result.tol  # every state can reach the optimum
    # No voluntary-return policy can beat the optimum over a superset of policies.
    assert nora.gain <= result.gain + result.tol
    # Nor can a fixed-speed baseline or the discount-optimal policy (exact averages).
    shape = result.actions.shape
    for baseline in fixed_speed_policies(config).values():
        assert policy_gain(result.table, np.full(shape, baseline.action)) <= result.gain
    assert result.policy_gain() == pytest.approx(result.gain, abs=1e-12)
    # The policy, played in the real environment, earns the gain.
    n_slots = 60_000
    simulated = evaluate(result.policy, config, n_slots=n_slots, seed=0).average_reward
    assert abs(simulated - result.gain) <= _simulation_tolerance(result, n_slots)


@pytest.mark.parametrize("gamma", [0.5, 0.95])
def test_discounted_values_satisfy_bellman_equation(gamma: float) -> None:
    tol = 1e-7
    result = solve(TINY, "discounted", gamma=gamma, tol=tol)
    assert result.converged and result.residual <= tol
    assert result.gain is None and result.gain_bounds is None

    def value(key: tuple) -> float:
        s, e, k = key
        return result.values[s, e] if k == 0 else result.countdown_values[s, k - 1]

    for key, outcomes in env_graph(TINY).items():
        backup = max(r + gamma * value(nxt) for nxt, r in outcomes)
        assert abs(backup - value(key)) <= tol, key
        if key[2] == 0:
            q = [r + gamma * value(nxt) for nxt, r in outcomes]
            np.testing.assert_allclose(result.q(key[0], key[1]), q, atol=1e-12)
            assert result.action(key[0], key[1]) == int(np.argmax(result.q(key[0], key[1])))


def test_discount_optimal_policy_is_no_better_than_the_average_optimum() -> None:
    optimum = solve(TINY).gain
    for gamma in (0.3, 0.9):
        discounted = solve(TINY, "discounted", gamma=gamma)
        assert discounted.policy_gain() <= optimum + 1e-12
    with pytest.raises(ValueError, match="actions must have shape"):
        policy_gain(discounted.table, np.zeros((2, 2), dtype=int))
    with pytest.raises(ValueError, match="actions must be in"):
        policy_gain(discounted.table, np.full(discounted.actions.shape, 7))


def test_average_q_values_are_relative_values() -> None:
    result = solve(TINY)
    # max_a q(s, e, a) = h(s, e) at the optimum (the average optimality equation).
    np.testing.assert_allclose(result.q_values.max(axis=-1), result.values, atol=1e-9)
    chosen = np.take_along_axis(result.q_values, result.actions[..., None], axis=-1)[..., 0]
    np.testing.assert_allclose(chosen, result.values, atol=1e-9)


def test_iteration_cap_reports_not_converged() -> None:
    result = solve(UAVConfig.source(E=60), max_iter=1)
    assert result.iterations == 1 and not result.converged
    discounted = solve(TINY, "discounted", gamma=0.9, max_iter=3)
    assert discounted.iterations == 3 and not discounted.converged
    assert discounted.residual > discounted.tol


def test_policy_predict_shapes_and_state_mapping() -> None:
    result = solve(TINY)
    policy = result.policy
    env = UAVDataCollectionEnv(TINY)
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    assert action.shape == () and state is None
    assert int(action) == result.action(0, TINY.E)
    # A batch, a float64 copy (nearest-point path) and a replenishing observation.
    batch = np.stack([obs, obs.astype(np.float64) + 1e-6, -np.ones(3)])
    actions, _ = policy.predict(batch)
    assert actions.shape == (3,)
    assert actions[0] == actions[1] == result.action(0, TINY.E)
    s, e, working = policy.states(batch)
    assert list(working) == [True, True, False]
    assert list(s[:2]) == [0, 0] and list(e[:2]) == [TINY.E, TINY.E]
    with pytest.raises(ValueError, match="observation must have shape"):
        policy.predict(np.zeros((2, 4)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"criterion": "total"}, "criterion must be"),
        ({"criterion": "discounted"}, "gamma must be a number in"),
        ({"criterion": "discounted", "gamma": 1.0}, "gamma must be a number in"),
        ({"criterion": "discounted", "gamma": 0.0}, "gamma must be a number in"),
        ({"gamma": 0.9}, "gamma must be None"),
        ({"tol": 0}, "tol must be a number > 0"),
        ({"tol": -1e-3}, "tol must be a number > 0"),
        ({"max_iter": 0}, "max_iter must be an integer >= 1"),
        ({"max_iter": 2.5}, "max_iter must be an integer >= 1"),
        ({"allow_return": "no"}, "allow_return must be"),
    ],
)
def test_invalid_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        solve(TINY, **kwargs)


def test_invalid_config() -> None:
    with pytest.raises(ValueError, match="config must be"):
        solve(42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown scenario"):
        solve("M_X")


def test_cli_solve(capsys) -> None:
    import json

    from sb3_d3ql.cli import main

    code = main(["solve", "--scenario", "M_T1", "--criterion", "discounted", "--gamma", "0.5"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["converged"] and report["gain"] is None
    assert report["scenario"] == "M_T1" and report["gamma"] == 0.5
    with pytest.raises(SystemExit):
        main(["solve", "--criterion", "discounted"])  # no gamma
    assert "gamma must be a number in (0, 1)" in capsys.readouterr().err

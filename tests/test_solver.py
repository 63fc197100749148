"""The exact solver against the real env, brute force, the Bellman equation and evaluate()."""

from __future__ import annotations

import numpy as np
import pytest

import envs.solver
from envs import UAVConfig, UAVDataCollectionEnv, evaluate, fixed_speed_policies, solve
from envs.solver import (
    DEFAULT_MAX_STATES,
    build_transition_table,
    evaluate_deterministic,
    policy_gain,
    state_count,
)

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


@pytest.mark.slow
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
        ({"max_states": 0}, r"max_states must be an integer >= 1 or None, got 0"),
        ({"max_states": 1e6}, r"max_states must be an integer >= 1 or None"),
        ({"verbose": "yes"}, r"verbose must be True or False, got 'yes'"),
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


# ---------------------------------------------------------------- size guard and progress
def _never_built(config):
    raise AssertionError("the transition table of a refused problem must not be built")


def test_state_count_is_the_size_of_the_table() -> None:
    for config in (TINY, UAVConfig.source(E=30, t_b=3), UAVConfig.trajectory(v_r=2.0)):
        working, countdown = state_count(config)
        table = build_transition_table(config)
        assert (working, working + countdown) == (table.n_working, table.n_states)


def test_a_large_E_is_refused_up_front_naming_E_the_limit_and_how_to_raise_it(monkeypatch):
    monkeypatch.setattr(envs.solver, "build_transition_table", _never_built)
    config = UAVConfig.source(E=100_000)
    n_states = sum(state_count(config))
    assert n_states > DEFAULT_MAX_STATES
    with pytest.raises(ValueError) as refused:
        solve(config)
    message = str(refused.value)
    assert f"the MDP has {n_states:,} states" in message
    assert "E = 100,000 units" in message and f"max_states = {DEFAULT_MAX_STATES:,}" in message
    assert "max_states=N" in message and "--max-states N" in message
    # The E it proposes is the largest that fits.
    largest = int(message.split("lower E to at most ")[1].split(" ")[0].replace(",", ""))
    assert sum(state_count(config.replace(E=largest))) <= DEFAULT_MAX_STATES
    assert sum(state_count(config.replace(E=largest + 1))) > DEFAULT_MAX_STATES


def test_max_states_is_the_largest_problem_solved() -> None:
    n_states = sum(state_count(TINY))
    assert solve(TINY, max_states=n_states).table.n_states == n_states
    with pytest.raises(ValueError, match=rf"more than max_states = {n_states - 1}: lower E"):
        solve(TINY, max_states=n_states - 1)
    big = UAVConfig.source(E=4_500)  # above the default limit
    with pytest.raises(ValueError, match="max_states"):
        solve(big, max_iter=1)
    unlimited = solve(big, "discounted", gamma=0.5, max_iter=1, max_states=None)
    assert unlimited.table.n_states == sum(state_count(big))


def test_a_problem_of_countdown_states_names_t_b_and_v_r(monkeypatch):
    monkeypatch.setattr(envs.solver, "build_transition_table", _never_built)
    config = UAVConfig.source(t_b=50_000)
    with pytest.raises(ValueError, match=r"countdown states alone .*t_b = 50000 slots, v_r = 1.0"):
        solve(config)


@pytest.mark.parametrize(
    ("criterion", "gamma", "step"),
    [("average", None, "policy iteration"), ("discounted", 0.9, "value iteration")],
)
def test_verbose_reports_the_size_every_iteration_and_the_outcome(
    capsys, monkeypatch, criterion, gamma, step
) -> None:
    result = solve(TINY, criterion, gamma=gamma)
    assert capsys.readouterr() == ("", "")  # silent by default
    monkeypatch.setattr(envs.solver._Progress, "due", lambda self: True)  # no throttling
    verbose = solve(TINY, criterion, gamma=gamma, verbose=True)
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == "" and all(line.startswith("solve: ") for line in lines)
    assert f"{verbose.table.n_states:,} states" in lines[0] and criterion in lines[0]
    steps = [line for line in lines if line.startswith(f"solve: {step} ")]
    assert len(steps) == verbose.iterations == result.iterations
    assert lines[-1].startswith(f"solve: converged after {verbose.iterations} iterations")
    if criterion == "average":
        assert ": 0 actions improved" in steps[-1]  # the last one changes nothing
        assert f"gain at (0, E) {verbose.gain:.9g}" in steps[-1]
    else:
        assert f"residual {verbose.residual:.3g}" in steps[-1]


def test_progress_lines_are_throttled(capsys) -> None:
    # The default throttle: at most one line a second, plus the first and the last.
    result = solve(UAVConfig.source(E=60), verbose=True)
    lines = capsys.readouterr().err.splitlines()
    assert result.iterations > 10
    assert 2 <= len(lines) <= 2 + result.seconds + 1


def test_cli_solve_takes_config_overrides(capsys) -> None:
    import json

    from sb3_d3ql.cli import main

    argv = ["solve", "--quiet", "--scenario", "M_T1", "--set", "E=40", "t_b=3", "--set"]
    code = main([*argv, "p=(0.5, 0.2)", "r_b_floor=None"])
    out, err = capsys.readouterr()
    report = json.loads(out)
    config = UAVConfig.trajectory(E=40, t_b=3, p=(0.5, 0.2), r_b_floor=None)
    expected = solve(config)
    assert code == 0 and err == ""
    assert report["overrides"] == {"E": 40, "t_b": 3, "p": [0.5, 0.2], "r_b_floor": None}
    assert report["n_states"] == expected.table.n_states == sum(state_count(config))
    assert report["gain"] == pytest.approx(expected.gain, abs=1e-12)


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["tb=20"], r"--set 'tb=20': UAVConfig has no field 'tb'; accepted: \['waypoints'"),
        (["E=abc"], r"UAVConfig.E must be an integer, got 'abc'"),
        (["E500"], r"--set items must be FIELD=VALUE, got 'E500'"),
        (["E=5", "E=6"], r"--set gives the field 'E' twice"),
        (["speeds=(1, 5, 3)"], r"UAVConfig.speeds must be strictly increasing"),
        (["r_b_floor=low"], r"UAVConfig.r_b_floor must be a finite number or None, got 'low'"),
        (["E=100000"], r"lower E to at most [\d,]+ here, or raise the limit .*--max-states N"),
    ],
)
def test_cli_solve_refuses_bad_overrides_in_one_line(capsys, items, message) -> None:
    import re

    from sb3_d3ql.cli import main

    with pytest.raises(SystemExit) as exited:
        main(["solve", "--quiet", "--set", *items])
    out, err = capsys.readouterr()
    assert exited.value.code == 2 and out == ""
    assert len(err.splitlines()) == 1 and err.startswith("sb3-d3ql solve: error: ")
    assert re.search(message, err), err


def test_cli_max_states(capsys) -> None:
    from sb3_d3ql.cli import main

    n_states = sum(state_count(UAVConfig.trajectory(E=10)))
    argv = ["solve", "--quiet", "--scenario", "M_T1", "--set", "E=10", "--max-states"]
    assert main([*argv, str(n_states)]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main([*argv, str(n_states - 1)])
    assert f"more than max_states = {n_states - 1:,}" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("s", "e", "message"),
    [(-1, 3, "s must be an integer in"), (None, 3, "s must be"), (0, -1, "e must be"),
     (0, 3.0, "e must be"), (True, 0, "s must be")],
)  # fmt: skip
def test_q_and_action_refuse_a_state_outside_the_working_states(s, e, message):
    result = solve(TINY)
    with pytest.raises(ValueError, match=message):
        result.q(s, e)
    with pytest.raises(ValueError, match=message):
        result.action(s, e)
    last = (TINY.loop_length - 1, TINY.E)
    assert result.action(*last) == int(np.argmax(result.q(*last)))
    with pytest.raises(
        ValueError, match=rf"s must be an integer in \[0, {last[0]}\], got {last[0] + 1}"
    ):
        result.q(last[0] + 1, 0)
    with pytest.raises(
        ValueError, match=rf"e must be an integer in \[0, {last[1]}\], got {last[1] + 1}"
    ):
        result.action(0, last[1] + 1)

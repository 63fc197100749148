"""The exact optimum of the decision view (envs.decision_solver)."""

from __future__ import annotations

import numpy as np
import pytest

from envs import UAVConfig, UAVDataCollectionEnv, solve, solve_decisions
from envs.decision_solver import build_decision_table, decision_policy_gain
from envs.wrappers import DecisionWrapper

# A small loop with deterministic packets (p 0 or 1), so rewards can be compared exactly.
SMALL = UAVConfig.source(E=60, p=(1.0, 0.0, 1.0, 0.0), t_b=3, v_r=2.0)


# Zones that 15-m segments do not divide.
UNEVEN = SMALL.replace(zone_lengths=(50, 70, 60, 60))


@pytest.mark.parametrize(("config", "zone_ends"), [(SMALL, False), (UNEVEN, False), (UNEVEN, True)])
@pytest.mark.parametrize("in_decision", [False, True])
@pytest.mark.parametrize("segment", [5, 15])
def test_each_decision_ends_where_the_decision_wrapper_ends_it(
    segment, in_decision, config, zone_ends
):
    table = build_decision_table(config, segment, in_decision, zone_ends)
    slots = table.slots
    rng = np.random.default_rng(0)
    E = config.E
    for _ in range(60):
        s, e = int(rng.integers(config.loop_length)), int(rng.integers(0, E + 1))
        for action in range(config.n_actions):
            env = DecisionWrapper(UAVDataCollectionEnv(config), segment=segment, gamma=1.0,
                                  forced_returns_in_decision=in_decision,
                                  zone_ends=zone_ends)  # fmt: skip
            env.reset(seed=0, options={"state": (s, e)})
            _, _, _, _, info = env.step(action)
            x = int(slots.working_index(s, e))
            assert info["slots"] == table.duration[x, action]
            assert info["slot_reward_sum"] == pytest.approx(table.reward[x, action])
            s_next, e_next, slots_left = env.unwrapped.state
            assert slots_left == 0
            assert table.next_state[x, action] == slots.working_index(s_next, e_next)


def test_one_metre_decisions_have_the_per_slot_optimum():
    # Every speed decision lasts one slot: the decision view is the per-slot MDP.
    assert solve_decisions(SMALL, segment=1).gain == pytest.approx(solve(SMALL).gain, abs=1e-9)


def test_longer_decisions_are_a_restriction_and_the_optimum_is_a_cycle_ratio():
    table = build_decision_table(SMALL, 15)
    found = solve_decisions(SMALL, segment=15)
    start = int(table.slots.working_index(0, SMALL.E))
    assert found.gain <= solve(SMALL).gain + 1e-9
    assert found.gain == pytest.approx(decision_policy_gain(table, found.policy, start))
    # No single-speed decision policy does better.
    for action in range(SMALL.n_actions):
        policy = np.full(table.slots.n_states, action)
        assert decision_policy_gain(table, policy, start) <= found.gain + 1e-9


@pytest.mark.parametrize("config", [SMALL, UAVConfig.source()])
def test_forced_returns_in_the_decision_lose_no_choice(config):
    # An empty battery offers none: the optimum of the decision view is the same, while
    # the decisions that end at an empty battery change.
    plain, merged = (build_decision_table(config, 15, in_decision) for in_decision in (False, True))
    assert (plain.duration != merged.duration).any()
    gains = [solve_decisions(config, 15, forced_returns_in_decision=v).gain for v in (False, True)]
    assert gains[1] == pytest.approx(gains[0], abs=1e-9)


def test_zone_ends_lift_the_ceiling_of_segments_that_miss_the_zone_boundaries():
    # M_T1's 80-m zones: 15-m segments from the station miss the boundary at 80 m
    config = UAVConfig.trajectory()
    plain, ends = (solve_decisions(config, 15, zone_ends=z).gain for z in (False, True))
    assert plain < ends <= solve(config).gain + 1e-9
    assert solve_decisions(SMALL, 15, zone_ends=True).gain == pytest.approx(
        solve_decisions(SMALL, 15).gain, abs=1e-12
    )


def test_a_bad_segment_is_refused():
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="segment"):
            build_decision_table(SMALL, bad)


def test_the_representation_benchmarks_targets_are_the_discounted_decision_values():
    """``benchmarks/representation.py`` fits the network to these: they satisfy the discounted
    decision Bellman equation, and their greedy decisions are the decision view's optimum on a
    small loop with deterministic packets."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "representation.py"
    spec = importlib.util.spec_from_file_location("representation", path)
    representation = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(representation)
    q, table = representation.exact_q(SMALL)
    n = table.slots.n_working
    bootstrap = representation.GAMMA ** table.duration[:n] * q.max(axis=1)[table.next_state[:n]]
    np.testing.assert_allclose(q, table.reward[:n] + bootstrap, atol=1e-6)
    policy = np.full(table.slots.n_states, 1, dtype=np.int64)
    policy[:n] = q.argmax(axis=1)
    start = int(table.slots.working_index(0, SMALL.E))
    gain = decision_policy_gain(table, policy, start)
    assert gain == pytest.approx(solve_decisions(SMALL, segment=15).gain, rel=1e-3)

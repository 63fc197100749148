"""UAVConfig: defaults (Table I), presets, overrides and validation errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envs import SCENARIOS, UAVConfig


def test_defaults_are_table_one_and_the_source_scenario():
    cfg = UAVConfig()
    assert cfg == UAVConfig.source()
    assert (cfg.omega, cfg.w1, cfg.w2, cfg.E, cfg.t_b, cfg.v_r) == (1, 1, 0.3226, 300, 10, 1)
    assert (cfg.c, cfg.w3, cfg.w5, cfg.w4, cfg.w6) == (5, 0.5, 0.5, 0.022, 0.2)
    assert cfg.p == (0.1, 0.25, 0.6, 0.15) and cfg.loop_length == 240
    assert cfg.speeds == (1, 3, 5) and cfg.costs == (2, 3, 4) and cfg.n_actions == 4


def test_target_scenarios():
    t1, t2 = UAVConfig.trajectory(), UAVConfig.arrival()
    assert t1.loop_length == 160 and t1.zone_lengths == (80, 80) and t1.p == (0.1, 0.25)
    assert t2.waypoints == UAVConfig().waypoints and t2.p == (0.6, 0.15, 0.1, 0.25)
    assert set(SCENARIOS) == {"M_S", "M_T1", "M_T2"}
    assert UAVConfig.scenario("m_t2") == t2


def test_overrides_give_validated_copies():
    cfg = UAVConfig.source(t_b=20)
    assert cfg.t_b == 20 and UAVConfig().t_b == 10
    assert cfg.replace(E=100).E == 100
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.t_b = 5


def test_lists_are_stored_as_tuples_and_configs_hash():
    cfg = UAVConfig(p=[0.1, 0.25, 0.6, 0.15], waypoints=[[0, 0], [60, 0], [60, 60], [0, 60]])
    assert cfg == UAVConfig() and hash(cfg) == hash(UAVConfig())


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"p": (0.1, 0.25, 1.5, 0.15)}, r"p\[2\] must be in \[0, 1\], got 1.5"),
        ({"p": (0.1, 0.2)}, r"p must hold one probability per zone \(4\)"),
        ({"zone_lengths": (60, 60, 60, 50)}, r"zone_lengths must sum to the loop length 240"),
        ({"zone_lengths": (0, 120, 60, 60)}, r"zone_lengths must be integers >= 1"),
        ({"zone_lengths": (60.5, 59.5, 60, 60)}, r"zone_lengths\[0\] must be an integer"),
        ({"speeds": (1, 3)}, r"speeds and UAVConfig.costs must have the same length"),
        ({"speeds": (0, 3, 5)}, r"speeds\[0\] must be an integer >= 1"),
        ({"costs": (2, -3, 4)}, r"costs\[1\] must be an integer >= 1"),
        (
            {"speeds": (1, 5, 3)},
            r"speeds must be strictly increasing .*speeds\[2\] must be > speeds\[1\] = 5 m/slot, "
            r"got 3",
        ),
        ({"speeds": (1, 3, 3)}, r"speeds\[2\] must be > speeds\[1\] = 3 m/slot, got 3"),
        (
            {"costs": (2, 4, 3)},
            r"costs must not decrease .*costs\[2\] must be >= costs\[1\] = 4 units/slot, got 3",
        ),
        (
            {"speeds": (1, 3, 241)},
            r"speeds\[2\] must be an integer >= 1 and <= the loop length L = 240 \(m/slot\), "
            r"got 241",
        ),
        (
            {"waypoints": ((0, 0), (2, 0)), "zone_lengths": (4,), "p": (0.5,)},
            r"speeds\[2\] must be an integer >= 1 and <= the loop length L = 4 \(m/slot\), got 5",
        ),
        ({"E": 0}, r"E must be an integer >= 1, got 0"),
        ({"E": 10.5}, r"E must be an integer, got 10.5"),
        ({"t_b": -1}, r"t_b must be an integer >= 0"),
        ({"v_r": 0}, r"v_r must be a finite number > 0, got 0"),
        (
            {"area_size": 10.0},
            r"area_size must be >= every \|x\| and \|y\| of the waypoints \(60 m\)",
        ),
        ({"v_r": float("nan")}, r"v_r must be a finite number > 0"),
        ({"area_size": -1.0}, r"area_size must be a finite number > 0"),
        ({"w2": float("inf")}, r"w2 must be a finite number"),
        ({"waypoints": ((0, 0),)}, r"waypoints must hold at least 2 points"),
        (
            {"waypoints": ((0, 0), (10.25, 0)), "zone_lengths": (21,), "p": (0.1,)},
            r"loop length must be a positive whole number of metres, got 20.5 m",
        ),
        ({"waypoints": ((0, 0), (1, 1), (2, 0))}, r"loop length must be a positive whole number"),
        ({"waypoints": "abc"}, r"waypoints must be a sequence"),
        ({"station": (0, 0, 0)}, r"station must be an \(x, y\) pair"),
        ({"allow_return": "no"}, r"allow_return must be True or False"),
        ({"r_b_floor": float("-inf")}, r"r_b_floor must be a finite number or None"),
        ({"r_b_floor": "low"}, r"r_b_floor must be a finite number or None, got 'low'"),
        ({"v_r": True}, r"v_r must be a finite number > 0, got True"),
        ({"w1": "1"}, r"w1 must be a finite number, got '1'"),
        ({"p": (None, 0.2, 0.3, 0.4)}, r"p\[0\] must be a number in \[0, 1\], got None"),
        ({"station": (1, "a")}, r"station must be an \(x, y\) pair of finite numbers \(metres"),
        ({"station": (float("nan"), 0)}, r"station must be an \(x, y\) pair of finite numbers"),
        (
            {"waypoints": ((0, 0), (float("inf"), 0), (0, 60))},
            r"waypoints must be \(x, y\) pairs of f",
        ),
        ({"t_b": 2**62}, r"t_b \+ 2 \* \(the farthest return flight, .* at most 1000000000 slots"),
        ({"v_r": 1e-17}, r"at most 1000000000 slots, got t_b=10, v_r=1e-17"),
        ({"E": np.True_}, r"E must be an integer, got np.True_"),
        ({"E": "300"}, r"E must be an integer, got '300'"),
        ({"speeds": ("1", "3", "5")}, r"speeds\[0\] must be an integer, got '1'"),
        ({"w4": 3.0, "r_b_floor": None}, r"r_b_floor=None: the return reward \(Eq. 4\) overflow"),
    ],
)
def test_invalid_values_name_the_field_and_the_accepted_range(overrides, message):
    with pytest.raises(ValueError, match=message):
        UAVConfig(**overrides)


def test_a_loop_that_retraces_its_path_is_refused_one_that_crosses_itself_is_not():
    # Out and back along a segment: each point of it is two positions with one observation.
    with pytest.raises(ValueError, match=r"the loop passes 10 m of its path twice"):
        UAVConfig(waypoints=((0, 0), (5, 0)), zone_lengths=(5, 5), p=(0.5, 0.0))
    with pytest.raises(ValueError, match=r"passes 60 m of its path twice"):  # a spur of 30 m
        UAVConfig(waypoints=((0, 0), (60, 0), (90, 0), (60, 0), (60, 60), (0, 60)),
                  zone_lengths=(300,), p=(0.5,))  # fmt: skip
    eight = UAVConfig(waypoints=((0, 0), (30, 40), (30, 0), (0, 40)), zone_lengths=(180,),
                      p=(0.5,))  # fmt: skip
    assert eight.loop_length == 180  # a figure eight meets itself at one point


def test_the_speed_and_cost_bounds_are_inclusive_where_the_model_allows():
    # One lap per slot is the fastest speed; equal costs for two levels are allowed.
    cfg = UAVConfig(speeds=(1, 3, 240), costs=(2, 2, 4))
    assert cfg.speeds == (1, 3, 240) and cfg.costs == (2, 2, 4)
    assert cfg.model.speeds.tolist() == [1, 3, 240]


def test_a_scenario_takes_a_name_override():
    assert UAVConfig.scenario("m_t1", name="mine", E=50).name == "mine"
    assert UAVConfig.scenario("M_T1", E=50).replace(name="mine") == UAVConfig.scenario(
        "M_T1", name="other", E=50
    )  # the name is not part of the dynamics

"""The UAV data-collection model's parameters: one validated, frozen configuration object.

Every number of the model described in ``docs/model.md`` (Table I and Section V of Chu et al.,
IEEE Internet of Things Journal 10(7), 2023) is a default here; the environment, the exact
solver, the baselines and every experiment read it from a :class:`UAVConfig`, never from a
literal of their own.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from envs.model import UAVModel, points_along, return_reward

#: The longest battery replacement accepted (``t_b`` plus the return flights), slots.
MAX_REPLACEMENT_SLOTS = 10**9
#: Waypoints of the source loop ``M_S`` (metres): a 60 m square starting at the station.
SQUARE_60 = ((0.0, 0.0), (60.0, 0.0), (60.0, 60.0), (0.0, 60.0))
#: Waypoints of the target loop ``M_T1`` (metres): a 40 m square starting at the station.
SQUARE_40 = ((0.0, 0.0), (40.0, 0.0), (40.0, 40.0), (0.0, 40.0))


def _as_tuple(value: Any, name: str) -> tuple:
    if isinstance(value, (str, bytes)):
        raise ValueError(f"UAVConfig.{name} must be a sequence, got {value!r}")
    try:
        return tuple(value)
    except TypeError:
        raise ValueError(f"UAVConfig.{name} must be a sequence, got {value!r}") from None


@dataclass(frozen=True)
class UAVConfig:
    """Parameters of the UAV MDP (``docs/model.md``); ``UAVConfig()`` is the source ``M_S``.

    Units: one time slot is 1 s; distances in metres; speeds in m/slot; energy in integer
    units. Sequences may be given as lists (e.g. from YAML); they are stored as tuples.

    :param waypoints: corners of the closed loop flown by the UAV, metres, ``(x, y)`` pairs;
        the loop starts at ``waypoints[0]`` and returns to it. Its length ``L`` must be a whole
        number of metres (positions are integer arc lengths ``s in {0..L-1}``).
    :param zone_lengths: lengths (metres, integers) of the consecutive zones along the loop;
        they must sum to ``L``.
    :param p: packet arrival probability of each zone (one per zone), in [0, 1].
    :param station: position ``(x, y)`` of the charging station, metres.
    :param speeds: speed of each level ``k = 1..A``, m/slot: integers in ``[1, L]``, strictly
        increasing (level 1 is the slowest).
    :param costs: energy cost ``m_k`` of each speed level, units/slot: integers >= 1, one per
        speed, non-decreasing (a faster level never costs less per slot).
    :param E: battery capacity, energy units (integer >= 1).
    :param t_b: battery replacement time at the station, slots (integer >= 0).
    :param v_r: return (and way back) speed, m/slot (> 0).
    :param omega: per-slot reward offset ``Omega`` of eq. 3.
    :param w1: weight of a collected packet in eq. 3.
    :param w2: weight of the energy cost in eq. 3.
    :param c: constant of the battery replacement reward, eq. 4.
    :param w3: weight of the residual-energy penalty of eq. 4.
    :param w4: exponent of the residual-energy penalty, per energy unit.
    :param w5: weight of the distance penalty of eq. 4.
    :param w6: exponent of the distance penalty, per metre.
    :param r_b_floor: lower clip of the replacement reward; ``None`` leaves eq. 4 unclipped.
    :param area_size: fixed scale (metres) dividing ``x`` and ``y`` in the observation.
    :param allow_return: ``False`` is the paper's D3QL-NoRA variant (no voluntary return).
    """

    waypoints: tuple[tuple[float, float], ...] = SQUARE_60
    zone_lengths: tuple[int, ...] = (60, 60, 60, 60)
    p: tuple[float, ...] = (0.1, 0.25, 0.6, 0.15)
    station: tuple[float, float] = (0.0, 0.0)
    speeds: tuple[int, ...] = (1, 3, 5)
    costs: tuple[int, ...] = (2, 3, 4)
    E: int = 300
    t_b: int = 10
    v_r: float = 1.0
    omega: float = 1.0
    w1: float = 1.0
    w2: float = 0.3226
    c: float = 5.0
    w3: float = 0.5
    w4: float = 0.022
    w5: float = 0.5
    w6: float = 0.2
    r_b_floor: float | None = -10.0
    area_size: float = 100.0
    allow_return: bool = True
    #: Human-readable scenario name (not part of the dynamics).
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        waypoints = _as_tuple(self.waypoints, "waypoints")
        try:
            waypoints = tuple((float(x), float(y)) for x, y in waypoints)
        except (TypeError, ValueError):
            raise ValueError(
                f"UAVConfig.waypoints must be (x, y) pairs in metres, got {self.waypoints!r}"
            ) from None
        if not all(math.isfinite(c) for point in waypoints for c in point):
            raise ValueError(
                f"UAVConfig.waypoints must be (x, y) pairs of finite numbers (metres), got "
                f"{self.waypoints!r}"
            )
        set_(self, "waypoints", waypoints)
        station = _as_tuple(self.station, "station")
        if len(station) != 2 or not all(_is_real(v) and math.isfinite(v) for v in station):
            raise ValueError(
                f"UAVConfig.station must be an (x, y) pair of finite numbers (metres), "
                f"got {self.station!r}"
            )
        set_(self, "station", (float(station[0]), float(station[1])))
        for name in ("zone_lengths", "speeds", "costs"):
            set_(
                self,
                name,
                tuple(
                    _check_int(v, f"{name}[{i}]")
                    for i, v in enumerate(_as_tuple(getattr(self, name), name))
                ),
            )
        p = _as_tuple(self.p, "p")
        for i, v in enumerate(p):
            if not _is_real(v):
                raise ValueError(f"UAVConfig.p[{i}] must be a number in [0, 1], got {v!r}")
        set_(self, "p", tuple(float(v) for v in p))
        set_(self, "E", _check_int(self.E, "E"))
        set_(self, "t_b", _check_int(self.t_b, "t_b"))
        self._validate()

    def _validate(self) -> None:
        if len(self.waypoints) < 2:
            raise ValueError(
                f"UAVConfig.waypoints must hold at least 2 points, got {len(self.waypoints)}"
            )
        length = self.loop_length_exact
        if length <= 0 or abs(length - round(length)) > 1e-6:
            raise ValueError(
                f"UAVConfig.waypoints: the loop length must be a positive whole number of "
                f"metres, got {length:.6g} m"
            )
        if not self.zone_lengths or any(z < 1 for z in self.zone_lengths):
            raise ValueError(
                f"UAVConfig.zone_lengths must be integers >= 1, got {self.zone_lengths}"
            )
        if sum(self.zone_lengths) != self.loop_length:
            raise ValueError(
                f"UAVConfig.zone_lengths must sum to the loop length {self.loop_length} m, "
                f"got {self.zone_lengths} (sum {sum(self.zone_lengths)})"
            )
        if len(self.p) != len(self.zone_lengths):
            raise ValueError(
                f"UAVConfig.p must hold one probability per zone ({len(self.zone_lengths)}), "
                f"got {len(self.p)}: {self.p}"
            )
        for i, p in enumerate(self.p):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"UAVConfig.p[{i}] must be in [0, 1], got {p}")
        if not self.speeds:
            raise ValueError("UAVConfig.speeds must hold at least one speed level")
        if len(self.speeds) != len(self.costs):
            raise ValueError(
                f"UAVConfig.speeds and UAVConfig.costs must have the same length, got "
                f"{len(self.speeds)} speeds {self.speeds} and {len(self.costs)} costs {self.costs}"
            )
        loop = self.loop_length
        for i, v in enumerate(self.speeds):
            if not 1 <= v <= loop:
                raise ValueError(
                    f"UAVConfig.speeds[{i}] must be an integer >= 1 and <= the loop length "
                    f"L = {loop} (m/slot), got {v}"
                )
            if i and v <= self.speeds[i - 1]:
                raise ValueError(
                    f"UAVConfig.speeds must be strictly increasing (level 1 the slowest): "
                    f"speeds[{i}] must be > speeds[{i - 1}] = {self.speeds[i - 1]} m/slot, "
                    f"got {v} in {self.speeds}"
                )
        for i, m in enumerate(self.costs):
            if m < 1:
                raise ValueError(f"UAVConfig.costs[{i}] must be an integer >= 1 unit, got {m}")
            if i and m < self.costs[i - 1]:
                raise ValueError(
                    f"UAVConfig.costs must not decrease with the speed level (a faster speed "
                    f"must not cost less per slot): costs[{i}] must be >= costs[{i - 1}] = "
                    f"{self.costs[i - 1]} units/slot, got {m} in {self.costs}"
                )
        if self.E < 1:
            raise ValueError(f"UAVConfig.E must be an integer >= 1, got {self.E}")
        if self.t_b < 0:
            raise ValueError(f"UAVConfig.t_b must be an integer >= 0 slots, got {self.t_b}")
        for name in ("v_r", "area_size"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"UAVConfig.{name} must be a finite number > 0, got {value!r}")
        farthest = max(math.dist(point, self.station) for point in self.waypoints)
        replacement = self.t_b + 2 * math.ceil(farthest / self.v_r)
        if replacement > MAX_REPLACEMENT_SLOTS:
            raise ValueError(
                f"UAVConfig.t_b + 2 * (the farthest return flight, {farthest:g} m / v_r) must be "
                f"at most {MAX_REPLACEMENT_SLOTS} slots, got t_b={self.t_b}, v_r={self.v_r!r} "
                f"({replacement} slots)"
            )
        shared = _retraced_metres(self.waypoints, self.loop_length)
        if shared:
            raise ValueError(
                f"UAVConfig.waypoints: the loop passes {shared} m of its path twice (e.g. it "
                "goes out and back): positions there share an observation (x, y, e), so neither "
                "a learner nor the exact policy can tell them apart; a loop may only cross "
                "itself at single points"
            )
        reach = max(abs(c) for point in self.waypoints for c in point)
        if reach > self.area_size:
            raise ValueError(
                f"UAVConfig.area_size must be >= every |x| and |y| of the waypoints ({reach:g} m), "
                f"so that the observation (x / area_size, y / area_size) stays in [-1, 1]; got "
                f"{self.area_size!r}"
            )
        for name in ("omega", "w1", "w2", "c", "w3", "w4", "w5", "w6"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value)):
                raise ValueError(f"UAVConfig.{name} must be a finite number, got {value!r}")
        if self.r_b_floor is not None and not (
            _is_real(self.r_b_floor) and math.isfinite(self.r_b_floor)
        ):
            raise ValueError(
                f"UAVConfig.r_b_floor must be a finite number or None, got {self.r_b_floor!r}"
            )
        if self.r_b_floor is None:
            corners = return_reward(self, np.array([0, self.E]), np.array([[0.0], [farthest]]))
            if not np.all(np.isfinite(corners)):
                raise ValueError(
                    "UAVConfig.r_b_floor=None: the return reward (Eq. 4) overflows at e = "
                    f"{self.E} or at the farthest position ({farthest:g} m) with w4={self.w4!r}, "
                    f"w6={self.w6!r}; give a finite r_b_floor to clip it, or smaller w4, w6"
                )
        if not isinstance(self.allow_return, bool):
            raise ValueError(
                f"UAVConfig.allow_return must be True or False, got {self.allow_return!r}"
            )

    # ------------------------------------------------------------------ derived quantities
    @property
    def loop_length_exact(self) -> float:
        """Perimeter of the closed polyline through ``waypoints``, metres (float)."""
        pts = self.waypoints
        return sum(math.dist(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts)))

    @property
    def loop_length(self) -> int:
        """``L``: the loop length in whole metres, the number of positions ``s``."""
        return round(self.loop_length_exact)

    @property
    def n_speeds(self) -> int:
        """``A``: the number of speed levels."""
        return len(self.speeds)

    @property
    def n_actions(self) -> int:
        """Size of the action space: ``1 + A`` with the return action, ``A`` without."""
        return self.n_speeds + int(self.allow_return)

    @cached_property
    def model(self) -> UAVModel:
        """Per-position tables (geometry, zones, rewards, replenishment times), built once."""
        return UAVModel(self)

    def replace(self, **overrides: Any) -> UAVConfig:
        """A copy with some fields changed (validated); unknown field names are an error."""
        if not overrides:
            return self
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(
                f"UAVConfig has no field(s) {unknown}; accepted fields: {sorted(names)}"
                + "".join(field_hint(name, self) for name in unknown)
            )
        return dataclasses.replace(self, **overrides)

    # ------------------------------------------------------------------ named scenarios
    @classmethod
    def source(cls, **overrides: Any) -> UAVConfig:
        """The source scenario ``M_S`` (paper Section V), with optional overrides."""
        return cls(name="M_S").replace(**overrides)

    @classmethod
    def trajectory(cls, **overrides: Any) -> UAVConfig:
        """Target ``M_T1``: the trajectory changed to a 40 m square with two zones."""
        return cls(name="M_T1", waypoints=SQUARE_40, zone_lengths=(80, 80), p=(0.1, 0.25)).replace(
            **overrides
        )

    @classmethod
    def arrival(cls, **overrides: Any) -> UAVConfig:
        """Target ``M_T2``: the loop of ``M_S`` with the arrival probabilities changed."""
        return cls(name="M_T2", p=(0.6, 0.15, 0.1, 0.25)).replace(**overrides)

    @classmethod
    def scenario(cls, name: str, /, **overrides: Any) -> UAVConfig:
        """A named scenario: ``"M_S"``, ``"M_T1"`` or ``"M_T2"`` (case-insensitive)."""
        try:
            factory = SCENARIOS[name.upper()]
        except (KeyError, AttributeError):
            raise ValueError(f"unknown scenario {name!r}; accepted: {sorted(SCENARIOS)}") from None
        return factory(**overrides)


def field_hint(name: str, config: UAVConfig | None = None) -> str:
    """A hint for a name of the paper's that is not a field itself: ``p1``, ``p2``... are the
    items of the tuple ``p`` (the packet probabilities of the zones); else ``""``."""
    digits = name[1:]
    if name[:1] == "p" and digits.isdigit() and int(digits) >= 1:
        return (
            f"; {name} is the packet probability of zone {digits}, item {int(digits) - 1} of "
            f"the field p: give the whole tuple, e.g. p={(config or UAVConfig()).p}"
        )
    return ""


def _retraced_metres(waypoints: tuple[tuple[float, float], ...], length: int) -> int:
    """How many of the loop's 1-m steps ``s -> s + 1`` another step covers too (the same two
    points, either way): 0 for a loop that meets itself at single points only."""

    arc = np.arange(length, dtype=np.float64)
    xy = np.round(points_along(np.asarray(waypoints, dtype=np.float64), arc), 6)
    steps: dict[frozenset[tuple[float, float]], int] = {}
    for s in range(length):
        step = frozenset((tuple(xy[s]), tuple(xy[(s + 1) % length])))
        steps[step] = steps.get(step, 0) + 1
    return sum(count for count in steps.values() if count > 1)


def _is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (``int``, ``float``, numpy scalars), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _check_int(value: Any, name: str) -> int:
    # A number only (numpy's too): not a bool (np.True_ included), not a string.
    whole = _is_real(value) and math.isfinite(value) and float(value).is_integer()
    if not whole:
        raise ValueError(f"UAVConfig.{name} must be an integer, got {value!r}")
    return int(value)


def as_config(config: UAVConfig | str | None) -> UAVConfig:
    """A :class:`UAVConfig` from a config, a scenario name (``"M_S"``...) or ``None`` (M_S)."""
    if config is None:
        return UAVConfig.source()
    if isinstance(config, UAVConfig):
        return config
    if isinstance(config, str):
        return UAVConfig.scenario(config)
    raise ValueError(
        f"config must be a UAVConfig, a scenario name or None, got {type(config).__name__}"
    )


SCENARIOS = {
    "M_S": UAVConfig.source,
    "M_T1": UAVConfig.trajectory,
    "M_T2": UAVConfig.arrival,
}

"""Per-position tables of the UAV MDP, derived once from a :class:`~envs.config.UAVConfig`.

This module is the single home of the spec's geometry and formulas (eq. 3, eq. 4, the
replenishment time ``t_e``): the environment steps with these tables and the exact solver
builds its transition model from the same ones, so the two cannot disagree.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class ModelParameters(Protocol):
    """The parameters the tables are derived from: the fields of :class:`envs.config.UAVConfig`
    read here (see its docstring for their meaning and units).

    A structural type rather than an import of :mod:`envs.config`, which imports this module
    (``UAVConfig.model``): the dependency goes one way, config -> model.
    """

    @property
    def loop_length(self) -> int: ...
    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]: ...
    @property
    def zone_lengths(self) -> tuple[int, ...]: ...
    @property
    def p(self) -> tuple[float, ...]: ...
    @property
    def station(self) -> tuple[float, float]: ...
    @property
    def speeds(self) -> tuple[int, ...]: ...
    @property
    def costs(self) -> tuple[int, ...]: ...
    @property
    def t_b(self) -> int: ...
    @property
    def v_r(self) -> float: ...
    @property
    def omega(self) -> float: ...
    @property
    def w1(self) -> float: ...
    @property
    def w2(self) -> float: ...
    @property
    def c(self) -> float: ...
    @property
    def w3(self) -> float: ...
    @property
    def w4(self) -> float: ...
    @property
    def w5(self) -> float: ...
    @property
    def w6(self) -> float: ...
    @property
    def r_b_floor(self) -> float | None: ...
    @property
    def area_size(self) -> float: ...


class UAVModel:
    """Geometry, zones, rewards and replenishment times for every position ``s`` of the loop.

    Attributes (``L`` = loop length in metres, ``A`` = number of speed levels):

    - ``xy``: ``(L, 2)`` float64, the point ``(x(s), y(s))`` in metres.
    - ``zone``: ``(L,)`` int64, the zone index (0-based) of position ``s``.
    - ``to_zone_end``: ``(L,)`` int64, metres from ``s`` to the end of its zone (the next zone's
      first position; for the last zone, the station at ``L = 0``), in ``[1, zone length]``.
    - ``p``: ``(L,)`` float64, the packet arrival probability at ``s``.
    - ``distance``: ``(L,)`` float64, ``l(s)``, metres from ``s`` to the station.
    - ``t_e``: ``(L,)`` int64, slots of a replenishment started at ``s`` (return slot included).
    - ``speeds``, ``costs``: ``(A,)`` int64, m/slot and units/slot of each level.
    - ``obs_xy``: ``(L, 2)`` float32, ``xy / area_size``, the position part of observations.
    """

    def __init__(self, config: ModelParameters) -> None:
        self.config = config
        self.L = config.loop_length
        s = np.arange(self.L, dtype=np.float64)
        self.xy = points_along(np.asarray(config.waypoints, dtype=np.float64), s)
        bounds = np.cumsum(config.zone_lengths)
        self.zone = np.searchsorted(bounds, np.arange(self.L), side="right").astype(np.int64)
        self.to_zone_end = (bounds[self.zone] - np.arange(self.L)).astype(np.int64)
        self.p = np.asarray(config.p, dtype=np.float64)[self.zone]
        self.distance = np.hypot(
            self.xy[:, 0] - config.station[0], self.xy[:, 1] - config.station[1]
        )
        self.t_e = replenishment_slots(config, self.distance)
        self.speeds = np.asarray(config.speeds, dtype=np.int64)
        self.costs = np.asarray(config.costs, dtype=np.int64)
        self.obs_xy = (self.xy / config.area_size).astype(np.float32)
        for table in (
            self.xy,
            self.zone,
            self.to_zone_end,
            self.p,
            self.distance,
            self.t_e,
            self.obs_xy,
        ):
            table.flags.writeable = False

    def speed_reward(self, level: int | np.ndarray, packets: int | np.ndarray) -> np.ndarray:
        """Eq. 3: ``Omega + w1 * d - w2 * m_k`` for 0-based speed level(s) and packet count(s)."""
        cfg = self.config
        return cfg.omega + cfg.w1 * np.asarray(packets) - cfg.w2 * self.costs[level]

    def return_reward(self, energy: int | np.ndarray, position: int | np.ndarray) -> np.ndarray:
        """Eq. 4 (clipped at ``r_b_floor``): the reward of returning with ``energy`` at ``s``."""
        return return_reward(self.config, np.asarray(energy), self.distance[position])


def replenishment_slots(config: ModelParameters, distance: np.ndarray) -> np.ndarray:
    """``t_e = max(1, 2 * ceil(l / v_r) + t_b)``: slots of a replenishment, return slot included.

    :param distance: distances ``l(s)`` to the station, metres, any shape.
    :return: int64 array of the same shape.
    """
    # A distance computed as 60.000000000001 m must not cost an extra slot.
    flights = np.ceil(np.round(np.asarray(distance, dtype=np.float64) / config.v_r, 9))
    return np.maximum(1, 2 * flights.astype(np.int64) + config.t_b)


def return_reward(config: ModelParameters, energy: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Eq. 4: ``max(c - w3 exp(w4 e) - w5 exp(w6 l), r_b_floor)``, elementwise (broadcasts).

    :param energy: residual energy ``e`` in units; :param distance: ``l(s)`` in metres.
    """
    with np.errstate(over="ignore"):
        reward = (
            config.c
            - config.w3 * np.exp(config.w4 * np.asarray(energy, dtype=np.float64))
            - config.w5 * np.exp(config.w6 * np.asarray(distance, dtype=np.float64))
        )
    if config.r_b_floor is not None:
        reward = np.maximum(reward, config.r_b_floor)
    return reward


def points_along(waypoints: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``arc`` (metres) along the closed polyline through ``waypoints``."""
    ends = np.roll(waypoints, -1, axis=0)
    seg = np.hypot(*(ends - waypoints).T)
    start = np.concatenate(([0.0], np.cumsum(seg)[:-1]))
    idx = np.clip(np.searchsorted(start, arc, side="right") - 1, 0, len(seg) - 1)
    frac = np.divide(arc - start[idx], seg[idx], out=np.zeros_like(arc), where=seg[idx] > 0)
    return waypoints[idx] + frac[:, None] * (ends[idx] - waypoints[idx])

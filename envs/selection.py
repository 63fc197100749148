"""The paper's choice of experiences to transfer (Section V-A): those gathered near the station.

:class:`NearStationSelector` is a selector of :mod:`sb3_d3ql.transfer` (it has the ``mask`` and
``describe`` methods of ``sb3_d3ql.transfer.ExperienceSelector``): pass it as ``selector`` to
``TransferCallback``, ``select_experiences`` or ``export_experiences``. It reads the UAV
position from the observation ``(x/area_size, y/area_size, e/E)``; replenishing observations
``(-1, -1, -1)`` are never near the station.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class NearStationSelector:
    """Experiences whose state ``s`` is within ``radius`` metres of the charging station.

    The UAV position is read from the observation: ``x = obs[0] * area_size``,
    ``y = obs[1] * area_size`` (metres); replenishing observations (all ``-1``) are excluded.

    :param radius: maximum distance to the station, metres (> 0).
    :param station: ``(x, y)`` of the station, metres.
    :param area_size: the observation's position scale, metres (``UAVConfig.area_size``).
    """

    radius: float
    station: tuple[float, float] = (0.0, 0.0)
    area_size: float = 100.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.radius) or self.radius <= 0:
            raise ValueError(f"radius must be a positive number of metres, got {self.radius!r}")
        if not np.isfinite(self.area_size) or self.area_size <= 0:
            raise ValueError(
                f"area_size must be a positive number of metres, got {self.area_size!r}"
            )

    @classmethod
    def from_config(cls, config, radius: float) -> NearStationSelector:
        """The selector for a :class:`envs.UAVConfig` (its ``station`` and ``area_size``)."""
        return cls(radius=radius, station=tuple(config.station), area_size=config.area_size)

    def distance(self, experiences: Any) -> np.ndarray:
        """Distance (metres) of each experience's ``s`` to the station, shape ``(n,)``."""
        obs = experiences.observations.reshape(len(experiences), -1)
        if obs.shape[1] < 2:
            raise ValueError(
                "NearStationSelector needs observations whose first two entries are "
                f"(x/area_size, y/area_size); got observations of shape {obs.shape[1:]}"
            )
        xy = obs[:, :2].astype(np.float64) * self.area_size
        return np.hypot(xy[:, 0] - self.station[0], xy[:, 1] - self.station[1])

    def mask(self, experiences: Any) -> np.ndarray:
        """Bool array ``(n,)``: ``True`` for the experiences near the station (``experiences``:
        an ``sb3_d3ql.transfer.Experiences``, anything with ``observations`` and a length)."""
        obs = experiences.observations.reshape(len(experiences), -1)
        replenishing = np.all(obs == -1.0, axis=1)
        return (self.distance(experiences) <= self.radius) & ~replenishing

    def describe(self) -> str:
        return f"within {self.radius:g} m of the station {self.station}"

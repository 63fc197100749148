"""The paper's fixed-speed baselines as policies with SB3's ``predict`` signature."""

from __future__ import annotations

import numpy as np

from envs.config import UAVConfig, as_config
from envs.solver import TransitionTable, policy_gain


class FixedSpeedPolicy:
    """Always fly at one speed level; return only when the battery is depleted (forced).

    :param level: the speed level ``k`` flown, 1-based (``1`` = lowest speed).
    :param config: the scenario, which fixes the number of levels and the action layout
        (with ``allow_return`` action ``k`` is level ``k``, without it level ``k + 1``).
    """

    def __init__(self, level: int, config: UAVConfig | None = None) -> None:
        config = config or UAVConfig()
        if not isinstance(level, (int, np.integer)) or not 1 <= level <= config.n_speeds:
            raise ValueError(f"level must be an integer in [1, {config.n_speeds}], got {level!r}")
        self.level = int(level)
        self.allow_return = bool(config.allow_return)
        self.action = self.level - 1 + int(self.allow_return)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The fixed action for each observation: shape ``()`` for one, ``(n,)`` for ``(n, 3)``."""
        observation = np.asarray(observation)
        shape = observation.shape[:-1] if observation.ndim > 1 else ()
        return np.full(shape, self.action, dtype=np.int64), state

    def check_config(self, config: UAVConfig) -> None:
        """``ValueError`` unless ``config``'s env has this policy's action layout (the same
        ``allow_return``, at least ``level`` speeds). ``envs.evaluate`` calls it."""
        if config.n_speeds < self.level or bool(config.allow_return) != self.allow_return:
            raise ValueError(
                f"this policy flies level {self.level} as action {self.action} "
                f"(allow_return={self.allow_return}); the env has {config.n_speeds} speed levels "
                f"and allow_return={config.allow_return}: build it with that env's config, "
                "fixed_speed_policies(config)"
            )

    def exact_gain(self, table: TransitionTable) -> float:
        """Exact average reward per slot of this policy from ``(0, E)`` (eq. 5), reward units.

        The dynamics are deterministic given the action (only the packets are random), so
        this is the value every long simulated run of the policy samples.

        :param table: the transition table of the scenario (``solve(config).table``).
        """
        config = table.config
        self.check_config(config)
        actions = np.full((config.loop_length, config.E + 1), self.action, dtype=np.int64)
        return policy_gain(table, actions)

    def __repr__(self) -> str:
        return f"FixedSpeedPolicy(level={self.level})"


def fixed_speed_policies(config: UAVConfig | str | None = None) -> dict[str, FixedSpeedPolicy]:
    """The paper's three baselines: ``"lowest"``, ``"middle"`` and ``"highest"`` speed, for a
    :class:`UAVConfig`, a scenario name or ``None`` (``M_S``)."""
    config = as_config(config)
    a = config.n_speeds
    return {
        "lowest": FixedSpeedPolicy(1, config),
        "middle": FixedSpeedPolicy((a + 1) // 2, config),
        "highest": FixedSpeedPolicy(a, config),
    }

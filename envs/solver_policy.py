"""A state-indexed action table acting in the real environment through SB3's ``predict``."""

from __future__ import annotations

import numpy as np

from envs.config import UAVConfig


class OptimalPolicy:
    """Play a table of actions over the working states ``(s, e)`` from observations.

    An observation ``(x / area_size, y / area_size, e / E)`` is mapped back to ``(s, e)``: the
    position by an exact match of ``(x, y)`` against the loop's float32 points (the nearest point
    if there is no exact match, e.g. for float64 input), the energy as ``round(obs[2] * E)``.
    On a self-crossing loop the smallest ``s`` at a crossing is used. While replenishing
    (observation ``(-1, -1, -1)``) every action idles; the policy answers ``0``.

    :param actions: ``(L, E + 1)`` integer actions in the environment's action order.
    :param config: the scenario the table was computed for.
    """

    def __init__(self, actions: np.ndarray, config: UAVConfig) -> None:
        model = config.model
        actions = np.asarray(actions)
        if actions.shape != (model.L, config.E + 1):
            raise ValueError(
                f"actions must have shape (L, E + 1) = {(model.L, config.E + 1)}, "
                f"got {actions.shape}"
            )
        if actions.size and not (actions.min() >= 0 and actions.max() < config.n_actions):
            raise ValueError(f"actions must be in [0, {config.n_actions - 1}]")
        self.config = config
        self.actions = actions.astype(np.int64)
        self._xy = model.obs_xy.astype(np.float64)
        self._position: dict[bytes, int] = {}
        for s in range(model.L - 1, -1, -1):  # smallest s wins at a crossing
            self._position[model.obs_xy[s].tobytes()] = s

    def states(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(s, e, working)`` of observations ``(n, 3)``; ``s = e = 0`` where not working."""
        obs = np.asarray(observation).reshape(-1, 3)
        working = obs[:, 2] >= 0
        s = np.zeros(len(obs), dtype=np.int64)
        xy32 = np.ascontiguousarray(obs[:, :2], dtype=np.float32)
        for i in np.flatnonzero(working):
            found = self._position.get(xy32[i].tobytes())
            if found is None:
                found = int(np.argmin(np.sum((self._xy - obs[i, :2]) ** 2, axis=1)))
            s[i] = found
        e = np.clip(np.rint(obs[:, 2] * self.config.E), 0, self.config.E).astype(np.int64)
        e[~working] = 0
        return s, e, working

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for observations: shape ``()`` for one ``(3,)``, ``(n,)`` for ``(n, 3)``."""
        observation = np.asarray(observation)
        if observation.shape[-1:] != (3,) or observation.ndim > 2:
            raise ValueError(f"observation must have shape (3,) or (n, 3), got {observation.shape}")
        s, e, working = self.states(observation)
        actions = np.where(working, self.actions[s, e], 0)
        if observation.ndim == 1:
            return actions.reshape(()), state
        return actions, state

    def check_config(self, config: UAVConfig) -> None:
        """``ValueError`` unless the table can act in ``config``'s env: the same loop, the same
        capacity ``E`` and the same actions (the number of speed levels, ``allow_return``).
        ``envs.evaluate`` calls it."""
        own = self.config
        differs = [
            name
            for name, same in (
                ("loop", np.array_equal(config.model.obs_xy, own.model.obs_xy)),
                ("E", config.E == own.E),
                ("number of speed levels", config.n_speeds == own.n_speeds),
                ("allow_return", config.allow_return == own.allow_return),
            )
            if not same
        ]
        if differs:
            raise ValueError(
                f"this OptimalPolicy was computed for a setting (of scenario {own.name!r}) "
                f"whose {', '.join(differs)} {'differs' if len(differs) == 1 else 'differ'} "
                "from the env's: its table of (s, e) actions does not apply there (solve the "
                "env's setting)"
            )

    def __repr__(self) -> str:
        return f"OptimalPolicy(scenario={self.config.name!r}, states={self.actions.shape})"

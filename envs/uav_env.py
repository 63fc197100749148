"""The UAV data-collection environment of ``docs/model.md`` as a Gymnasium env."""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.config import UAVConfig, as_config
from envs.rendering import render_frame

#: Action index of the voluntary return for battery replacement (when ``allow_return``).
RETURN = 0
#: Observation of the replenishing state: the paper's special state ``(-1, -1, -1)``.
REPLENISHING_OBS = np.full(3, -1.0, dtype=np.float32)
#: The keys ``reset(options=...)`` accepts.
RESET_OPTIONS = ("state",)


def _is_whole(value: Any) -> bool:
    """Whether ``value`` is a real number (not a bool) with an integer value (``5``, ``5.0``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        return False
    return math.isfinite(value) and float(value).is_integer()


def _lattice_pair(value: Any) -> tuple[Any, Any]:
    """``start_lattice`` as its two strides; ``ValueError`` if it is not a pair."""
    error = ValueError(f"start_lattice must be a pair of integers (metres, units), got {value!r}")
    if isinstance(value, (str, bytes, Mapping)):
        raise error
    try:
        metres, units = value
    except (TypeError, ValueError):
        raise error from None
    return metres, units


class UAVDataCollectionEnv(gym.Env):
    """A UAV flies a fixed loop collecting IoT packets and decides its speed and when to return.

    ## Observation
    ``Box(-1, 1, (3,), float32)``: ``(x / area_size, y / area_size, e / E)`` while working,
    ``(-1, -1, -1)`` while the battery is being replaced.

    ## Actions
    ``Discrete(1 + A)``: ``0`` returns for battery replacement, ``k = 1..A`` flies at speed
    level ``k`` for one slot. With ``allow_return=False`` (D3QL-NoRA) it is ``Discrete(A)`` and
    action ``k`` is speed level ``k + 1``. While replenishing every action is "idle".

    ## Rewards (per slot)
    Flying at level ``k``: ``Omega + w1 d - w2 m_k`` (eq. 3, read from
    :meth:`envs.model.UAVModel.speed_reward`) with ``d ~ Bernoulli(p_zone(s))`` packets.
    Returning with ``e > 0``: eq. 4 clipped at ``r_b_floor``. A depleted UAV is forced
    back with reward 0. Replenishing slots give 0.

    ## Starting State
    ``reset()`` puts the UAV at ``s = 0`` with a full battery (``e = E``), or, with
    ``random_start``, at a uniformly drawn working state.

    ## Episode End
    Continuing: it never terminates; the registered ids truncate after a time limit.

    ## Info
    ``position`` (s, metres; while replenishing the position it resumes at), ``zone``
    (0-based, -1 while replenishing), ``energy`` (units, -1 while replenishing), ``packets``
    and ``energy_used`` (units) of this slot, ``replenishing``, ``slots_left`` (replenishing
    slots still to come), ``voluntary_return`` / ``forced_return`` (a return started this
    slot) and ``energy_at_return`` (energy when it started, -1 if none).

    :param config: a :class:`UAVConfig` or a scenario name (``"M_S"``, ``"M_T1"``, ``"M_T2"``);
        ``None`` is ``M_S``.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param random_start: a training aid (exploring starts): ``reset()`` draws the working state
        uniformly (``s`` in ``[0, L)``, ``e`` in ``[1, E]``) from the seeded generator instead
        of ``(0, E)``. Evaluations (``envs.evaluate``) always start at ``(0, E)``.
    :param start_lattice: ``(metres, units)``, integers >= 1: with ``random_start``, ``s`` is
        drawn from the multiples of ``metres`` below ``L`` and ``e`` from ``E, E - units,
        E - 2 units, ...`` down to 1, uniformly (:meth:`set_start_lattice`). ``(1, 1)``
        (default): every working state with ``e >= 1``.
        :class:`envs.wrappers.DecisionWrapper` with ``aligned_starts`` sets it to the states its
        decisions reach from ``(0, E)``.
    :param overrides: fields of the config to change, e.g. ``t_b=20``.

    ## Version History
    * v0: the model of ``docs/model.md`` (``UAVDataCollection-v0`` is ``M_S``,
      ``UAVDataCollectionTrajectory-v0`` ``M_T1``, ``UAVDataCollectionArrival-v0`` ``M_T2``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: UAVConfig | str | None = None,
        render_mode: str | None = None,
        random_start: bool = False,
        start_lattice: tuple[int, int] = (1, 1),
        **overrides: Any,
    ) -> None:
        self.config = as_config(config).replace(**overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        if not isinstance(random_start, (bool, np.bool_)):
            raise ValueError(f"random_start must be True or False, got {random_start!r}")
        self.random_start = bool(random_start)
        self.set_start_lattice(*_lattice_pair(start_lattice))
        model = self.config.model
        self.model = model
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Discrete(self.config.n_actions)
        # Plain Python tables: indexing them is several times faster than numpy scalars.
        cfg = self.config
        self._n_actions = cfg.n_actions
        self._first_speed_action = int(cfg.allow_return)
        self._L = model.L
        self._obs_x = model.obs_xy[:, 0].tolist()
        self._obs_y = model.obs_xy[:, 1].tolist()
        self._zone = model.zone.tolist()
        self._p = model.p.tolist()
        self._t_e = model.t_e.tolist()
        self._speeds = model.speeds.tolist()
        self._costs = model.costs.tolist()
        # Eq. 3 from the model (its single home), by speed level and packet count d in {0, 1}.
        self._fly_reward = [
            [float(model.speed_reward(k, d)) for d in (0, 1)] for k in range(cfg.n_speeds)
        ]
        self._inv_E = 1.0 / cfg.E
        # State: position s, energy e, replenishing slots still to come (0 = working).
        self._s = 0
        self._e = cfg.E
        self._slots_left = 0

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at ``s = 0`` with ``e = E``; ``seed`` seeds the packet arrivals.

        ``options={"state": (s, e)}`` starts in another working state instead (``s`` in
        ``[0, L)`` metres, ``e`` in ``[0, E]`` units, both integers), for tests and analysis;
        with ``random_start`` the state is drawn at random. ``"state"`` is the only option key
        (:data:`RESET_OPTIONS`); any other key, or a state of another form, is a ``ValueError``.
        """
        start = self._start_option(options)
        super().reset(seed=seed)
        if start is not None:
            s, e = start
        elif self.random_start:
            metres, units = self.start_lattice
            E = self.config.E
            lowest = E - units * ((E - 1) // units)  # the lattice's lowest energy >= 1
            s = metres * int(self.np_random.integers(-(-self._L // metres)))
            e = lowest + units * int(self.np_random.integers((E - lowest) // units + 1))
        else:
            s, e = 0, self.config.E
        self._s, self._e, self._slots_left = s, e, 0
        return self._obs(), self._info(0, 0, False, False, -1)

    def set_start_lattice(self, metres: int, units: int) -> None:
        """The strides of ``random_start``'s draws (the ``start_lattice`` parameter): ``metres``
        in ``[1, L]`` along the loop from ``s = 0``, ``units`` in ``[1, E]`` of energy down
        from ``E``; ``ValueError`` naming the parameter and its range otherwise."""
        bounds = {"metres": (metres, self.config.model.L), "units": (units, self.config.E)}
        for name, (value, high) in bounds.items():
            if not _is_whole(value) or not 1 <= value <= high:
                raise ValueError(
                    f"start_lattice {name} must be an integer in [1, {high}], got {value!r}"
                )
        self.start_lattice = (int(metres), int(units))

    def _start_option(self, options: dict[str, Any] | None) -> tuple[int, int] | None:
        """The validated ``options["state"]`` as ``(s, e)``, or ``None`` if not given."""
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise ValueError(
                f"options must be None or a dict with keys among {list(RESET_OPTIONS)}, "
                f"got {type(options).__name__}"
            )
        unknown = [key for key in options if key not in RESET_OPTIONS]
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {unknown}; accepted keys: {list(RESET_OPTIONS)} "
                f'("state": (s, e), the working state to start in)'
            )
        if "state" not in options:
            return None
        state = options["state"]
        form = (
            f"options['state'] must be integers (s, e) with s in [0, {self._L - 1}] and "
            f"e in [0, {self.config.E}] (metres, energy units), got {state!r}"
        )
        if isinstance(state, (str, bytes, Mapping)):
            raise ValueError(form)
        try:
            s, e = state
        except (TypeError, ValueError):
            raise ValueError(form) from None
        if not (_is_whole(s) and _is_whole(e)):
            raise ValueError(form)
        s, e = int(s), int(e)
        if not (0 <= s < self._L and 0 <= e <= self.config.E):
            raise ValueError(form)
        return s, e

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one slot (1 s). See the class docstring for the rules."""
        try:
            a = operator.index(action)
        except TypeError:
            a = -1
        if not 0 <= a < self._n_actions:
            raise ValueError(
                f"action must be an integer in [0, {self._n_actions - 1}] "
                f"(Discrete({self._n_actions})), got {action!r}"
            )
        packets = energy_used = 0
        voluntary = forced = False
        energy_at_return = -1
        if self._slots_left:  # replenishing: idle, countdown
            reward = 0.0
            self._slots_left -= 1
            if not self._slots_left:
                self._e = self.config.E
        elif self._e == 0 or a < self._first_speed_action:
            forced = self._e == 0
            voluntary = not forced
            energy_at_return = self._e
            reward = float(self.model.return_reward(self._e, self._s)) if voluntary else 0.0
            self._slots_left = self._t_e[self._s] - 1
            if not self._slots_left:
                self._e = self.config.E
        else:
            k = a - self._first_speed_action
            packets = int(self.np_random.random() < self._p[self._s])
            energy_used = self._costs[k]
            reward = self._fly_reward[k][packets]
            self._s = (self._s + self._speeds[k]) % self._L
            self._e = max(self._e - energy_used, 0)
        info = self._info(packets, energy_used, voluntary, forced, energy_at_return)
        return self._obs(), reward, False, False, info

    def render(self) -> np.ndarray | None:
        """An RGB frame ``(H, W, 3)`` uint8 of the loop, the station and the UAV."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return render_frame(self)

    # ------------------------------------------------------------------ state access
    @property
    def replenishing(self) -> bool:
        """Whether the battery is being replaced (the UAV is away from the loop)."""
        return self._slots_left > 0

    @property
    def state(self) -> tuple[int, int, int]:
        """``(s, e, slots_left)``: position (m), energy (units), replenishing slots to come."""
        return self._s, self._e, self._slots_left

    def _obs(self) -> np.ndarray:
        if self._slots_left:
            return REPLENISHING_OBS.copy()
        s = self._s
        return np.array((self._obs_x[s], self._obs_y[s], self._e * self._inv_E), np.float32)

    def _info(
        self, packets: int, energy_used: int, voluntary: bool, forced: bool, energy_at_return: int
    ) -> dict[str, Any]:
        replenishing = self._slots_left > 0
        return {
            "position": self._s,
            "zone": -1 if replenishing else self._zone[self._s],
            "energy": -1 if replenishing else self._e,
            "packets": packets,
            "energy_used": energy_used,
            "replenishing": replenishing,
            "slots_left": self._slots_left,
            "voluntary_return": voluntary,
            "forced_return": forced,
            "energy_at_return": energy_at_return,
        }

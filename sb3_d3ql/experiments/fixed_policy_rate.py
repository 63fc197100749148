"""A reward rate measured from the UAV setting itself: a fixed-speed policy's rollout."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback

from envs import evaluate, fixed_speed_policies
from sb3_d3ql.common.reward_rate import check_centering, reward_offset


class FixedPolicyRewardRate(BaseCallback):
    """Set D3QL's ``average_reward`` once, before learning: ``factor`` times the reward per slot
    of a fixed-speed policy of the training env's own scenario over a ``slots``-slot rollout
    from ``s = 0, e = E`` (:func:`envs.evaluate`; the slots are extra env interaction, counted
    in ``rollout_slots``, not in the training budget).

    :param level: ``"lowest"``, ``"middle"`` or ``"highest"`` (:func:`envs.fixed_speed_policies`).
    :param slots: rollout length (>= 1).
    :param factor: multiplies the measured rate.
    :param seed: seed of the rollout's packet arrivals.
    """

    def __init__(
        self,
        level: str = "lowest",
        slots: int = 5_000,
        factor: float = 1.0,
        seed: int = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if level not in ("lowest", "middle", "highest"):
            raise ValueError(f"level must be 'lowest', 'middle' or 'highest', got {level!r}")
        if not isinstance(slots, int) or slots < 1:
            raise ValueError(f"slots must be an integer >= 1, got {slots!r}")
        self.level, self.slots, self.factor, self.seed = level, slots, float(factor), seed
        self.rollout_slots = 0
        self.measured: float | None = None

    def _on_training_start(self) -> None:
        check_centering(self.model)
        if self.measured is None:
            config = self.training_env.get_attr("config")[0]
            policy = fixed_speed_policies(config)[self.level]
            result = evaluate(policy, config, n_slots=self.slots, seed=self.seed)
            self.measured = float(result.average_reward)
            self.rollout_slots = self.slots
        self.model.average_reward = self.factor * self.measured - reward_offset(self.model)

    def _on_step(self) -> bool:
        return True

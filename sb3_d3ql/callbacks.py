"""Callbacks that log the UAV domain's metrics to SB3's logger (hence to TensorBoard)."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

#: ``info`` keys of :class:`envs.UAVDataCollectionEnv` that the callback reads.
UAV_INFO_KEYS = ("packets", "energy_used", "voluntary_return", "forced_return")


class UAVMetricsCallback(BaseCallback):
    """Log the UAV metrics of the training slots under ``uav/...``.

    Over a *window* (the slots collected since the logger last dumped, summed over all envs;
    replenishing slots included), it records at every step, so that each dump of the logger
    (``log_interval`` of the algorithm, or any ``model.dump_logs()``) writes the window's values:

    - ``uav/average_reward``: mean reward per slot (eq. 5; reward units per slot). With
      ``VecNormalize``, the original (unnormalised) reward;
    - ``uav/throughput``: packets collected per slot;
    - ``uav/energy_per_slot``: energy units used per slot;
    - ``uav/voluntary_returns``, ``uav/forced_returns``: number of returns for battery
      replacement started in the window (chosen with action 0, or forced by an empty battery);
    - ``uav/energy_at_return``: mean energy (units) left at the voluntary returns of the window
      (recorded only if there were some);
    - ``uav/slots``: number of slots in the window.

    Under :class:`envs.wrappers.DecisionWrapper` one step is a decision of ``info["slots"]``
    slots, and the per-slot figures use those slots and ``info["slot_reward_sum"]``.

    Envs whose ``info`` lacks the UAV keys (:data:`UAV_INFO_KEYS`) are skipped, so with a non-UAV
    env the callback records nothing. Works with any number of envs and with on- and off-policy
    algorithms (it reads the ``infos`` and ``rewards`` of the rollout loop).

    :param verbose: Verbosity level: 0 for no output, 1 for info messages
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._reset_window()

    def _reset_window(self) -> None:
        self.slots = 0
        self.reward_sum = 0.0
        self.packets = 0
        self.energy_used = 0.0
        self.voluntary_returns = 0
        self.forced_returns = 0
        self.energy_at_return_sum = 0.0

    def _on_training_start(self) -> None:
        self._reset_window()

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", ())
        uav = [i for i, info in enumerate(infos) if "packets" in info]
        if not uav:
            return True
        # The logger clears its values when it dumps: a missing key means the window was written
        if "uav/slots" not in self.logger.name_to_value:
            self._reset_window()
        rewards = self.locals.get("rewards")
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            rewards = vec_normalize.get_original_reward()
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        for i in uav:
            info = infos[i]
            # A decision of envs.wrappers.DecisionWrapper spans info["slots"] slots; its
            # reward is offset and discounted, so take the plain sum of the slots' rewards.
            self.slots += int(info.get("slots", 1))
            self.reward_sum += float(info.get("slot_reward_sum", rewards[i]))
            self.packets += int(info["packets"])
            self.energy_used += float(info["energy_used"])
            if info["voluntary_return"]:
                self.voluntary_returns += 1
                self.energy_at_return_sum += float(info.get("energy_at_return", 0.0))
            self.forced_returns += int(bool(info["forced_return"]))
        self._record()
        return True

    def _record(self) -> None:
        record = self.logger.record
        record("uav/average_reward", self.reward_sum / self.slots)
        record("uav/throughput", self.packets / self.slots)
        record("uav/energy_per_slot", self.energy_used / self.slots)
        record("uav/voluntary_returns", self.voluntary_returns)
        record("uav/forced_returns", self.forced_returns)
        if self.voluntary_returns:
            record("uav/energy_at_return", self.energy_at_return_sum / self.voluntary_returns)
        record("uav/slots", self.slots)

"""Callbacks: the UAV metrics in SB3's logger (hence TensorBoard), a count of the training slots, a
training budget in time slots and its progress bar."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_d3ql.common.checks import as_count
from sb3_d3ql.common.files import atomic_write_text

#: ``info`` keys of :class:`envs.UAVDataCollectionEnv` that the callback reads.
UAV_INFO_KEYS = ("packets", "energy_used", "voluntary_return", "forced_return")


def step_slots(infos: Any) -> int:
    """Slots of one step of all envs: ``info["slots"]`` of a decision-level env, else 1 each."""
    return sum(int(info.get("slots", 1)) for info in infos)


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


class SlotCounter(BaseCallback):
    """Count the time slots of training (``info["slots"]`` per step of a decision-level env,
    1 otherwise; summed over the envs) in ``slots``.

    :param log_path: a ``.txt`` file that receives the count (an integer) atomically when
        training ends; ``None``: kept in memory only.
    """

    def __init__(self, log_path: str | os.PathLike | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        if log_path is not None and Path(log_path).suffix != ".txt":
            raise ValueError(f"log_path must end in '.txt', got {str(log_path)!r}")
        self.log_path = None if log_path is None else Path(log_path)
        self.slots = 0

    def _on_step(self) -> bool:
        self.slots += step_slots(self.locals.get("infos", ()))
        return True

    def _on_training_end(self) -> None:
        if self.log_path is not None:
            atomic_write_text(self.log_path, f"{self.slots}\n")


class TrainingEndMarker(BaseCallback):
    """Note in ``reached`` whether ``learn`` got to its end: SB3 calls ``on_training_end``
    there, after the last step or after a callback stopped the training, and not when an
    exception (Ctrl-C's ``KeyboardInterrupt``) left it."""

    def __init__(self) -> None:
        super().__init__()
        self.reached = False

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.reached = True


class StopTrainingOnSlotBudget(BaseCallback):
    """Stop training once the envs have run ``max_slots`` time slots in total.

    A model step is one slot of :class:`envs.UAVDataCollectionEnv`, but one *decision* of
    ``info["slots"]`` slots under :class:`envs.wrappers.DecisionWrapper`: this callback counts
    slots (``info.get("slots", 1)`` per env and step, summed over all envs), so that runs with
    and without decision wrappers can be given the same budget in the paper's unit, the time
    slot. Training stops at the first step that reaches the budget (the decision in progress
    is completed, so the count may pass ``max_slots`` by less than one decision per env).

    With rl-zoo3, in the hyperparameter entry:
    ``callback: [{sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget: {max_slots: 300000}}]``,
    and ``n_timesteps`` at least as many model steps as needed.

    :param max_slots: Budget in time slots, an integer >= 1.
    :param progress: ``True`` makes the learner's training progress ``slots / max_slots``
        instead of ``num_timesteps / total_timesteps`` (its exploration schedule, PER's beta
        and learning-rate schedules then run over the slot budget, whatever the decisions
        last); needs a learner with a ``progress_source`` attribute (``D3QL``).
    :param verbose: Verbosity level: 0 for no output, 1 to print when the budget stops training.
    """

    def __init__(self, max_slots: int, progress: bool = False, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.max_slots = as_count("max_slots", max_slots)  # (YAML reads 1.5e5 as a float)
        self.progress = bool(progress)
        self.slots = 0

    def progress_remaining(self) -> float:
        """``1 - slots / max_slots``, at least 0."""
        return max(0.0, 1.0 - self.slots / self.max_slots)

    def _on_training_start(self) -> None:
        # learn(reset_num_timesteps=False) continues the count of the previous call.
        if self.model.num_timesteps == 0:
            self.slots = 0
        if self.progress:
            if not hasattr(self.model, "progress_source"):
                raise ValueError(
                    f"StopTrainingOnSlotBudget(progress=True) needs a learner with a "
                    f"progress_source (D3QL), got {type(self.model).__name__}"
                )
            self.model.progress_source = self.progress_remaining

    def _on_training_end(self) -> None:
        if self.progress:
            self.model.progress_source = None

    def _on_step(self) -> bool:
        self.slots += step_slots(self.locals.get("infos", ()))
        self.logger.record("time/slots", self.slots)
        if self.slots >= self.max_slots:
            if self.verbose >= 1:
                print(
                    f"Stopping training: {self.slots} slots reached the budget of "
                    f"{self.max_slots} after {self.model.num_timesteps} model steps"
                )
            return False
        return True


class GradientStepsPerSlot(BaseCallback):
    """Give an off-policy learner ``per_slot`` gradient steps per training slot collected.

    An off-policy learner trains ``gradient_steps`` times per rollout of ``train_freq``
    steps; on a decision-level env (:class:`envs.wrappers.DecisionWrapper`) a step is a
    decision of ``info["slots"]`` slots, so with a fixed ``gradient_steps`` a setting of long
    decisions (slow speeds, long replacements) gets fewer updates from the same slot budget.
    This callback sets the learner's ``gradient_steps`` before each training phase to
    ``per_slot`` times the slots of the rollout just collected (after ``learning_starts``),
    carrying the fraction to the next one; e.g. 0.27 is the shipped 4 steps per decision at
    ``M_S``'s 15 slots per decision.

    :param per_slot: gradient steps per slot (> 0).
    """

    def __init__(self, per_slot: float, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(per_slot, bool) or not isinstance(per_slot, (int, float)) or per_slot <= 0:
            raise ValueError(f"per_slot must be a number > 0, got {per_slot!r}")
        self.per_slot = float(per_slot)
        self._owed = 0.0  # gradient steps earned and not yet taken (the fraction carried)

    def _on_rollout_start(self) -> None:
        self._owed -= int(self._owed)  # the previous rollout's whole steps were taken

    def _on_step(self) -> bool:
        if self.model.num_timesteps > self.model.learning_starts:
            self._owed += self.per_slot * step_slots(self.locals.get("infos", ()))
        self.model.gradient_steps = int(self._owed)
        return True


class SlotProgressBar(BaseCallback):
    """A progress bar of the training slots (tqdm), with the last greedy evaluation.

    The budget is ``max_slots`` if given, else that of a :class:`StopTrainingOnSlotBudget` in
    the same callback list; else the bar counts model steps up to ``total_timesteps`` of
    ``learn`` (unit ``step``: a decision of a decision-level env, a slot of the plain env). The
    bar's
    postfix shows the mean reward of the last evaluation of an ``EvalCallback`` (rl-zoo3's,
    or SB3's) in the same callback list, when there is one (per slot under rl-zoo3's UAV entries,
    which report reward per slot).

    :param max_slots: budget in slots (``None``: found as above).
    :param position: tqdm line (several bars in parallel processes).
    """

    def __init__(self, max_slots: int | None = None, position: int | None = None) -> None:
        super().__init__()
        self.max_slots = max_slots
        self.position = position
        self.slots = 0
        #: What the bar counts, ``"slot"`` or ``"step"``, known once training starts.
        self.unit = "slot"
        #: The bar's total (slots), known once training starts.
        self.total: int | None = None
        self._bar: Any = None
        self._evaluation: Any = None
        self._shown: float | None = None

    def _on_training_start(self) -> None:
        from stable_baselines3.common.callbacks import CallbackList, EvalCallback
        from tqdm.auto import tqdm

        callbacks: list[BaseCallback] = []
        pending = [self.locals.get("callback")]
        while pending:
            callback = pending.pop()
            if isinstance(callback, CallbackList):
                pending += callback.callbacks
            elif callback is not None:
                callbacks.append(callback)
        budgets = [c.max_slots for c in callbacks if isinstance(c, StopTrainingOnSlotBudget)]
        total = self.max_slots or (budgets[0] if budgets else None)
        #: What the bar counts: slots (a slot budget) or model steps (``total_timesteps``).
        self.unit = "slot" if total is not None else "step"
        if total is None:
            total = int(self.locals.get("total_timesteps", 0)) - self.model.num_timesteps
        self._evaluation = next((c for c in callbacks if isinstance(c, EvalCallback)), None)
        self.slots, self._shown, self.total = 0, None, total
        self._bar = tqdm(total=total, unit=self.unit, position=self.position, dynamic_ncols=True)

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", ())
        slots = step_slots(infos) if self.unit == "slot" else len(infos)
        self.slots += slots
        # The last decision may pass the budget; the bar stops at it (tqdm drops its total
        # once the count exceeds it).
        self._bar.update(max(0, min(slots, self.total - self._bar.n)))
        if self._evaluation is not None:
            reward = self._evaluation.last_mean_reward
            if np.isfinite(reward) and reward != self._shown:
                self._shown = reward
                self._bar.set_postfix_str(f"last evaluation {reward:.4f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

"""The Optuna objective's evaluations of a training with a slot budget.

rl-zoo3's ``objective`` evaluates a trial every ``n_timesteps / n_evaluations`` model steps
(its ``TrialEvalCallback``). A training that a
:class:`~sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget` ends after fewer model steps (every
UAV entry of ``d3ql.yml``: its ``n_timesteps`` is an upper bound of the decisions) would be
evaluated too rarely or never, and the trial would score ``-inf``. :class:`SlotTrialEvalCallback`
takes the zoo's place (:func:`install`): with a slot budget among the training's callbacks it
evaluates every ``max_slots / n_evaluations`` training slots, the last evaluation at the step
that meets the budget; without one it is the zoo's callback unchanged. A trial whose
``n_timesteps`` ends before its slot budget is pruned, with a message (its value would be the
``-inf`` of no evaluation).
"""

from __future__ import annotations

from typing import Any

import rl_zoo3.exp_manager
from rl_zoo3.callbacks import TrialEvalCallback
from stable_baselines3.common.callbacks import CallbackList

from sb3_d3ql.common.callbacks import StopTrainingOnSlotBudget, step_slots


def _find_slot_budget(callback: Any) -> StopTrainingOnSlotBudget | None:
    """The first :class:`StopTrainingOnSlotBudget` in ``callback`` (nested lists searched)."""
    if isinstance(callback, StopTrainingOnSlotBudget):
        return callback
    if isinstance(callback, CallbackList):
        for child in callback.callbacks:
            found = _find_slot_budget(child)
            if found is not None:
                return found
    return None


class SlotTrialEvalCallback(TrialEvalCallback):
    """rl-zoo3's ``TrialEvalCallback`` on a schedule of training slots when the training has a
    slot budget (see the module docstring).

    The number of evaluations ``K`` is the zoo's ``--n-evaluations``, read back from the
    ``eval_freq`` the zoo computed (``n_timesteps / K`` model steps per env); the ``k``-th
    evaluation runs at the first step at which the training envs have run ``k * max_slots / K``
    slots (``info["slots"]`` per step of a decision-level env, 1 otherwise, summed over the
    envs). Each evaluation is reported to the trial and may prune it, as in the zoo.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._budget: StopTrainingOnSlotBudget | None = None
        self._searched = False
        self.slots = 0

    def _on_step(self) -> bool:
        if not self._searched:
            # The callback list handed to learn() holds the budget beside this callback.
            self._budget = _find_slot_budget(self.locals.get("callback"))
            self._searched = True
        if self._budget is None:
            return super()._on_step()
        self.slots += step_slots(self.locals.get("infos", ()))
        total = self.model._total_timesteps - self.model._num_timesteps_at_start
        n_evaluations = max(1, round(total / (self.eval_freq * self.training_env.num_envs)))
        mark = self._budget.max_slots * (self.eval_idx + 1) / n_evaluations
        if self.eval_idx >= n_evaluations or self.slots < mark:
            return True
        # The zoo's evaluation, report and pruning, now (its test is n_calls % eval_freq == 0).
        eval_freq, self.eval_freq = self.eval_freq, 1
        try:
            return super()._on_step()
        finally:
            self.eval_freq = eval_freq

    def _on_training_end(self) -> None:
        budget = self._budget
        if budget is not None and not self.is_pruned and budget.slots < budget.max_slots:
            # rl-zoo3's objective prunes a trial whose learn() raises a ValueError, printing
            # it: the trial was not trained (nor evaluated) on its budget.
            raise ValueError(
                f"the trial's n_timesteps={self.model._total_timesteps} model steps ended "
                f"after {budget.slots} slots, short of the slot budget of {budget.max_slots}: "
                "raise -n, or lower --max-slots"
            )


def install() -> None:
    """Make rl-zoo3's ``objective`` build :class:`SlotTrialEvalCallback` (idempotent)."""
    rl_zoo3.exp_manager.TrialEvalCallback = SlotTrialEvalCallback

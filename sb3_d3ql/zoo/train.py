"""``sb3-d3ql train`` / ``python -m sb3_d3ql.zoo.train``: rl-zoo3's own train script, with D3QL.

This is ``rl_zoo3.train.train()`` itself, called after :func:`sb3_d3ql.zoo.register` and with a
few defaults added to the command line; every rl-zoo3 flag keeps its meaning
(``python -m rl_zoo3.train -h`` lists them). The defaults, each applied only when its flag is
absent:

- ``--conf-file zoo_configs/<algo>.yml`` when that file has an entry for ``--env`` (always for
  ``d3ql``, which rl-zoo3 does not ship);
- for a UAV env (``envs.ENV_IDS``): ``--eval-env-kwargs max_episode_steps:10000`` (plus the
  ``--env-kwargs``) and ``--eval-episodes 1``: evaluations (and the Optuna objective) run one
  long episode of :data:`UAV_EVAL_SLOTS` slots;
- with ``-optimize``: ``--storage sqlite:///<log-folder>/<algo>/optuna.db`` and
  ``--study-name <algo>_<env>``, so a study persists and resumes.

The evaluation envs (the zoo's ``EvalCallback`` and the Optuna objective) are built without
the decision wrappers of the entry (:func:`sb3_d3ql.zoo.per_slot_hyperparams`): a model trained
on decisions is scored per slot on the plain env, replaying its decisions in ``predict``, the
way every other evaluation of this package scores it.

Own flags (removed before the zoo parses the rest), for RDB storages with ``-optimize``:
``--heartbeat-interval SECONDS`` (default 60), ``--grace-period SECONDS`` (default twice the
interval), ``--max-retry N`` (default 3): see :func:`sb3_d3ql.zoo.tuning.make_storage`;
``--max-slots N``: the training budget in slots instead of the entry's
``StopTrainingOnSlotBudget``; ``--no-progress``: no progress bar (by default training shows
one, :class:`sb3_d3ql.common.callbacks.SlotProgressBar`: slots done of the budget and the last
evaluation).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sb3_d3ql import zoo
from sb3_d3ql.zoo import tuning

#: Slots of the one evaluation episode of a UAV env (the objective's "long evaluation").
UAV_EVAL_SLOTS = 10_000


def _own_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-d3ql train", add_help=False, allow_abbrev=False)
    parser.add_argument("--heartbeat-interval", type=int, default=tuning.DEFAULT_HEARTBEAT_INTERVAL)
    parser.add_argument("--grace-period", type=int, default=None)
    parser.add_argument("--max-retry", type=int, default=tuning.DEFAULT_MAX_RETRY)
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--max-slots", type=int, default=None)
    return parser


def _peek_parser() -> argparse.ArgumentParser:
    """The zoo flags whose absence this module fills in (same names and defaults as the zoo)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    parser.add_argument("--storage", default=None)
    parser.add_argument("--study-name", default=None)
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("--env-kwargs", nargs="+", default=None)
    parser.add_argument("--eval-env-kwargs", nargs="+", default=None)
    parser.add_argument("--eval-episodes", default=None)
    return parser


def zoo_argv(argv: list[str]) -> list[str]:
    """The rl-zoo3 command line for ``argv``: ``argv`` plus the defaults of the module docstring."""
    if any(arg in ("-h", "--help") for arg in argv):
        return list(argv)
    args, _ = _peek_parser().parse_known_args(argv)
    extra: list[str] = []
    if args.conf_file is None:
        config = zoo.default_config(args.algo, args.env)
        if config is not None:
            extra += ["--conf-file", str(config)]
    if args.env in zoo.uav_env_ids():
        if args.eval_env_kwargs is None:
            extra += [
                "--eval-env-kwargs",
                *(args.env_kwargs or []),
                f"max_episode_steps:{UAV_EVAL_SLOTS}",
            ]
        if args.eval_episodes is None:
            extra += ["--eval-episodes", "1"]
    if args.optimize_hyperparameters:
        if args.storage is None:
            extra += ["--storage", tuning.default_storage(args.log_folder, args.algo)]
        if args.study_name is None:
            extra += ["--study-name", tuning.default_study_name(args.algo, args.env)]
    return [*argv, *extra]


def experiment_manager_class(
    hyperparams: dict[str, Any] | None = None,
    max_slots: int | None = None,
    progress: bool = True,
) -> type:
    """rl-zoo3's ``ExperimentManager`` with per-slot evaluation envs (see the module docstring).

    :param hyperparams: overrides of the entry applied like rl-zoo3's ``-params`` (after the
        YAML), whose values may be Python objects (e.g. a ``callback`` list holding a
        ``TransferCallback``), which a command line cannot carry.
    :param max_slots: the budget of the entry's ``StopTrainingOnSlotBudget`` (added if absent;
        its ``progress`` is kept).
    :param progress: add a :class:`~sb3_d3ql.common.callbacks.SlotProgressBar`.
    """
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_wrapper_class

    from sb3_d3ql.common.callbacks import SlotProgressBar, StopTrainingOnSlotBudget

    class PerSlotEvaluationExperimentManager(ExperimentManager):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            if hyperparams:
                self.custom_hyperparams = {**(self.custom_hyperparams or {}), **hyperparams}

        def _preprocess_hyperparams(self, entry: dict[str, Any]) -> Any:
            self._eval_env_wrapper = get_wrapper_class(zoo.per_slot_hyperparams(entry))
            processed, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(
                entry
            )
            if max_slots is not None:
                budgets = [c for c in callbacks if isinstance(c, StopTrainingOnSlotBudget)]
                callbacks = [c for c in callbacks if c not in budgets]
                # The entry's progress option stays: only the budget changes.
                progress_in_slots = any(c.progress for c in budgets)
                callbacks.append(StopTrainingOnSlotBudget(max_slots, progress=progress_in_slots))
            if progress and not self.optimize_hyperparameters:
                callbacks.append(SlotProgressBar())
            return processed, env_wrapper, callbacks, vec_env_wrapper

        def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
            if not eval_env:
                return super().create_envs(n_envs, eval_env, no_log)
            train_wrapper, self.env_wrapper = self.env_wrapper, self._eval_env_wrapper
            try:
                return super().create_envs(n_envs, eval_env, no_log)
            finally:
                self.env_wrapper = train_wrapper

    return PerSlotEvaluationExperimentManager


def main(argv: list[str] | None = None, hyperparams: dict[str, Any] | None = None) -> int:
    """Run rl-zoo3's ``train()`` on ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    :param hyperparams: overrides of the entry that may hold Python objects (see
        :func:`experiment_manager_class`); from Python only.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    own, rest = _own_parser().parse_known_args(argv)
    if any(arg in ("-h", "--help") for arg in argv):
        print(__doc__)
    zoo.register()
    import rl_zoo3.train

    saved_argv, saved_manager = sys.argv, rl_zoo3.train.ExperimentManager
    sys.argv = ["sb3-d3ql train", *zoo_argv(rest)]
    rl_zoo3.train.ExperimentManager = experiment_manager_class(
        hyperparams, own.max_slots, progress=not own.no_progress
    )
    try:
        with tuning.heartbeat_storages(own.heartbeat_interval, own.grace_period, own.max_retry):
            rl_zoo3.train.train()
    finally:
        sys.argv, rl_zoo3.train.ExperimentManager = saved_argv, saved_manager
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``sb3-d3ql train`` / ``python -m sb3_d3ql.train``: rl-zoo3's own train script, with D3QL.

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
interval), ``--max-retry N`` (default 3): see :func:`sb3_d3ql.tuning.make_storage`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sb3_d3ql import tuning, zoo

#: Slots of the one evaluation episode of a UAV env (the objective's "long evaluation").
UAV_EVAL_SLOTS = 10_000


def _own_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-d3ql train", add_help=False, allow_abbrev=False)
    parser.add_argument("--heartbeat-interval", type=int, default=tuning.DEFAULT_HEARTBEAT_INTERVAL)
    parser.add_argument("--grace-period", type=int, default=None)
    parser.add_argument("--max-retry", type=int, default=tuning.DEFAULT_MAX_RETRY)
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


def experiment_manager_class() -> type:
    """rl-zoo3's ``ExperimentManager`` with per-slot evaluation envs (see the module docstring)."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_wrapper_class

    class PerSlotEvaluationExperimentManager(ExperimentManager):
        def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> Any:
            self._eval_env_wrapper = get_wrapper_class(zoo.per_slot_hyperparams(hyperparams))
            return super()._preprocess_hyperparams(hyperparams)

        def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
            if not eval_env:
                return super().create_envs(n_envs, eval_env, no_log)
            train_wrapper, self.env_wrapper = self.env_wrapper, self._eval_env_wrapper
            try:
                return super().create_envs(n_envs, eval_env, no_log)
            finally:
                self.env_wrapper = train_wrapper

    return PerSlotEvaluationExperimentManager


def main(argv: list[str] | None = None) -> int:
    """Run rl-zoo3's ``train()`` on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    own, rest = _own_parser().parse_known_args(argv)
    if any(arg in ("-h", "--help") for arg in argv):
        print(__doc__)
    zoo.register()
    import rl_zoo3.train

    saved_argv, saved_manager = sys.argv, rl_zoo3.train.ExperimentManager
    sys.argv = ["sb3-d3ql train", *zoo_argv(rest)]
    rl_zoo3.train.ExperimentManager = experiment_manager_class()
    try:
        with tuning.heartbeat_storages(own.heartbeat_interval, own.grace_period, own.max_retry):
            rl_zoo3.train.train()
    finally:
        sys.argv, rl_zoo3.train.ExperimentManager = saved_argv, saved_manager
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``sb3-d3ql train``: rl-zoo3's own train script with D3QL; :func:`train_model` from Python.

``sb3-d3ql train`` is ``rl_zoo3.train.train()`` itself, called after :func:`sb3_d3ql.zoo.register`
with :class:`ExperimentManager` in place of rl-zoo3's and a few defaults added to the command
line; every rl-zoo3 flag keeps its meaning (``python -m rl_zoo3.train -h`` lists them). The
defaults, each applied only when its flag is absent:

- ``--conf-file zoo_configs/<algo>.yml`` when that file has an entry for ``--env`` (always for
  ``d3ql``, which rl-zoo3 does not ship);
- for a UAV env (``envs.ENV_IDS``): ``--eval-episodes 1``: evaluations (and the Optuna
  objective) run one long episode of :data:`UAV_EVAL_SLOTS` slots;
- with ``-optimize``: ``--storage sqlite:///<log-folder>/<algo>/optuna.db`` and
  ``--study-name <algo>_<env>`` (then ``_`` and the ``--env-kwargs`` items, and ``_n<N>`` for
  ``-n N``: :func:`sb3_d3ql.zoo.tuning.default_study_name`), so a study persists and resumes,
  and one of another setting or budget is a study of its own.

Where this project's manager differs from rl-zoo3's (:class:`ExperimentManager`):

- ``--env-kwargs`` (and ``env_kwargs`` from Python), and an ``env_kwargs`` override (``-params``
  or Python hyperparameters), are merged over the entry's ``env_kwargs`` (rl-zoo3 replaces the
  whole dict): ``--env-kwargs t_b:30`` trains the entry at ``t_b = 30`` and keeps its exploring
  starts and episode length;
- the evaluation envs of a UAV entry (the zoo's ``EvalCallback`` and the Optuna objective) get
  the same config overrides, start from ``s = 0, e = E`` (no ``random_start``), last
  :data:`UAV_EVAL_SLOTS` slots, and are built without the decision wrappers of the entry
  (:func:`sb3_d3ql.zoo.per_slot_hyperparams`): a model trained on decisions is scored per slot,
  replaying its decisions in ``predict``, as every other evaluation of this package scores it;
- a slot budget (``StopTrainingOnSlotBudget`` in the entry's ``callback`` list, or
  ``--max-slots``) is met: a budget above the entry's raises ``n_timesteps`` in proportion
  (unless ``-n`` or an ``n_timesteps`` override is given), ``config.yml`` records the budget
  trained with, and a run whose ``n_timesteps`` ended before its slot budget is an error
  (:class:`BudgetNotMetError`), not a finished run. ``-n N`` alone (no ``--max-slots``) makes
  the budget ``N`` model steps (decisions, for a decision-level entry): the entry's slot budget
  is then not applied, and the progress bar counts model steps;
- the keyword arguments of the entry's callbacks that are worth tuning
  (:data:`sb3_d3ql.zoo.tuning.CALLBACK_PARAMS`) are hyperparameters: ``-optimize`` samples
  ``gradient_steps_per_slot`` (the ``per_slot`` of a ``GradientStepsPerSlot``, instead of the
  ``gradient_steps`` it overwrites) and ``reward_rate_horizon`` (the ``horizon`` of a
  ``GreedyRewardRate``) on an entry with those callbacks (:meth:`ExperimentManager.objective`),
  and, as overrides (``-params gradient_steps_per_slot:0.4``, ``--trial-id``), they are written
  into those callbacks' arguments (:meth:`ExperimentManager.read_hyperparameters`);
- with ``-optimize``, a D3QL trial's sampled ``policy_kwargs`` (``net_arch``,
  ``dueling_aggregation``) are merged over the entry's (rl-zoo3 replaces them): a trial of a
  UAV entry keeps its ``RBFFeaturesExtractor``; the trial records the entry's, and a run of it
  (``--trial-id``) merges them the same way (:meth:`ExperimentManager.load_trial`);
- with ``-optimize``, a training with a slot budget is evaluated every ``max_slots /
  --n-evaluations`` slots, the last time when the budget is met
  (:class:`sb3_d3ql.zoo.trial_eval.SlotTrialEvalCallback`); the zoo evaluates every
  ``n_timesteps / --n-evaluations`` model steps, which a slot budget may never reach.

Own flags (removed before the zoo parses the rest): ``--max-slots N``, the training budget in
slots; ``--no-progress``: no progress bar (by default training shows one,
:class:`sb3_d3ql.common.callbacks.SlotProgressBar`); for RDB storages with ``-optimize``,
``--heartbeat-interval SECONDS`` (default 60), ``--grace-period SECONDS`` (default twice the
interval), ``--max-retry N`` (default 3): see :func:`sb3_d3ql.zoo.tuning.make_storage`.
Bad flags and values end with a one-line ``sb3-d3ql train: error: ...`` and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import optuna
import rl_zoo3.exp_manager

from sb3_d3ql import zoo
from sb3_d3ql.common.files import check_log_folder
from sb3_d3ql.zoo import trial_eval, tuning

#: Slots of the one evaluation episode of a UAV env (the objective's "long evaluation").
UAV_EVAL_SLOTS = 10_000
#: ``env_kwargs`` of a UAV entry that shape training only; its evaluation envs leave them out.
TRAINING_ONLY_ENV_KWARGS = ("random_start", "max_episode_steps")
#: The budget callback's name in a zoo entry's ``callback`` list.
SLOT_BUDGET = "sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget"


class BudgetNotMetError(RuntimeError):
    """A training's ``n_timesteps`` (model steps) ended before its slot budget."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (``KeyboardInterrupt``) stopped a training: rl-zoo3 saved the partial model, which
    is not the run asked for."""


class ExperimentManager(rl_zoo3.exp_manager.ExperimentManager):
    """rl-zoo3's ``ExperimentManager`` with this project's env kwargs, evaluation envs, slot
    budgets and callback parameters (see the module docstring).

    :param args: as rl-zoo3's (the namespace saved to ``args.yml``), then rl-zoo3's own
        positional and keyword arguments;
    :param python_hyperparams: overrides of the entry applied after the YAML like ``-params``,
        whose values may be Python objects (a ``callback`` list holding a ``TransferCallback``).
    :param max_slots: the training budget in slots (replaces the entry's
        ``StopTrainingOnSlotBudget``, or adds one); ``None`` keeps the entry's.
    :param progress: add a :class:`~sb3_d3ql.common.callbacks.SlotProgressBar` (not when
        optimizing).
    """

    def __init__(
        self,
        *args: Any,
        python_hyperparams: dict[str, Any] | None = None,
        max_slots: int | None = None,
        progress: bool = True,
        **kwargs: Any,
    ) -> None:
        # This thread's trial's callback spec (see specified_callbacks); before rl-zoo3's
        # __init__, which sets specified_callbacks.
        self._trial_state = threading.local()
        # The policy_kwargs as given (read_hyperparameters sets it): what a trial records.
        self._policy_kwargs_text: str | dict[str, Any] | None = None
        super().__init__(*args, **kwargs)
        if python_hyperparams:
            self.custom_hyperparams = {**(self.custom_hyperparams or {}), **python_hyperparams}
        if max_slots is not None and (
            isinstance(max_slots, bool) or not isinstance(max_slots, int) or max_slots < 1
        ):
            raise ValueError(f"max_slots must be an integer >= 1, got {max_slots!r}")
        self.max_slots = max_slots
        self.progress = progress

    @property
    def specified_callbacks(self) -> Any:
        """The entry's ``callback`` spec, from which rl-zoo3's ``objective`` builds each trial's
        callbacks; within :meth:`objective`, the spec of the trial this thread runs (rl-zoo3's
        ``--n-jobs`` runs trials in threads that share the manager)."""
        return getattr(self._trial_state, "callbacks", self._specified_callbacks)

    @specified_callbacks.setter
    def specified_callbacks(self, value: Any) -> None:
        self._specified_callbacks = value

    def objective(self, trial: optuna.Trial) -> float:
        """rl-zoo3's objective, with the callback parameters first: on an entry whose callbacks
        have :data:`~sb3_d3ql.zoo.tuning.CALLBACK_PARAMS`, the trial samples them
        (:func:`~sb3_d3ql.zoo.tuning.sample_callback_params`: ``gradient_steps_per_slot``,
        after which :func:`~sb3_d3ql.zoo.tuning.sample_d3ql_params` samples no
        ``gradient_steps``; ``reward_rate_horizon``) and its callbacks are built from a copy of
        the entry's spec with those values (:func:`~sb3_d3ql.zoo.tuning.set_callback_params`).
        They are ``trial.params`` like the rest: the zoo's report shows them, and ``--trial-id``
        (or ``-params`` with the printed values) applies them (:meth:`read_hyperparameters`).
        A training with a slot budget is evaluated on a schedule of slots
        (:class:`~sb3_d3ql.zoo.trial_eval.SlotTrialEvalCallback`). A D3QL trial's
        ``policy_kwargs`` go over the entry's (:func:`~sb3_d3ql.zoo.tuning.entry_policy_kwargs`)."""
        trial_eval.install()  # evaluations on the slot budget's schedule
        callbacks = zoo.entry_callbacks({"callback": self._specified_callbacks})
        sampled = tuning.sample_callback_params(trial, callbacks)
        given = self._hyperparams.get("policy_kwargs")
        with tuning.entry_policy_kwargs(given, self._policy_kwargs_text):
            if not sampled:
                return super().objective(trial)
            self._trial_state.callbacks = tuning.set_callback_params(callbacks, sampled)
            try:
                return super().objective(trial)
            finally:
                del self._trial_state.callbacks

    def load_trial(
        self, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True
    ) -> dict[str, Any]:
        """rl-zoo3's (a trial's parameters, converted to hyperparameters), with the trial's
        ``policy_kwargs`` merged over those it was merged over in :meth:`objective` (the
        trial's :data:`~sb3_d3ql.zoo.tuning.ENTRY_POLICY_KWARGS_ATTR`; a trial without it, e.g.
        of another sampler, is as in rl-zoo3), so that it trains what the trial trained."""
        params = super().load_trial(storage, study_name, trial_id, convert)
        if convert and isinstance(params.get("policy_kwargs"), dict):
            source: Any = tuning.journal_storage(storage) if storage.endswith(".log") else storage
            study = optuna.load_study(study_name=study_name, storage=source)
            trial = study.trials[trial_id] if trial_id is not None else study.best_trial
            text = trial.user_attrs.get(tuning.ENTRY_POLICY_KWARGS_ATTR)
            params["policy_kwargs"] = tuning.policy_kwargs_over_entry(text, params["policy_kwargs"])
        return params

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        # rl-zoo3 replaces the entry's env_kwargs by an override's (-params, Python) and then by
        # --env-kwargs; here each is merged over the one before.
        given, self.env_kwargs = self.env_kwargs, {}
        custom = dict(self.custom_hyperparams or {})
        if self.trial_id == 0 and self.storage and self.study_name:
            # rl-zoo3 reads a trial only for a truthy id; trial 0 goes between the entry and
            # the overrides, where the zoo puts any other trial.
            print("Loading from Optuna study...")
            custom = {**self.load_trial(self.storage, self.study_name, 0), **custom}
        override = custom.pop("env_kwargs", None) or {}
        saved_custom, self.custom_hyperparams = self.custom_hyperparams, custom
        try:
            hyperparams, saved = super().read_hyperparameters()
        finally:
            self.env_kwargs, self.custom_hyperparams = given, saved_custom
        # Callback parameters (an override, a --trial-id's params) go into their callbacks.
        params = {k: hyperparams.pop(k) for k in tuning.CALLBACK_PARAMS if k in hyperparams}
        if params:
            callbacks = zoo.entry_callbacks(hyperparams)
            hyperparams["callback"] = tuning.set_callback_params(callbacks, params)
            for key in params:
                saved.pop(key, None)
        merged = {**(hyperparams.get("env_kwargs") or {}), **override, **given}
        if merged:
            hyperparams["env_kwargs"] = saved["env_kwargs"] = merged
        if self.env_name.gym_id in zoo.uav_env_ids():
            # A bad config override is refused here, before rl-zoo3 makes the run folder.
            import gymnasium as gym

            gym.make(self.env_name.gym_id, **merged).close()
            # The setting trained on, one long episode from s = 0, e = E; an explicit
            # --eval-env-kwargs is merged over it (so it keeps the setting's config fields).
            self.eval_env_kwargs = {
                **{k: v for k, v in merged.items() if k not in TRAINING_ONLY_ENV_KWARGS},
                "max_episode_steps": UAV_EVAL_SLOTS,
                **(self._eval_env_kwargs_args or {}),
            }
        elif self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = merged
        self._apply_slot_budget(hyperparams)
        saved.update({k: hyperparams[k] for k in ("callback", "n_timesteps") if k in hyperparams})
        self._policy_kwargs_text = hyperparams.get("policy_kwargs")  # before rl-zoo3's eval
        return hyperparams, saved

    def _apply_slot_budget(self, hyperparams: dict[str, Any]) -> None:
        """Write the run's slot budget into ``hyperparams`` (so ``config.yml`` records it) and
        give it enough model steps (see the module docstring)."""
        callbacks = zoo.entry_callbacks(hyperparams)
        entry_budget = zoo.slot_budget({"callback": callbacks})
        explicit_steps = self.n_timesteps > 0 or "n_timesteps" in (self.custom_hyperparams or {})
        if self.max_slots is None:
            index = zoo.slot_budget_index(callbacks)
            if index is not None and self.n_timesteps > 0 and not self.optimize_hyperparameters:
                # -n alone: the budget asked for is n model steps, not the entry's slots.
                del callbacks[index]
                hyperparams["callback"] = callbacks
                print(
                    f"Budget: n_timesteps={self.n_timesteps} model steps (-n); the entry's slot "
                    f"budget of {entry_budget} slots is not applied (--max-slots N sets one)"
                )
            return
        index = zoo.slot_budget_index(callbacks)
        if index is None:
            callbacks.append({SLOT_BUDGET: {"max_slots": self.max_slots}})
        else:
            # Only the budget changes; the entry's other arguments of the callback stay.
            given = callbacks[index]
            kwargs = dict(next(iter(given.values())) or {}) if isinstance(given, dict) else {}
            callbacks[index] = {SLOT_BUDGET: {**kwargs, "max_slots": self.max_slots}}
        hyperparams["callback"] = callbacks
        if not explicit_steps:
            steps = int(hyperparams["n_timesteps"])
            reference = entry_budget if entry_budget is not None else steps
            if self.max_slots > reference:
                hyperparams["n_timesteps"] = math.ceil(steps * self.max_slots / reference)

    def _preprocess_hyperparams(self, entry: dict[str, Any]) -> Any:
        from rl_zoo3.utils import get_wrapper_class

        from sb3_d3ql.common.callbacks import SlotProgressBar

        self._eval_env_wrapper = get_wrapper_class(zoo.per_slot_hyperparams(entry))
        processed, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(entry)
        _check_hyperparameter_names(self.algo, processed)
        if self.progress and not self.optimize_hyperparameters:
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

    def learn(self, model: Any) -> None:
        """rl-zoo3's ``learn``, which ends quietly on Ctrl-C so that the partial model is saved;
        here whether the training reached its end is noted (``interrupted``) for
        :meth:`save_trained_model`."""
        from stable_baselines3.common.callbacks import CallbackList

        from sb3_d3ql.common.callbacks import TrainingEndMarker

        # rl-zoo3 calls its first callback's on_training_end once more, in a finally: the
        # marker goes after another callback (a no-op one if there is none).
        marker = TrainingEndMarker()
        added = [marker] if self.callbacks else [CallbackList([]), marker]
        self.callbacks.extend(added)
        try:
            super().learn(model)
        finally:
            del self.callbacks[-len(added) :]
        self.interrupted = not marker.reached

    def save_trained_model(self, model: Any) -> None:
        """Save as rl-zoo3 does, then raise :class:`TrainingInterrupted` if Ctrl-C stopped the
        training, or :class:`BudgetNotMetError` if ``n_timesteps`` ended it before its slot
        budget (the model is kept, for a look; it is not the run that was asked for)."""
        from sb3_d3ql.common.callbacks import StopTrainingOnSlotBudget

        super().save_trained_model(model)
        budgets = [c for c in self.callbacks if isinstance(c, StopTrainingOnSlotBudget)]
        if getattr(self, "interrupted", False):
            slots = f" ({budgets[0].slots} of {budgets[0].max_slots} slots)" if budgets else ""
            raise TrainingInterrupted(
                f"training interrupted after {model.num_timesteps} model steps{slots}; the "
                f"partial model is saved in {self.save_path}"
            )
        if budgets and budgets[0].slots < budgets[0].max_slots:
            raise BudgetNotMetError(
                f"training ended at n_timesteps={self.n_timesteps} model steps after "
                f"{budgets[0].slots} slots, short of the slot budget of {budgets[0].max_slots} "
                f"(model saved in {self.save_path}): raise n_timesteps (-n, or an n_timesteps "
                "override)"
            )


def _check_hyperparameter_names(algo: str, hyperparams: dict[str, Any]) -> None:
    """Refuse a hyperparameter the algorithm's constructor does not take (a misspelt key in
    the YAML or ``-params``), before the run folder is made; ``ValueError`` naming it."""
    import difflib
    import inspect

    from rl_zoo3.utils import ALGOS

    parameters = inspect.signature(ALGOS[algo].__init__).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return
    accepted = [name for name in parameters if name not in ("self", "env")]
    for name in hyperparams:
        if name not in accepted:
            close = difflib.get_close_matches(name, accepted, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{algo} has no hyperparameter {name!r}{hint}")


# ---------------------------------------------------------------------- from Python
def train_model(
    algo: str,
    env_id: str,
    seed: int,
    folder: str | os.PathLike,
    hyperparams: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_slots: int | None = None,
    n_timesteps: int | None = None,
    eval_freq: int = -1,
    save_replay_buffer: bool = False,
    progress: bool = True,
    tensorboard_log: str = "",
    verbose: int = 0,
) -> Path:
    """Train ``algo`` with its zoo entry for ``env_id`` through rl-zoo3's experiment manager
    (no command line): the entry of ``zoo_configs/<algo>.yml`` (or rl-zoo3's own), rl-zoo3's
    preprocessing, env construction, wrappers, callbacks and saving, as ``sb3-d3ql train``.

    :param algo: a zoo algorithm (``rl_zoo3.ALGOS`` after :func:`sb3_d3ql.zoo.register`).
    :param env_id: a registered Gymnasium id with an entry in the algorithm's config.
    :param seed: training seed.
    :param folder: the log folder (``-f``); the run goes to ``<folder>/<algo>/<env_id>_1``,
        which must not exist yet.
    :param hyperparams: overrides of the entry (``-params`` semantics; values may be Python
        objects, e.g. a ``callback`` list).
    :param env_kwargs: env arguments merged over the entry's (``--env-kwargs``), e.g. UAV config
        overrides ``{"t_b": 30}``.
    :param max_slots: training budget in slots (``--max-slots``); ``None``: the entry's.
    :param n_timesteps: model steps (``-n``); ``None``: the entry's (see the module docstring).
    :param eval_freq: model steps between the zoo's evaluations (``-1``: none).
    :param save_replay_buffer: also save ``replay_buffer.pkl`` (a transfer source).
    :param progress: show the slot progress bar.
    :param tensorboard_log: TensorBoard folder (``""``: none).
    :param verbose: the model's verbosity.
    :return: the saved model's path, ``<folder>/<algo>/<env_id>_1/<env_id>.zip``.
    :raises BudgetNotMetError: ``n_timesteps`` ended before the slot budget (model not saved).
    """
    import torch
    from stable_baselines3.common.utils import set_random_seed

    check_algo_env(algo, env_id)
    run_folder = zoo.run_folder(folder, algo, env_id)
    if run_folder.exists():
        raise FileExistsError(f"{run_folder} exists: train_model starts a new run folder")
    config = zoo.default_config(algo, env_id)
    args = argparse.Namespace(
        algo=algo, env=env_id, seed=seed, log_folder=str(folder), max_slots=max_slots,
        n_timesteps=n_timesteps or 0, eval_freq=eval_freq, conf_file=str(config or ""),
        env_kwargs=env_kwargs, hyperparams=hyperparams, trainer="sb3_d3ql.zoo.train.train_model",
    )  # fmt: skip
    set_random_seed(seed)
    torch.set_num_threads(1)
    uav = env_id in zoo.uav_env_ids()
    manager = ExperimentManager(
        args,
        algo,
        env_id,
        str(folder),
        tensorboard_log=tensorboard_log,
        n_timesteps=n_timesteps or 0,
        eval_freq=eval_freq,
        n_eval_episodes=1 if uav else 5,
        log_interval=-1,
        env_kwargs=dict(env_kwargs or {}),
        seed=seed,
        save_replay_buffer=save_replay_buffer,
        verbose=verbose,
        config=None if config is None else str(config),
        python_hyperparams=hyperparams,
        max_slots=max_slots,
        progress=progress,
    )
    try:
        model, _ = manager.setup_experiment()  # type: ignore[misc]
    except Exception:
        remove_unused_run_folder(manager)
        raise
    manager.learn(model)
    manager.save_trained_model(model)
    return Path(manager.save_path) / f"{env_id}.zip"


def remove_unused_run_folder(manager: ExperimentManager) -> None:
    """Remove the run folder rl-zoo3 made for ``manager`` before a bad value stopped the run
    (the model's constructor refused it): a folder without a model, which ``enjoy`` would take
    for the latest run. A folder with a saved model (``<env_id>.zip``) is left alone."""
    import shutil

    save_path = getattr(manager, "save_path", None)
    if save_path and Path(save_path).is_dir() and not any(Path(save_path).glob("*.zip")):
        shutil.rmtree(save_path, ignore_errors=True)


# ---------------------------------------------------------------------- the command line
def _own_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-d3ql train",
        add_help=False,
        allow_abbrev=False,
        usage="sb3-d3ql train [these options] [rl-zoo3's train options]",
    )
    parser.add_argument("--max-slots", type=int, default=None,
                        help="training budget in slots, replacing the entry's "
                        "StopTrainingOnSlotBudget (default: the entry's)")  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="no slot progress bar")
    parser.add_argument("--heartbeat-interval", type=int,
                        default=tuning.DEFAULT_HEARTBEAT_INTERVAL,
                        help="seconds between heartbeats of a running trial, RDB --storage "
                        f"(default: {tuning.DEFAULT_HEARTBEAT_INTERVAL})")  # fmt: skip
    parser.add_argument("--grace-period", type=int, default=None,
                        help="seconds without a heartbeat before a trial is stale "
                        "(default: Optuna's, twice the interval)")  # fmt: skip
    parser.add_argument("--max-retry", type=int, default=tuning.DEFAULT_MAX_RETRY,
                        help="times a stale trial is run again "
                        f"(default: {tuning.DEFAULT_MAX_RETRY})")  # fmt: skip
    return parser


def _peek_parser() -> argparse.ArgumentParser:
    """The zoo flags this module reads or fills in (same names and defaults as the zoo)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--env-kwargs", nargs="+", default=())
    parser.add_argument("--eval-env-kwargs", nargs="+", default=())
    parser.add_argument("-params", "--hyperparams", nargs="+", default=())
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    parser.add_argument("--storage", default=None)
    parser.add_argument("--study-name", default=None)
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("--eval-episodes", default=None)
    parser.add_argument("--n-trials", type=int, default=500)
    parser.add_argument("-n", "--n-timesteps", type=int, default=-1)
    parser.add_argument("--trial-id", type=int, default=None)
    parser.add_argument("-i", "--trained-agent", default="")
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
    if args.env in zoo.uav_env_ids() and args.eval_episodes is None:
        extra += ["--eval-episodes", "1"]
    if args.optimize_hyperparameters:
        if args.storage is None:
            extra += ["--storage", tuning.default_storage(args.log_folder, args.algo)]
        if args.study_name is None:
            extra += [
                "--study-name",
                tuning.default_study_name(args.algo, args.env, args.env_kwargs, args.n_timesteps),
            ]
    return [*argv, *extra]


def check_algo_env(algo: str, env_id: str, prefix: str = "") -> None:
    """``ValueError`` naming the parameter for an algorithm not in rl-zoo3's ``ALGOS`` (after
    :func:`sb3_d3ql.zoo.register`) or an env id Gymnasium has not registered."""
    import difflib

    import gymnasium as gym
    from rl_zoo3.utils import ALGOS

    zoo.register()
    if algo not in ALGOS:
        raise ValueError(f"{prefix}algo must be one of {sorted(ALGOS)}, got {algo!r}")
    if env_id not in gym.envs.registry:
        close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        name = "env" if prefix else "env_id"
        raise ValueError(f"{prefix}{name} {env_id!r} is not a registered Gymnasium id{hint}")


def check_trial_id(
    storage: str | None, study_name: str | None, trial_id: int, algo: str | None = None
) -> None:
    """``ValueError`` naming the flag when ``--trial-id`` cannot be read: no ``--storage`` or
    ``--study-name`` (rl-zoo3 would ignore it), no such study, no trial of that number, or a
    study that rl-zoo3 ran with another ``--algo`` than ``algo`` (its ``command``)."""
    import optuna

    if storage is None or study_name is None:
        raise ValueError("--trial-id needs --storage and --study-name (the study to read it from)")
    tuning.check_storage_url(storage, journal_suffix=".log")
    where = tuning.describe(storage)
    database = tuning.sqlite_file(storage)
    if storage.endswith(".log"):  # a journal file, as rl-zoo3's load_trial reads it
        if not Path(storage).is_file():
            raise ValueError(f"--storage {storage}: no such journal file")
        source: Any = tuning.journal_storage(storage)
    elif database is not None and not database.is_file():  # load_study would create it
        raise ValueError(f"--storage {where}: no such database file {database}")
    else:
        source = storage
    try:
        study = optuna.load_study(study_name=study_name, storage=source)
    except KeyError:
        raise ValueError(f"--study-name {study_name!r} is not a study in {where}") from None
    except Exception as error:  # not a storage URL, a database that cannot be read
        raise ValueError(
            f"--storage {where} cannot be read: {type(error).__name__}: "
            + (str(error).splitlines() or [""])[0]
        ) from None
    command = str(study.user_attrs.get("command", "")).split()
    if algo is not None and "--algo" in command:
        ran, _ = _peek_parser().parse_known_args(command)
        if ran.algo != algo:
            raise ValueError(
                f"--trial-id: study {study_name!r} was run with --algo {ran.algo} (its trials "
                f"hold {ran.algo}'s parameters), not --algo {algo}"
            )
    numbers = [t.number for t in study.trials]
    if trial_id not in numbers:
        last = f"0..{max(numbers)}" if numbers else "none"
        raise ValueError(
            f"--trial-id must be a trial number of study {study_name!r} ({last}), got {trial_id}"
        )


def plain_text(text: str) -> str:
    """A docstring for the terminal: reST roles and literals (``:func:`x` ``, double
    backquotes) as their plain text (``x``)."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text)
    return text.replace("``", "")


def check_store_dict(flag: str, items: Sequence[str]) -> None:
    """Refuse an item of a ``NAME:VALUE`` flag that rl-zoo3's ``StoreDict`` would answer with a
    traceback: no ``:``, or a VALUE that Python cannot evaluate (rl-zoo3 evaluates it in its
    ``rl_zoo3.utils`` module, as here)."""
    import rl_zoo3.utils

    for item in items:
        name, colon, value = item.partition(":")
        if not colon or not name:
            raise ValueError(f"{flag} {item}: each item is NAME:VALUE, e.g. t_b:30")
        try:
            eval(value, vars(rl_zoo3.utils))  # what rl-zoo3's StoreDict does with it
        except Exception as error:  # (any error: rl-zoo3 would raise it)
            raise ValueError(
                f"{flag} {item}: VALUE must be a Python value ({type(error).__name__}: {error}); "
                "a string is quoted inside the shell's quotes, e.g. \"config:'M_T1'\""
            ) from None


def check_argv(argv: list[str]) -> None:
    """Refuse, before anything is written, what rl-zoo3 would answer with a traceback or an
    empty run folder: an unknown algorithm or env id, a budget below 1, ``--n-trials`` below 1,
    a storage URL whose driver is not installed (``ValueError`` naming the flag)."""
    args, _ = _peek_parser().parse_known_args(argv)
    own, _ = _own_parser().parse_known_args(argv)
    check_algo_env(args.algo, args.env, prefix="--")
    zoo.check_config_dir()
    for flag, items in (
        ("--env-kwargs", args.env_kwargs),
        ("--eval-env-kwargs", args.eval_env_kwargs),
        ("-params", args.hyperparams),
    ):
        check_store_dict(flag, items)
    check_log_folder(args.log_folder)
    if own.max_slots is not None and own.max_slots < 1:
        raise ValueError(f"--max-slots must be an integer >= 1, got {own.max_slots}")
    if args.n_timesteps == 0 or args.n_timesteps < -1:
        raise ValueError(f"-n/--n-timesteps must be an integer >= 1, got {args.n_timesteps}")
    if args.trained_agent and not (
        args.trained_agent.endswith(".zip") and os.path.isfile(args.trained_agent)
    ):
        raise ValueError(
            f"-i/--trained-agent {args.trained_agent}: no such model file (a .zip that sb3-d3ql "
            "train or a model's save wrote)"
        )
    if args.trial_id is not None:
        check_trial_id(args.storage, args.study_name, args.trial_id, args.algo)
    if args.optimize_hyperparameters:
        from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER

        if args.algo not in HYPERPARAMS_SAMPLER:
            raise ValueError(
                f"-optimize: --algo {args.algo} has no hyperparameter sampler (rl-zoo3's "
                "HYPERPARAMS_SAMPLER; register one with its zoo algorithm, see "
                "docs/adding-an-algorithm.md)"
            )
        if args.n_trials < 1:
            raise ValueError(f"--n-trials must be an integer >= 1, got {args.n_trials}")
        if args.storage is not None:
            tuning.check_storage_url(args.storage, journal_suffix=".log")


def main(argv: list[str] | None = None) -> int:
    """Run rl-zoo3's ``train()`` on ``argv`` (default ``sys.argv[1:]``); returns the exit code
    (2 with a one-line message for a bad flag or value, 1 for a budget that was not met, 130
    when Ctrl-C interrupted the training)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    own, rest = _own_parser().parse_known_args(argv)
    if any(arg in ("-h", "--help") for arg in argv):
        print(plain_text(__doc__ or ""))
        print("Options of sb3-d3ql train, read before rl-zoo3's (which follow):\n")
        print(_own_parser().format_help())
    zoo.register()
    import rl_zoo3.train

    try:
        if not any(arg in ("-h", "--help") for arg in argv):
            check_argv(argv)
    except ValueError as error:
        print(f"sb3-d3ql train: error: {error}", file=sys.stderr)
        return 2

    peek, _ = _peek_parser().parse_known_args(rest)
    if peek.optimize_hyperparameters and "--no-optim-plots" not in rest:
        import importlib.util

        if importlib.util.find_spec("plotly") is None:
            print(
                "sb3-d3ql train: plotly is not installed: rl-zoo3 skips the optimization plots "
                "(pip install 'sb3-d3ql[plots]', or pass --no-optim-plots)",
                file=sys.stderr,
            )

    made: list[ExperimentManager] = []

    def manager(*args: Any, **kwargs: Any) -> ExperimentManager:
        made.append(
            ExperimentManager(
                *args, max_slots=own.max_slots, progress=not own.no_progress, **kwargs
            )
        )
        return made[-1]

    saved_argv, saved_manager = sys.argv, rl_zoo3.train.ExperimentManager
    sys.argv = ["sb3-d3ql train", *zoo_argv(rest)]
    rl_zoo3.train.ExperimentManager = manager
    try:
        with tuning.heartbeat_storages(own.heartbeat_interval, own.grace_period, own.max_retry):
            rl_zoo3.train.train()
    except BudgetNotMetError as error:
        print(f"sb3-d3ql train: error: {error}", file=sys.stderr)
        return 1
    except TrainingInterrupted as error:
        print(f"sb3-d3ql train: {error}", file=sys.stderr)
        return 130
    except (ValueError, tuning.StorageError, FileNotFoundError) as error:
        # (FileNotFoundError: a file an entry names, such as a TransferCallback's source.)
        if peek.optimize_hyperparameters and str(error) == "Record does not exist.":
            # rl-zoo3 reads study.best_trial, which Optuna refuses without a complete trial.
            print(
                "sb3-d3ql train: error: -optimize: no trial completed (each was pruned or "
                "failed; the log above says why, e.g. an -n that ends a trial before its "
                "slot budget)",
                file=sys.stderr,
            )
            return 1
        for refused in made:
            remove_unused_run_folder(refused)
        message = str(error).strip().splitlines()
        line = message[-1] if message else repr(error)
        print(f"sb3-d3ql train: error: {line}", file=sys.stderr)
        return 2
    finally:
        sys.argv, rl_zoo3.train.ExperimentManager = saved_argv, saved_manager
    return 0


if __name__ == "__main__":
    sys.exit(main())

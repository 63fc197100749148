"""sb3-d3ql inside rl-zoo3: registration of the algorithms, the Optuna samplers and the UAV envs.

rl-zoo3 looks everything up in module-level tables: the algorithm classes in
``rl_zoo3.ALGOS`` (``rl_zoo3.utils.ALGOS``), the Optuna samplers in
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` and the converters from a trial's params back to
hyperparameters (``--trial-id``) in ``HYPERPARAMS_CONVERTER``. :func:`register` adds this
project's entries to those very dicts (in place, so every module that imported them sees them)
and imports :mod:`envs`, which registers the UAV Gymnasium ids. After it, rl-zoo3's own
``train()``/``enjoy()`` know ``--algo d3ql`` and ``--env UAVDataCollection-v0``.

:class:`PerSlotEpisodeStatistics` is the hook that turns the zoo's objective into the paper's
metric: see its docstring and ``docs/zoo.md``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import yaml

from sb3_d3ql.common.imports import import_object

#: Environment variable naming a folder of ``<algo>.yml`` files that replaces :func:`config_dir`.
CONFIG_DIR_ENV = "SB3_D3QL_ZOO_CONFIGS"


def config_dir() -> Path:
    """The folder of this project's rl-zoo3 hyperparameter files (``zoo_configs/``).

    ``$SB3_D3QL_ZOO_CONFIGS`` if set. Else the installed package data ``sb3_d3ql/zoo_configs/``
    (the top-level ``zoo_configs/`` of the repository, which ``pyproject.toml`` installs as the
    package ``sb3_d3ql.zoo_configs``), found with :mod:`importlib.resources`. Else, when the
    package is imported from a checkout (an editable install or the repository on
    ``sys.path``: ``sb3_d3ql/`` then has no ``zoo_configs/``), the repository's ``zoo_configs/``
    next to the ``sb3_d3ql`` package.
    """
    override = os.environ.get(CONFIG_DIR_ENV)
    if override:
        return Path(override)
    # The files of the regular package sb3_d3ql (a real folder when imported from the file
    # system), not files("sb3_d3ql.zoo_configs"): that folder has no __init__.py, and
    # setuptools' editable finder does not import such a subpackage mapped out of its parent.
    installed = resources.files("sb3_d3ql").joinpath("zoo_configs")
    if isinstance(installed, Path) and installed.is_dir():
        return installed
    checkout = Path(__file__).resolve().parents[2] / "zoo_configs"
    if checkout.is_dir():
        return checkout
    return Path(str(installed))


def check_config_dir() -> None:
    """Refuse a ``$SB3_D3QL_ZOO_CONFIGS`` that is not a folder (``ValueError`` naming it)."""
    override = os.environ.get(CONFIG_DIR_ENV)
    if override and not Path(override).is_dir():
        where = "" if Path(override).is_absolute() else f" (relative to {Path.cwd()})"
        raise ValueError(
            f"{CONFIG_DIR_ENV}={override}: no such folder{where}; it names a folder of "
            "<algo>.yml zoo files, such as docs/results/full/zoo_configs of the repository"
        )


def default_config(algo: str, env_id: str) -> Path | None:
    """This project's hyperparameter file for ``algo`` if it has an entry for ``env_id``.

    :return: ``<config_dir>/<algo>.yml`` when it exists and either has a top-level key
        ``env_id`` or is the file of an algorithm rl-zoo3 does not ship (:data:`ZOO_ALGOS`);
        else ``None`` (rl-zoo3's own ``hyperparams/<algo>.yml`` then applies).
    """
    path = config_dir() / f"{algo}.yml"
    if not path.is_file():
        return None
    with open(path) as f:
        entries = yaml.safe_load(f) or {}
    if env_id in entries or algo in ZOO_ALGOS:
        return path
    return None


def entry(algo: str, env_id: str) -> dict[str, Any]:
    """The raw YAML entry of ``env_id`` in this project's ``<algo>.yml`` (before rl-zoo3's
    preprocessing; ``KeyError`` if there is none)."""
    path = default_config(algo, env_id)
    if path is None:
        raise KeyError(f"zoo_configs/{algo}.yml has no entry for {env_id!r}")
    with open(path) as f:
        return (yaml.safe_load(f) or {})[env_id]


def entry_digest(algo: str, env_id: str) -> str:
    """A short hash of the entry of ``env_id`` in ``<algo>.yml`` (its values, order-free): runs
    keyed with it are redone when the entry changes."""
    path = default_config(algo, env_id)
    if path is None:
        raise KeyError(f"zoo_configs/{algo}.yml has no entry for {env_id!r}")
    return _digest(str(path), path.stat().st_mtime_ns, env_id)


def folder_digests(folder: str | Path, env_id: str) -> set[str]:
    """The :func:`entry_digest` of ``env_id``'s entry in every ``<algo>.yml`` of ``folder`` that
    has one (the entries a folder of results keeps beside its runs)."""
    digests = set()
    for path in sorted(Path(folder).glob("*.yml")):
        with open(path) as f:
            entries = yaml.safe_load(f) or {}
        if env_id in entries:
            digests.add(_values_digest(entries[env_id]))
    return digests


@functools.lru_cache(maxsize=64)
def _digest(path: str, mtime_ns: int, env_id: str) -> str:
    with open(path) as f:
        return _values_digest((yaml.safe_load(f) or {})[env_id])


def _values_digest(values: Any) -> str:
    """The first 8 hex digits of the SHA-1 of an entry's values (JSON, keys sorted)."""
    text = json.dumps(values, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def run_folder(folder: str | Path, algo: str, env_id: str) -> Path:
    """The folder rl-zoo3 saves the first run of ``algo`` on ``env_id`` in under ``folder``,
    ``<folder>/<algo>/<env_id>_1``: the model is :func:`model_file`, the replay buffer (when
    saved) ``replay_buffer.pkl`` beside it."""
    return Path(folder) / algo / f"{env_id}_1"


def model_file(folder: str | Path, algo: str, env_id: str) -> Path:
    """The model rl-zoo3 saves in :func:`run_folder`: ``<env_id>.zip``."""
    return run_folder(folder, algo, env_id) / f"{env_id}.zip"


def entry_callbacks(entry: dict[str, Any]) -> list[Any]:
    """A zoo entry's ``callback`` value as a list (rl-zoo3 takes one item or a list)."""
    callbacks = entry.get("callback") or []
    return list(callbacks) if isinstance(callbacks, list) else [callbacks]


def callback_name(item: Any) -> str | None:
    """The class name of a zoo ``callback`` item (``"pkg.mod.Name"`` or ``{"pkg.mod.Name":
    kwargs}``: ``"Name"``); ``None`` for anything else (an instance)."""
    path = next(iter(item)) if isinstance(item, dict) and len(item) == 1 else item
    return path.rpartition(".")[2] if isinstance(path, str) else None


def slot_budget_index(callbacks: list[Any]) -> int | None:
    """Position of the ``StopTrainingOnSlotBudget`` in a ``callback`` list (a YAML item or an
    instance); ``None`` when it has none."""
    from sb3_d3ql.common.callbacks import StopTrainingOnSlotBudget

    for i, callback in enumerate(callbacks):
        if isinstance(callback, StopTrainingOnSlotBudget):
            return i
        if callback_name(callback) == "StopTrainingOnSlotBudget":
            return i
    return None


def slot_budget(entry: dict[str, Any]) -> int | None:
    """The ``max_slots`` of the ``StopTrainingOnSlotBudget`` in a zoo entry's ``callback`` list
    (a YAML item or an instance; ``None``: the entry has none, its budget is ``n_timesteps``
    model steps)."""
    callbacks = entry_callbacks(entry)
    index = slot_budget_index(callbacks)
    if index is None:
        return None
    callback = callbacks[index]
    if isinstance(callback, str):
        raise ValueError(f"{callback} in a callback list needs its max_slots argument")
    if isinstance(callback, dict):
        kwargs = next(iter(callback.values())) or {}
        if "max_slots" not in kwargs:
            raise ValueError(f"{next(iter(callback))} in a callback list needs max_slots")
        return int(kwargs["max_slots"])
    return int(callback.max_slots)


def uav_env_ids() -> tuple[str, ...]:
    """The registered UAV Gymnasium ids (importing :mod:`envs` registers them)."""
    import envs

    return tuple(envs.ENV_IDS)


@dataclass(frozen=True)
class ZooAlgorithm:
    """An algorithm this project adds to rl-zoo3, each part as ``"module:attribute"``.

    :param algorithm: the SB3-style class (``rl_zoo3.ALGOS``).
    :param sampler: Optuna sampler with rl-zoo3's signature (``HYPERPARAMS_SAMPLER``), for
        ``-optimize``; ``None``: none.
    :param converter: a trial's params -> hyperparameters (``HYPERPARAMS_CONVERTER``, for
        ``--trial-id``); ``None``: none.
    """

    algorithm: str
    sampler: str | None = None
    converter: str | None = None


#: The algorithms this project adds to rl-zoo3, by zoo name. A new algorithm is its folder,
#: its ``zoo_configs/<name>.yml`` and one line here (``docs/zoo.md``, "Adding an algorithm").
ZOO_ALGOS: dict[str, ZooAlgorithm] = {
    "d3ql": ZooAlgorithm(
        "sb3_d3ql.d3ql:D3QL",
        "sb3_d3ql.zoo.tuning:sample_d3ql_params",
        "sb3_d3ql.zoo.tuning:convert_d3ql_params",
    ),
    "qlearning": ZooAlgorithm(
        "sb3_d3ql.qlearning:QLearning",
        "sb3_d3ql.zoo.tuning:sample_qlearning_params",
        "sb3_d3ql.zoo.tuning:convert_qlearning_params",
    ),
}


#: Names a zoo entry's ``policy_kwargs`` string may use besides rl-zoo3's own (rl-zoo3 evaluates
#: the string in its module ``rl_zoo3.exp_manager``, to which :func:`register` adds these):
#: name -> ``"module:attribute"``.
POLICY_KWARGS_NAMES = {"RBFFeaturesExtractor": "sb3_d3ql.common.features:RBFFeaturesExtractor"}


def policy_kwargs(value: str | dict[str, Any] | None) -> dict[str, Any]:
    """A zoo entry's ``policy_kwargs`` as rl-zoo3 reads it: a string evaluated in rl-zoo3's
    names and :data:`POLICY_KWARGS_NAMES`, a dict as it is (``None``: ``{}``)."""
    if not isinstance(value, str):
        return dict(value or {})
    import rl_zoo3.exp_manager

    register()
    return dict(eval(value, dict(vars(rl_zoo3.exp_manager))))


def register() -> None:
    """Add :data:`ZOO_ALGOS` and the UAV envs to rl-zoo3's tables (idempotent).

    For each ``name``: ``rl_zoo3.ALGOS[name]`` (the class; e.g. ``ALGOS["d3ql"] =
    sb3_d3ql.D3QL``), ``HYPERPARAMS_SAMPLER[name]`` and ``HYPERPARAMS_CONVERTER[name]`` (when
    it has them, e.g. :func:`~sb3_d3ql.zoo.tuning.sample_d3ql_params`); then ``import envs``
    (the UAV ids), so ``--gym-packages envs`` is optional. Existing entries of rl-zoo3
    (``dqn``, ``qrdqn``, ...) are left untouched. The :data:`POLICY_KWARGS_NAMES` become names
    of ``rl_zoo3.exp_manager``, where rl-zoo3 evaluates ``policy_kwargs`` strings.
    """
    import rl_zoo3.exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    import envs  # noqa: F401  (registers the UAV Gymnasium ids)

    for name, parts in ZOO_ALGOS.items():
        ALGOS[name] = import_object(parts.algorithm)
        if parts.sampler is not None:
            HYPERPARAMS_SAMPLER[name] = import_object(parts.sampler)
        if parts.converter is not None:
            HYPERPARAMS_CONVERTER[name] = import_object(parts.converter)
    for name, target in POLICY_KWARGS_NAMES.items():
        setattr(rl_zoo3.exp_manager, name, import_object(target))


def is_decision_wrapper(entry: Any) -> bool:
    """Whether an ``env_wrapper`` entry of a zoo config (``"module.Class"`` or
    ``{"module.Class": kwargs}``) makes decisions of several steps: its class has a
    ``decision_format`` (as :class:`envs.wrappers.DecisionWrapper`)."""
    import importlib

    name = next(iter(entry)) if isinstance(entry, dict) else entry
    module, _, cls = str(name).rpartition(".")
    return hasattr(getattr(importlib.import_module(module), cls), "decision_format")


def per_slot_hyperparams(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """``hyperparams`` with the decision wrappers removed from ``env_wrapper``: the env on
    which a model trained on decisions is evaluated (its ``predict`` replays the decisions)."""
    wrappers = hyperparams.get("env_wrapper")
    if wrappers is None:
        return hyperparams
    wrappers = wrappers if isinstance(wrappers, list) else [wrappers]
    return {**hyperparams, "env_wrapper": [w for w in wrappers if not is_decision_wrapper(w)]}


class PerSlotEpisodeStatistics(gym.Wrapper):
    """Report each episode's reward per slot instead of its return, in ``info["episode"]``.

    rl-zoo3 wraps every env (training and evaluation) in SB3's ``Monitor`` and then in the
    ``env_wrapper`` of the YAML entry. SB3's ``evaluate_policy`` (used by the zoo's
    ``EvalCallback`` and Optuna's ``TrialEvalCallback``) and the ``rollout/ep_rew_mean`` log
    read the episode statistic from ``info["episode"]["r"]`` that ``Monitor`` writes at the end
    of an episode. This wrapper, declared as ``env_wrapper`` of the UAV entries, replaces that
    ``r`` by ``r / l`` (the episode's average reward per slot, eq. 5 over the episode) and keeps
    the return as ``info["episode"]["return"]``. So the zoo's objective, ``eval/mean_reward``
    and ``rollout/ep_rew_mean`` are in reward per slot, whatever the episode length; rewards,
    observations and learning are unchanged (the ``monitor.csv`` files keep the returns).

    With a UAV env, one slot = one step, so this is the paper's average reward per slot.
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = info.get("episode")
        if episode is not None and episode.get("l", 0) > 0:
            info = {
                **info,
                "episode": {
                    **episode,
                    "r": float(episode["r"]) / int(episode["l"]),
                    "return": episode["r"],
                },
            }
        return obs, reward, terminated, truncated, info

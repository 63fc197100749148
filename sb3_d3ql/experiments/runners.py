"""One run of the evaluation: algorithm name -> train (if a learner) + evaluate.

A :class:`RunSpec` names one point of an experiment's grid (experiment, setting, algorithm,
seed, budgets); :func:`execute` runs it and returns a JSON-serialisable record: the
``envs.evaluate`` metrics of the final policy (per-slot averages over one long episode), the
learning curve (Fig. 6a) and the energy trace (Fig. 6b) when asked for, and the wall time.

:data:`ALGORITHMS` is the algorithm table: the fixed speeds, the exact optima of
``envs.solve`` (average reward, without return, discounted), Q-learning, D3QL, D3QL-NoRA and
D3QL-TL, each under its CSV ``algorithm`` name; :func:`get_algorithm` looks a name up.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import hashlib
import io
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs import (
    SOURCE_ENV_ID,
    NearStationSelector,
    UAVConfig,
    UAVDataCollectionEnv,
    evaluate,
    fixed_speed_policies,
    solve,
)
from envs.solver import build_transition_table, policy_gain
from sb3_d3ql import zoo
from sb3_d3ql.common.callbacks import SlotCounter
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.common.reward_rate import DEFAULT_HORIZON
from sb3_d3ql.experiments.learning_curve import LearningCurveCallback
from sb3_d3ql.experiments.presets import PAPER_GAMMA, sweep_config
from sb3_d3ql.transfer import TransferCallback

#: What an algorithm's run returns: the policy, the config it is scored on, extra record
#: fields and its learning curve (``[[training slots, average reward per slot], ...]``).
Result = tuple[Any, UAVConfig, dict[str, Any], list[list[float]]]

#: Seeds of the evaluation episodes are offset from the training seeds.
EVAL_SEED_OFFSET = 10_000
#: The zoo id every learner trains on; a run's setting reaches the env as config overrides in
#: ``env_kwargs`` (``UAVDataCollectionEnv(**overrides)``).
ZOO_ENV_ID = SOURCE_ENV_ID
#: Radius (metres) around the station of the experiences D3QL-TL transfers.
TL_RADIUS = 20.0
#: Zoo overrides of every transfer learner: it trains from its first step (Algorithm 3 of the
#: paper), on the transferred experiences or from the transferred Q-network.
TL_OVERRIDES: dict[str, Any] = {"learning_starts": 0}


@dataclass(frozen=True)
class RunSpec:
    """One point of a grid; everything that changes the result is part of :attr:`key`.

    :param experiment: ``"convergence"``, ``"policy"``, a sweep name, ``"discount"`` or
        ``"transfer1"``/``"transfer2"``.
    :param algorithm: a key of :data:`ALGORITHMS`.
    :param seed: training seed (the evaluation episode uses ``seed + EVAL_SEED_OFFSET``).
    :param sweep: the swept parameter (``"t_b"``, ``"v_r"``, ``"p3"``, ``"E"``) or ``None``
        (``M_S``).
    :param value: the swept value (or, for ``"discount"``, the discount factor).
    :param budget: training steps (slots) of a learner; 0 for the fixed speeds and the solver.
    :param eval_slots: slots of the final ``envs.evaluate`` episode.
    :param curve_points: evaluations along the learning curve (0: none).
    :param curve_eval_slots: slots of each learning-curve evaluation.
    :param trace_slots: slots of the recorded energy trace (0: none).
    :param hyperparameters: overrides of the learner's zoo entry, as sorted items.
    :param source_budget: transfer learners only: training slots of the source, a D3QL run
        of the same seed (D3QL-TL: of the same setting; ``tl_*``: of ``M_S``). ``0``: ``budget``.
    :param scenario: the scenario swept or learned (``"M_S"``, ``"M_T1"``, ``"M_T2"``).
    :param n_experiences: ``tl_experience``/``tl_hybrid``: experiences transferred.
    """

    experiment: str
    algorithm: str
    seed: int = 0
    sweep: str | None = None
    value: float | None = None
    budget: int = 0
    eval_slots: int = 50_000
    curve_points: int = 0
    curve_eval_slots: int = 0
    trace_slots: int = 0
    hyperparameters: tuple[tuple[str, Any], ...] = ()
    source_budget: int = 0
    scenario: str = "M_S"
    n_experiences: int = 0

    @property
    def setting(self) -> str:
        """Human-readable setting, e.g. ``"M_S"``, ``"t_b=5"``, ``"gamma=0.9"``, ``"M_T1"``."""
        prefix = "" if self.scenario == "M_S" else self.scenario
        if self.sweep is not None:
            return f"{prefix}{':' if prefix else ''}{self.sweep}={self.value:g}"
        if self.value is not None:
            return f"gamma={self.value:g}"
        return prefix or "M_S"

    @property
    def key(self) -> str:
        """Stable identity of the run (storage and file name safe)."""
        parts = [self.experiment, self.setting, self.algorithm, f"seed{self.seed}"]
        parts += [f"steps{self.budget}", f"eval{self.eval_slots}"]
        if self.curve_points:
            parts.append(f"curve{self.curve_points}x{self.curve_eval_slots}")
        if self.trace_slots:
            parts.append(f"trace{self.trace_slots}")
        if self.hyperparameters:
            parts.append("hp" + ",".join(f"{k}={v}" for k, v in self.hyperparameters))
        return "|".join(parts + self._transfer_parts() + self._entry_parts())

    @property
    def train_key(self) -> str:
        """Identity of the training: :attr:`key` without the experiment and the evaluation
        fields (a learning curve is evaluated on other envs and does not change training), so
        runs that differ only in how they are scored share one trained model. A sweep point
        whose config is ``M_S`` itself (no :meth:`config_overrides`: ``t_b = 10``, ``v_r = 1``,
        ``p3 = 0.6``, ``E = 300``) trains as ``M_S``: the same env, the same model; a transfer
        source of ``budget`` slots is keyed as the default one."""
        setting = "M_S" if self.sweep is not None and not self.config_overrides() else self.setting
        parts = [setting, self.algorithm, f"seed{self.seed}", f"slots{self.budget}"]
        if self.hyperparameters:
            parts.append("hp" + ",".join(f"{k}={v}" for k, v in self.hyperparameters))
        return "|".join(parts + self._transfer_parts(canonical=True) + self._entry_parts())

    def _entry_parts(self) -> list[str]:
        """``zoo<digest>`` of the learner's zoo entry (a changed entry makes a new run)."""
        algorithm = ALGORITHMS.get(self.algorithm) or zoo_learners().get(self.algorithm)
        if algorithm is None or algorithm.zoo_algo is None:
            return []
        parts = [f"zoo{zoo.entry_digest(algorithm.zoo_algo, ZOO_ENV_ID)}"]
        if algorithm.overrides is not None:
            text = repr(sorted(algorithm.overrides(self).items()))
            parts.append(f"variant{hashlib.sha1(text.encode()).hexdigest()[:8]}")
        return parts

    def _transfer_parts(self, canonical: bool = False) -> list[str]:
        """``canonical``: a source of ``budget`` slots is written as the default (``0``)."""
        source = self.source_budget
        if canonical and source == self.budget:
            source = 0
        parts = [f"source{source}"] if source else []
        return parts + ([f"n{self.n_experiences}"] if self.n_experiences else [])

    def config(self) -> UAVConfig:
        """The scenario of this run (:attr:`scenario`, at a sweep point if any)."""
        base = UAVConfig.scenario(self.scenario)
        if self.sweep is None:
            return base
        return sweep_config(self.sweep, float(self.value), base)

    def config_overrides(self) -> dict[str, Any]:
        """The fields in which :meth:`config` differs from ``M_S`` (env kwargs of the zoo id)."""
        source, config = UAVConfig.source(), self.config()
        names = [f.name for f in dataclasses.fields(UAVConfig)]
        return {n: getattr(config, n) for n in names if getattr(config, n) != getattr(source, n)}


@dataclass(frozen=True)
class Algorithm:
    """An entry of the algorithm table.

    :param name: key (CSV ``algorithm`` column); :param label: legend label.
    :param run: ``run(spec, context) -> (policy, config evaluated on, extra metrics, curve)``.
    :param learner: whether it trains (spends ``budget``).
    :param zoo_algo: the zoo algorithm a learner trains (its entry is part of the run keys).
    """

    name: str
    label: str
    run: Callable[[RunSpec, RunContext], Result]
    learner: bool = False
    zoo_algo: str | None = None
    #: ``overrides(spec)``: hyperparameters over the zoo entry that make this learner a variant
    #: of it (an ablation); part of the run keys.
    overrides: Callable[[RunSpec], dict[str, Any]] | None = None
    #: Whether a learner's env has the return action (``False``: trained and scored without it,
    #: as D3QL-NoRA; its models are kept apart from those of the env with it).
    allow_return: bool = True


# ---------------------------------------------------------------------- non-learners
def _fixed(level: str) -> Callable[[RunSpec, RunContext], Result]:
    def run(spec: RunSpec, context: RunContext) -> Result:
        config = spec.config()
        policy = fixed_speed_policies(config)[level]
        extra = {}
        if spec.experiment == "discount":  # the exact reference of that comparison
            actions = np.full((config.loop_length, config.E + 1), policy.action, dtype=np.int64)
            extra["exact_gain"] = float(policy_gain(build_transition_table(config), actions))
        return policy, config, extra, []

    return run


def _optimum(criterion: str, allow_return: bool = True) -> Callable[[RunSpec, RunContext], Result]:
    def run(spec: RunSpec, context: RunContext) -> Result:
        config = spec.config().replace(allow_return=allow_return)
        gamma = None
        if criterion == "discounted":
            own = spec.value is not None and spec.sweep is None  # a discount run's gamma
            gamma = float(spec.value) if own else PAPER_GAMMA
        result = solve(config, criterion=criterion, gamma=gamma)
        # Exact average reward per slot of the policy from (0, E) (eq. 5, whatever criterion).
        gain = result.gain if criterion == "average" else result.policy_gain()
        extra = {"exact_gain": float(gain)}
        return result.policy, config, extra, []

    return run


# ---------------------------------------------------------------------- learners
@dataclass
class RunContext:
    """Where and how :func:`execute` trains: the folder of the models (one per run key, reused
    when a run is repeated) and whether training shows its progress bar."""

    models: Path | None = None
    progress: bool = False


@dataclass(frozen=True)
class Training:
    """One training through rl-zoo3 (:func:`sb3_d3ql.zoo.train.train_model`): the zoo entry of
    ``algo`` for :data:`ZOO_ENV_ID` with ``env_kwargs`` merged over the entry's, ``hyperparams``
    over the rest, a budget in slots (``max_slots``, entries with a slot budget) or model steps
    (``n_timesteps``), in ``folder`` (one folder per training key)."""

    algo: str
    seed: int
    folder: Path
    env_kwargs: dict[str, Any]
    hyperparams: dict[str, Any]
    max_slots: int | None = None
    n_timesteps: int | None = None
    save_replay_buffer: bool = False
    progress: bool = False

    @property
    def run_folder(self) -> Path:
        """The zoo's folder of this training (:func:`sb3_d3ql.zoo.run_folder`)."""
        return zoo.run_folder(self.folder, self.algo, ZOO_ENV_ID)

    @property
    def model_path(self) -> Path:
        return zoo.model_file(self.folder, self.algo, ZOO_ENV_ID)

    @property
    def replay_buffer_path(self) -> Path:
        return self.run_folder / "replay_buffer.pkl"


def _training(
    spec: RunSpec, algo: str, context: RunContext, allow_return: bool = True, **extra: Any
) -> Training:
    """The :class:`Training` of a learner spec: the zoo entry of ``algo`` on the spec's setting.

    ``extra`` are more zoo hyperparameters (e.g. a ``callback`` list).
    """
    entry = zoo.entry(algo, ZOO_ENV_ID)
    env_kwargs = spec.config_overrides()
    if not allow_return:
        env_kwargs["allow_return"] = False
    hyperparams: dict[str, Any] = dict(spec.hyperparameters)
    hyperparams.update(extra)
    # The entry's callbacks, then the caller's (a ``callback`` in ``extra`` replaces them).
    hyperparams.setdefault("callback", zoo.entry_callbacks(entry))
    budget = zoo.slot_budget(entry) is not None
    key = spec.train_key if allow_return else f"{spec.train_key}|nora"
    folder = _models_dir(context) / hashlib.sha1(key.encode()).hexdigest()[:16]
    return Training(
        algo,
        spec.seed,
        folder,
        env_kwargs=env_kwargs,
        hyperparams=hyperparams,
        max_slots=spec.budget if budget else None,
        n_timesteps=None if budget else spec.budget,
        save_replay_buffer=algo == "d3ql",
        progress=context.progress,
    )


def model_path(spec: RunSpec, context: RunContext) -> Path:
    """Where :func:`execute` keeps (or finds) the trained model of the learner ``spec``: the zoo
    run of its algorithm's entry in ``context.models``, ``<training digest>/<algo>/<env id>_1/``."""
    algorithm = get_algorithm(spec.algorithm)
    if algorithm.zoo_algo is None:
        raise ValueError(f"{spec.algorithm!r} is not a learner trained through a zoo entry")
    return _training(spec, algorithm.zoo_algo, context, algorithm.allow_return).model_path


def load_model(algo: str, path: Path) -> Any:
    """The saved model of a zoo training of ``algo`` (its class from rl-zoo3's ``ALGOS``)."""
    from rl_zoo3.utils import ALGOS

    zoo.register()
    return ALGOS[algo].load(path, device="cpu")


def train(training: Training) -> tuple[Path, float]:
    """Train ``training`` unless its model exists; return the model's path and the wall time
    (seconds) of the training that saved it (``nan`` if not recorded).

    A folder left by an interrupted training (no model, or no replay buffer where one is
    saved) is started afresh; a training whose ``n_timesteps`` ended before its slot budget, or
    that Ctrl-C stopped, leaves no model (the error is raised).
    """
    from sb3_d3ql.zoo.train import BudgetNotMetError, TrainingInterrupted, train_model

    seconds_path = training.run_folder / "train_seconds.txt"
    # rl-zoo3 saves the model, then the replay buffer: a crash between them leaves no buffer.
    missing_buffer = training.save_replay_buffer and not training.replay_buffer_path.is_file()
    if not training.model_path.is_file() or missing_buffer:
        if training.run_folder.exists():
            shutil.rmtree(training.run_folder)
        # A learning curve already here belongs to a training that never saved its model (a
        # complete one would have): it must not pass for the curve of the one starting now.
        for stale in Path(training.folder).glob(_CURVE_GLOB):
            stale.unlink()
        started = time.perf_counter()
        try:
            train_model(
                algo=training.algo,
                env_id=ZOO_ENV_ID,
                seed=training.seed,
                folder=training.folder,
                hyperparams=training.hyperparams,
                env_kwargs=training.env_kwargs,
                max_slots=training.max_slots,
                n_timesteps=training.n_timesteps,
                save_replay_buffer=training.save_replay_buffer,
                progress=training.progress,
            )
        except (BudgetNotMetError, TrainingInterrupted):
            shutil.rmtree(training.run_folder, ignore_errors=True)
            raise
        seconds = time.perf_counter() - started
        atomic_write_text(seconds_path, f"{seconds!r}\n")
    try:
        seconds = float(seconds_path.read_text())
    except (FileNotFoundError, ValueError):
        seconds = float("nan")
    return training.model_path, seconds


def _models_dir(context: RunContext) -> Path:
    if context.models is None:
        context.models = Path(tempfile.mkdtemp(prefix="sb3-d3ql-runs-"))
    return Path(context.models)


def _curve_callback(spec: RunSpec, config: UAVConfig, folder: Path) -> LearningCurveCallback:
    """``LearningCurveCallback`` with ``spec.curve_points`` evaluations, every
    ``budget / (curve_points - 1)`` training slots from slot 0, kept in a CSV in ``folder``."""
    every = max(1, spec.budget // max(1, spec.curve_points - 1))
    return LearningCurveCallback(
        config,
        eval_freq=every,
        n_slots=spec.curve_eval_slots,
        seed=spec.seed + EVAL_SEED_OFFSET,
        log_path=_curve_path(spec, folder),
        unit="slots",
    )


#: The file of a training folder where :class:`SlotCounter` writes the training slots.
SLOTS_FILE = "training_slots.txt"
#: The learning-curve files of a training folder (:func:`_curve_path`).
_CURVE_GLOB = "curve*x*.csv"


def _curve_path(spec: RunSpec, folder: Path) -> Path:
    return folder / f"curve{spec.curve_points}x{spec.curve_eval_slots}.csv"


def _read_curve(spec: RunSpec, folder: Path) -> list[list[float]]:
    """``[[training slots, average reward per slot], ...]`` of the spec's learning curve."""
    path = _curve_path(spec, folder)
    if not spec.curve_points or not path.is_file():
        return []
    with open(path, newline="") as f:
        return [[int(r["slots"]), float(r["average_reward"])] for r in csv.DictReader(f)]


def _read_slots(folder: Path) -> int:
    """The training slots a :class:`SlotCounter` wrote to ``folder/training_slots.txt``."""
    return int((folder / SLOTS_FILE).read_text())


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (two grid workers never train one run at once)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@dataclass(frozen=True)
class Trained:
    """A learner's trained model, its zoo run, its learning curve and the wall time (seconds)
    of the training that saved the model (``nan`` if unknown)."""

    model: Any
    run: Training
    curve: list[list[float]]
    seconds: float

    def record(self) -> dict[str, Any]:
        """Record fields: zoo algorithm, model steps, training slots, training seconds."""
        return {
            "zoo_algo": self.run.algo,
            "model_steps": int(self.model.num_timesteps),
            "training_slots": _read_slots(self.run.folder),
            "train_seconds": self.seconds,
        }


def _train(
    spec: RunSpec,
    algo: str,
    context: RunContext,
    allow_return: bool = True,
    callbacks: tuple[Any, ...] = (),
    overrides: dict[str, Any] | None = None,
) -> Trained:
    """Train the zoo run of ``spec`` (unless its model exists), with ``callbacks`` before the
    entry's and a learning curve after them; ``overrides`` are more zoo hyperparameters."""
    config = spec.config().replace(allow_return=allow_return)
    run = _training(spec, algo, context, allow_return, **(overrides or {}))
    chain = [
        *callbacks,
        *run.hyperparams["callback"],
        SlotCounter(run.folder / SLOTS_FILE),
    ]
    if spec.curve_points > 0:
        chain.append(_curve_callback(spec, config, run.folder))
    run = dataclasses.replace(run, hyperparams={**run.hyperparams, "callback": chain})
    with _locked(run.folder), contextlib.redirect_stdout(io.StringIO()):
        if spec.curve_points and not _curve_path(spec, run.folder).is_file():
            # Trained before without this curve: train again (the same model) to record it.
            run.model_path.unlink(missing_ok=True)
        path, seconds = train(run)
    return Trained(load_model(algo, path), run, _read_curve(spec, run.folder), seconds)


def _learner(
    algo: str, overrides: Callable[[RunSpec], dict[str, Any]] | None = None
) -> Callable[[RunSpec, RunContext], Result]:
    def run(spec: RunSpec, context: RunContext) -> Result:
        allow_return = get_algorithm(spec.algorithm).allow_return
        config = spec.config().replace(allow_return=allow_return)
        extra = overrides(spec) if overrides is not None else None
        trained = _train(spec, algo, context, allow_return, overrides=extra)
        return trained.model, config, trained.record(), trained.curve

    return run


# ---------------------------------------------------------------------- ablations of D3QL
def _plain_q_network(spec: RunSpec) -> dict[str, Any]:
    """SB3's DQN policy (one Q-network head, no dueling streams) with the entry's layers."""
    kwargs = zoo.policy_kwargs(zoo.entry("d3ql", ZOO_ENV_ID).get("policy_kwargs"))
    kwargs.pop("dueling_aggregation", None)
    return {"policy": "stable_baselines3.dqn.policies.DQNPolicy", "policy_kwargs": kwargs}


#: Callbacks of the entry that the paper's settings do not have: the reward rate, the gradient
#: steps per slot (the paper takes one gradient step per slot, the rewards as they are) and the
#: choice among snapshots (the paper's model is the last one).
_NOT_THE_PAPERS = ("GreedyRewardRate", "GradientStepsPerSlot", "GreedyEvaluationSnapshot")


def _paper_settings(spec: RunSpec) -> dict[str, Any]:
    """The paper's own D3QL settings on the entry's network and exploration: per-slot steps
    (no decision wrapper), the rewards as they are (no reward rate), one gradient step per
    slot, gamma 0.9, learning rate 1e-4, target update every 1e4 steps, uniform replay, no
    exploring starts, ``spec.budget`` steps."""
    entry = zoo.entry("d3ql", ZOO_ENV_ID)
    wrappers = zoo.per_slot_hyperparams(entry).get("env_wrapper", [])
    callbacks = [
        c for c in zoo.entry_callbacks(entry) if zoo.callback_name(c) not in _NOT_THE_PAPERS
    ]
    return {
        "env_wrapper": wrappers,
        "callback": callbacks,
        "semi_mdp": False,
        "reward_centering": False,
        "gradient_steps": 1,
        "gamma": PAPER_GAMMA,
        "learning_rate": 1e-4,
        "target_update_interval": 10_000,
        "prioritized_replay": False,
        "env_kwargs": {"random_start": False},
        "n_timesteps": spec.budget,
    }


#: Ablations of the D3QL entry on ``M_S`` under its conditions (decision wrapper, reward
#: offset, replay, exploring starts, budget), one change each: name -> (label, overrides).
ABLATIONS: dict[str, tuple[str, Callable[[RunSpec], dict[str, Any]]]] = {
    "dqn_equal": (
        "DQN (no dueling, max target)",
        lambda s: {**_plain_q_network(s), "double_q": False},
    ),
    "double_q_only": ("double-Q only (no dueling)", _plain_q_network),
    "dueling_only": ("dueling only (max target)", lambda s: {"double_q": False}),
    "d3ql_uniform": ("D3QL, uniform replay", lambda s: {"prioritized_replay": False}),
    "d3ql_no_starts": (
        "D3QL, no exploring starts",
        lambda s: {"env_kwargs": {"random_start": False}},
    ),
    "d3ql_from_start": ("D3QL, learning from the first step", lambda s: dict(TL_OVERRIDES)),
    "d3ql_paper": ("D3QL, the paper's settings", _paper_settings),
}


def tl_source(spec: RunSpec) -> RunSpec:
    """The D3QL run whose experiences D3QL-TL ``spec`` transfers: same setting and seed."""
    budget = spec.source_budget or spec.budget
    return dataclasses.replace(spec, algorithm="d3ql", budget=budget, source_budget=0)


def _d3ql_tl(spec: RunSpec, context: RunContext) -> Result:
    """D3QL-TL as in the paper's Section V-A: experience transfer of the experiences that D3QL
    gathered within :data:`TL_RADIUS` metres of the station while learning the same setting
    (the D3QL run of :func:`tl_source`, trained first if it has no model yet) into a new D3QL
    of the same seed (:data:`TL_OVERRIDES`), which then learns for ``budget`` slots; the
    budget and the curve are the new learner's."""
    return _transfer_run(spec, context, tl_source(spec), "experience")


def transfer_source(spec: RunSpec) -> RunSpec:
    """The source of a ``tl_*`` spec (Fig. 11): the D3QL run on ``M_S`` of the same seed for
    ``source_budget`` slots (the model of Fig. 6a's D3QL run of that seed, if it exists)."""
    return RunSpec(
        "convergence",
        "d3ql",
        spec.seed,
        budget=spec.source_budget or spec.budget,
        hyperparameters=spec.hyperparameters,
    )


def _scheme(mode: str) -> Callable[[RunSpec, RunContext], Result]:
    def run(spec: RunSpec, context: RunContext) -> Result:
        return _transfer_run(spec, context, transfer_source(spec), mode)

    return run


def keep_transferred_rate(callbacks: list[Any]) -> list[Any]:
    """Zoo ``callback`` items with each ``GreedyRewardRate`` starting from the model's own rate
    (``initial: None``: the source's, which a policy or hybrid transfer gives the target),
    weighted as ``horizon`` slots of decisions (``prior_slots``), so that the transferred
    Q-values, relative to that rate, are not shifted by the noise of the first decisions."""
    out = []
    for item in callbacks:
        if isinstance(item, dict) and zoo.callback_name(item) == "GreedyRewardRate":
            ((name, kwargs),) = item.items()
            kwargs = dict(kwargs or {})
            # A cumulative rate (horizon None) keeps the prior for the default horizon.
            prior = kwargs.get("horizon", DEFAULT_HORIZON) or DEFAULT_HORIZON
            item = {name: {**kwargs, "initial": None, "prior_slots": prior}}
        out.append(item)
    return out


def _transfer_run(spec: RunSpec, context: RunContext, source_spec: RunSpec, mode: str) -> Result:
    """Train ``source_spec`` (unless done), then a new D3QL on ``spec``'s setting that starts
    with a transfer of ``mode`` from it (experiences within :data:`TL_RADIUS` m of the
    station, ``spec.n_experiences`` of them if set, else all). The new D3QL has the seed of
    D3QL from scratch (the same initial network and packet arrivals): only the transfer
    differs."""
    source = _train(source_spec, "d3ql", context).run
    kwargs: dict[str, Any] = {"mode": mode, "seed": spec.seed}
    if mode != "experience":
        kwargs["source"] = str(source.model_path)
    if mode != "policy":
        kwargs["experiences"] = str(source.replay_buffer_path)
        kwargs["n_experiences"] = spec.n_experiences or None
        kwargs["selector"] = NearStationSelector.from_config(source_spec.config(), TL_RADIUS)
    overrides = dict(TL_OVERRIDES)
    if mode != "experience":
        overrides["callback"] = keep_transferred_rate(
            zoo.entry_callbacks(zoo.entry("d3ql", ZOO_ENV_ID))
        )
    trained = _train(spec, "d3ql", context, True, (TransferCallback(**kwargs),), overrides)
    extra = {"source_key": source_spec.key, **trained.record()}
    return trained.model, spec.config(), extra, trained.curve


#: The algorithm table (CSV ``algorithm`` names). Add an entry to plug in a new algorithm.
ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        Algorithm("lowest", "lowest speed", _fixed("lowest")),
        Algorithm("middle", "middle speed", _fixed("middle")),
        Algorithm("highest", "highest speed", _fixed("highest")),
        Algorithm("optimum", "exact optimum (average reward)", _optimum("average")),
        Algorithm(
            "optimum_nora",
            "exact optimum without return (NoRA)",
            _optimum("average", allow_return=False),
        ),
        Algorithm(
            "optimum_discounted", "exact optimum (discounted, gamma)", _optimum("discounted")
        ),
        Algorithm("q_learning", "Q-learning", _learner("qlearning"), True, "qlearning"),
        Algorithm("dqn", "DQN (SB3)", _learner("dqn"), True, "dqn"),
        Algorithm("d3ql", "D3QL", _learner("d3ql"), True, "d3ql"),
        Algorithm("d3ql_nora", "D3QL-NoRA", _learner("d3ql"), True, "d3ql", allow_return=False),
        Algorithm("d3ql_tl", "D3QL-TL", _d3ql_tl, True, "d3ql"),
        Algorithm("tl_experience", "ET", _scheme("experience"), True, "d3ql"),
        Algorithm("tl_policy", "PT", _scheme("policy"), True, "d3ql"),
        Algorithm("tl_hybrid", "hybrid", _scheme("hybrid"), True, "d3ql"),
        *(
            Algorithm(name, label, _learner("d3ql", overrides=overrides), True, "d3ql", overrides)
            for name, (label, overrides) in ABLATIONS.items()
        ),
    )
}
FIXED_SPEEDS = ("lowest", "middle", "highest")
LEARNERS = ("q_learning", "dqn", "d3ql", "d3ql_nora", "d3ql_tl")


def zoo_learners() -> dict[str, Algorithm]:
    """A learner for every zoo algorithm with an entry for :data:`ZOO_ENV_ID` in this project's
    configs that the table does not name (its zoo name, its shipped entry): a new algorithm
    with a ``zoo_configs/<name>.yml`` runs in every grid with no line here."""
    from rl_zoo3.utils import ALGOS

    zoo.register()
    known = {a.zoo_algo for a in ALGORITHMS.values()} | set(ALGORITHMS)
    learners = {}
    for path in sorted(zoo.config_dir().glob("*.yml")):
        name = path.stem
        if name in known or name not in ALGOS or zoo.default_config(name, ZOO_ENV_ID) is None:
            continue
        learners[name] = Algorithm(name, name, _learner(name), True, name)
    return learners


def algorithm_names() -> list[str]:
    """Every name :func:`get_algorithm` accepts, sorted."""
    return sorted({*ALGORITHMS, *zoo_learners()})


def get_algorithm(name: str) -> Algorithm:
    """The table entry ``name`` (or a zoo learner, :func:`zoo_learners`); ``ValueError``
    naming the accepted ones otherwise."""
    if name in ALGORITHMS:
        return ALGORITHMS[name]
    learners = zoo_learners()
    if name in learners:
        return learners[name]
    raise ValueError(f"unknown algorithm {name!r}; accepted: {algorithm_names()}")


# ---------------------------------------------------------------------- one run
def policy_trace(policy: Any, config: UAVConfig, n_slots: int, seed: int) -> list[dict[str, Any]]:
    """The first ``n_slots`` slots of ``policy`` from ``s = 0, e = E`` (Fig. 6b).

    One dict per slot: ``slot``, ``position`` (m), ``zone`` (0-based, -1 while away),
    ``energy`` (units at the start of the slot, -1 while away), ``action``, ``speed`` (m/slot,
    0 for a return or idle slot), ``reward``, ``voluntary_return``, ``forced_return``.
    """
    env = UAVDataCollectionEnv(config)
    obs, _ = env.reset(seed=seed)
    first_speed = int(config.allow_return)
    rows = []
    # SB3's recurrent-policy protocol, as envs.evaluate: a model trained on decisions replays
    # them through its state.
    state, episode_start = None, np.ones(1, dtype=bool)
    for slot in range(n_slots):
        s, e, slots_left = env.state
        action_array, state = policy.predict(
            obs[None], state=state, episode_start=episode_start, deterministic=True
        )
        episode_start = np.zeros(1, dtype=bool)
        action = int(np.asarray(action_array).reshape(-1)[0])
        obs, reward, _, _, info = env.step(action)
        away = slots_left > 0
        flying = not away and e > 0 and action >= first_speed
        rows.append(
            {
                "slot": slot,
                "position": int(s),
                "zone": -1 if away else int(config.model.zone[s]),
                "energy": -1 if away else int(e),
                "action": action,
                "speed": int(config.speeds[action - first_speed]) if flying else 0,
                "reward": float(reward),
                "voluntary_return": bool(info["voluntary_return"]),
                "forced_return": bool(info["forced_return"]),
            }
        )
    return rows


def execute(spec: RunSpec, context: RunContext | None = None) -> dict[str, Any]:
    """Run ``spec``: train (learners), evaluate with ``envs.evaluate``, return the record.

    A learner trains through its zoo entry (:class:`Training`, :func:`train`) in
    ``context.models`` (default: a new temporary folder); a model already there is reused.

    The record holds the spec's fields, ``setting``, ``key``, the metrics of
    :meth:`envs.EvaluationResult.as_dict` (plus algorithm extras such as ``exact_gain``),
    ``wall_time_s``, ``curve`` (``[[step, average_reward], ...]``) and ``trace``.
    """
    algorithm = get_algorithm(spec.algorithm)
    start = time.perf_counter()
    policy, config, extra, curve = algorithm.run(spec, context or RunContext())
    result = evaluate(policy, config, n_slots=spec.eval_slots, seed=spec.seed + EVAL_SEED_OFFSET)
    trace = policy_trace(policy, config, spec.trace_slots, spec.seed) if spec.trace_slots else []
    metrics = {k: v for k, v in result.as_dict().items() if k not in ("n_envs", "seed", "n_slots")}
    metrics.update(extra)
    return {
        "key": spec.key,
        "experiment": spec.experiment,
        "setting": spec.setting,
        "scenario": spec.scenario,
        "sweep": spec.sweep,
        "value": spec.value,
        "algorithm": spec.algorithm,
        "n_experiences": spec.n_experiences,
        "seed": spec.seed,
        "budget": spec.budget,
        "eval_slots": spec.eval_slots,
        **{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()},
        "wall_time_s": time.perf_counter() - start,
        "curve": curve,
        "trace": trace,
    }


def _execute_in_child(spec: RunSpec, context: RunContext) -> dict[str, Any]:
    import contextlib as _contextlib
    import os
    import resource

    import torch

    torch.set_num_threads(1)
    with open(os.devnull, "w") as quiet, _contextlib.redirect_stdout(quiet):
        record = execute(spec, context)
    record["peak_memory_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return record


def execute_many(
    specs: list[RunSpec], context: RunContext, n_jobs: int = 1
) -> list[dict[str, Any]]:
    """:func:`execute` each spec in a fresh child process (one torch thread), ``n_jobs`` at a
    time, and return the records in order; each record also holds ``peak_memory_mib``, the
    peak resident memory (MiB) of its own process. Runs whose models are in
    ``context.models`` are not trained again."""
    import concurrent.futures
    import multiprocessing

    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValueError(f"n_jobs must be an integer >= 1, got {n_jobs!r}")
    _models_dir(context)
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=n_jobs, mp_context=multiprocessing.get_context("spawn"), max_tasks_per_child=1
    )
    with pool:
        return list(pool.map(_execute_in_child, specs, [context] * len(specs)))

"""An Optuna study of the D3QL UAV entry: the ratio to the exact optimum at a slot budget.

Each trial samples D3QL's settings around the shipped entry (:func:`sample`, :data:`SPACE`;
trial 0 is the entry itself, :func:`entry_setting`), trains them with the one runner
(:func:`sb3_d3ql.experiments.runners.execute` in a child process, one torch thread) at each
``--settings`` setting (default ``M_S``; ``M_S``, ``M_T1``, ``M_T2`` or ``SWEEP=VALUE``, as
:func:`sb3_d3ql.experiments.presets.setting_config` reads them) on each ``--seeds`` seed for
``--max-slots`` training slots, scores each final model per slot over ``--eval-slots`` slots
from ``s = 0, e = E`` and divides by its setting's exact optimum (``envs.solve``'s gain). The
trial's value (:func:`objective_value`) is the mean over the seeds of each setting's ratio, then
the mean or the worst over the settings (``--objective``; default the worst when there are
several settings). The runs go seed by seed, each seed over every setting (:func:`run_order`);
after each run the objective of the runs done so far is reported to the pruner (Optuna's
``PercentilePruner``: a trial whose report after a run is not in the top ``--prune-percentile``
percent of the complete trials' reports after the same run stops there; 50 is the median
pruner). Every trial of a study makes the same runs in the same order, so a report is only
compared with reports of the same runs: a study keeps its settings, seeds, objective, budgets
and parameter names (:func:`protocol`) and refuses to go on with others. TPE sampler; the study
lives in an Optuna storage (default: SQLite in ``--out``), so it resumes, and ``--n-jobs``
processes (and other tune.py processes, on other machines with a shared ``--storage``) share it.
The storage has Optuna's heartbeat (:func:`open_storage`): a trial whose process died (no
heartbeat for ``2 * HEARTBEAT_INTERVAL`` seconds) is failed and re-run with its parameters by the
next trial to start; the live trials of other processes are left alone. A study runs until it
has ``--trials`` complete trials or this process ran ``--max-trials`` trials (pruned and failed
too; default ``4 * --trials``). A trial costs no more than the shipped entry: its gradient
samples per training slot (:func:`gradient_samples_per_slot`, ``gradient_steps_per_slot *
batch_size``, most of a run's time) are at most ``--max-gradient-samples-per-slot`` (default
the entry's), Optuna's constraint ``COST_CONSTRAINT`` of the trial; a trial above it is pruned
before any run, and TPE samples away from it. The best trial's overrides are printed in the
zoo's terms (``-params`` items of ``sb3-d3ql train``).

Run: ``python benchmarks/tune.py --trials 50 --n-jobs 2 --seeds 0 1 --max-slots 150000
--out runs/tune``; over settings, the worst of them: add ``--settings M_S M_T2 t_b=40 p3=0.1
v_r=4 E=800``. ``OUT/trials.csv`` (one row per trial: state, value, parameters, per-run ratios
and training seconds) is rewritten after every trial; ``--import-csv FILE`` starts an empty
study from such a file (its finished trials, with their per-run reports; the same settings,
seeds and objective), so a study continues from its committed CSV on another machine.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import multiprocessing
import statistics
from collections import Counter
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import (
    BaseDistribution,
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
)

import envs
from sb3_d3ql import zoo
from sb3_d3ql.common.files import atomic_write_bytes
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.presets import PAPER_BUDGET, setting_config
from sb3_d3ql.experiments.runners import RunContext, RunSpec
from sb3_d3ql.zoo import tuning

ENV_ID = envs.SOURCE_ENV_ID
#: The search space of :func:`sample`, around the shipped entry (each range holds its value), in
#: the zoo's terms: ``gradient_steps_per_slot`` (gradient steps per training slot, the
#: ``per_slot`` of its ``GradientStepsPerSlot``) and ``reward_rate_horizon`` (slots, the
#: ``horizon`` of its ``GreedyRewardRate``) are :data:`sb3_d3ql.zoo.tuning.CALLBACK_PARAMS`;
#: ``gamma`` is per slot, ``target_update_interval`` in model steps (decisions),
#: ``exploration_fraction`` a fraction of the training.
# Narrower on purpose than sb3_d3ql/zoo/tuning.py's GRADIENT_STEPS_PER_SLOT (0.05, 2.0) and
# REWARD_RATE_HORIZON (2_000, 100_000), the zoo's -optimize space: not a stale copy of them.
SPACE: dict[str, BaseDistribution] = {
    "gradient_steps_per_slot": FloatDistribution(0.1, 0.8, log=True),
    "reward_rate_horizon": IntDistribution(5_000, 80_000, log=True),
    "gamma": CategoricalDistribution((0.99, 0.995, 0.998, 0.999)),
    "learning_rate": FloatDistribution(1e-4, 1e-3, log=True),
    "batch_size": CategoricalDistribution((64, 128, 256)),
    "target_update_interval": CategoricalDistribution((50, 100, 250)),
    "exploration_fraction": FloatDistribution(0.05, 0.3),
    "exploration_final_eps": FloatDistribution(0.01, 0.1, log=True),
    "prioritized_replay": CategoricalDistribution((False, True)),
    "learning_starts": CategoricalDistribution((0, 250, 1000)),
}
#: The name of a trial's cost constraint (``Trial.set_constraint``): its
#: :func:`gradient_samples_per_slot` over ``--max-gradient-samples-per-slot``, less 1 (a trial is
#: feasible at <= 0).
COST_CONSTRAINT = "gradient_samples_per_slot"
#: ``--objective``: how a trial's value combines the settings' mean ratios.
OBJECTIVES = ("mean", "worst")
#: Seconds between two heartbeats of a running trial (:func:`open_storage`); a trial without
#: one for twice as long is stale: failed, and re-run up to ``tuning.DEFAULT_MAX_RETRY`` times.
HEARTBEAT_INTERVAL = tuning.DEFAULT_HEARTBEAT_INTERVAL
#: ``--max-trials`` when absent: this many times ``--trials``.
MAX_TRIALS_PER_TRIAL = 4


def suggest(trial: optuna.Trial, name: str, distribution: BaseDistribution) -> Any:
    """``trial``'s value of parameter ``name`` drawn from ``distribution`` (of :data:`SPACE`)."""
    if isinstance(distribution, CategoricalDistribution):
        return trial.suggest_categorical(name, list(distribution.choices))
    if isinstance(distribution, IntDistribution):
        return trial.suggest_int(name, distribution.low, distribution.high, log=distribution.log)
    if isinstance(distribution, FloatDistribution):
        return trial.suggest_float(name, distribution.low, distribution.high, log=distribution.log)
    raise TypeError(f"distribution of {name} must be categorical, int or float, got {distribution}")


def sample(trial: optuna.Trial) -> dict[str, Any]:
    """Overrides of the D3QL UAV entry: one value of each parameter of :data:`SPACE`, by name
    (each a ``-params`` item of ``sb3-d3ql train``; the runner passes them to the zoo)."""
    return {name: suggest(trial, name, distribution) for name, distribution in SPACE.items()}


def inside(distribution: BaseDistribution, value: Any) -> bool:
    """Whether ``value`` is a point of ``distribution`` (a choice, or within the range)."""
    if isinstance(distribution, CategoricalDistribution):
        return value in distribution.choices
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return distribution.low <= value <= distribution.high  # type: ignore[attr-defined]


def gradient_samples_per_slot(params: dict[str, Any]) -> float:
    """The replay samples that D3QL's gradient steps draw per training slot with ``params``
    (:func:`sample`'s terms): ``gradient_steps_per_slot * batch_size``."""
    return float(params["gradient_steps_per_slot"]) * int(params["batch_size"])


def cost_excess(params: dict[str, Any], limit: float) -> float:
    """The cost constraint of ``params`` (:data:`COST_CONSTRAINT`): their
    :func:`gradient_samples_per_slot` over ``limit``, less 1; <= 0 is within the limit."""
    return gradient_samples_per_slot(params) / limit - 1.0


def entry_setting() -> dict[str, Any]:
    """The shipped entry (``zoo_configs/d3ql.yml``) in :func:`sample`'s terms, the study's first
    trial: its hyperparameters, and the arguments of its ``GradientStepsPerSlot`` and
    ``GreedyRewardRate`` callbacks (:func:`sb3_d3ql.zoo.tuning.callback_params`).

    :raises ValueError: a parameter of :data:`SPACE` the entry does not set, or one whose value
        is outside its range (naming the parameter and the range).
    """
    entry = zoo.entry("d3ql", ENV_ID)
    values = {**entry, **tuning.callback_params(zoo.entry_callbacks(entry))}
    setting = {}
    for name, distribution in SPACE.items():
        if name not in values:
            raise ValueError(f"the d3ql entry of {ENV_ID} sets no {name}")
        if not inside(distribution, values[name]):
            raise ValueError(
                f"the d3ql entry's {name} {values[name]!r} is outside the search space: "
                f"{distribution}"
            )
        setting[name] = values[name]
    return setting


def setting_spec(name: str) -> dict[str, Any]:
    """The :class:`~sb3_d3ql.experiments.runners.RunSpec` fields of a setting name:
    ``{"scenario": ...}`` for ``M_S``, ``M_T1``, ``M_T2``; ``{"sweep": ..., "value": ...}`` for
    ``SWEEP=VALUE`` (on ``M_S``). ``ValueError`` naming the accepted names otherwise (from
    :func:`sb3_d3ql.experiments.presets.setting_config`)."""
    setting_config(name)
    sweep, sep, value = name.partition("=")
    return {"sweep": sweep, "value": float(value)} if sep else {"scenario": name.upper()}


def setting_label(name: str) -> str:
    """The runner's name of a setting (``RunSpec.setting``: ``"m_t2"`` -> ``"M_T2"``,
    ``"p3=0.10"`` -> ``"p3=0.1"``), used in the runs' user attributes and CSV columns."""
    return RunSpec("tune", "d3ql", **setting_spec(name)).setting


def run_spec(args: argparse.Namespace, name: str, seed: int, overrides: dict[str, Any]) -> RunSpec:
    """The runner's spec of one run of a trial: setting ``name``, ``seed``, ``overrides``."""
    return RunSpec("tune", "d3ql", seed, budget=args.max_slots, eval_slots=args.eval_slots,
                   hyperparameters=tuple(sorted(overrides.items())),
                   **setting_spec(name))  # fmt: skip


def run_order(settings: list[str], seeds: list[int]) -> list[tuple[str, int]]:
    """The ``(setting, seed)`` runs of every trial, in order: seed by seed, each over every
    setting (so the worst setting shows from the first seed on)."""
    return [(name, seed) for seed in seeds for name in settings]


def attr(kind: str, setting: str, seed: int) -> str:
    """A trial's user attribute (and CSV column) of one run: ``<kind>_<setting>_seed<seed>``,
    ``kind`` ``"ratio"`` or ``"train_seconds"``."""
    return f"{kind}_{setting}_seed{seed}"


def objective_value(ratios: dict[str, list[float]], objective: str) -> float:
    """A trial's value from its ratios (setting -> the ratios of its seeds run so far): the mean
    over the seeds of each setting, then the mean (``"mean"``) or the minimum (``"worst"``)
    over the settings that have one."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    means = [statistics.fmean(values) for values in ratios.values() if values]
    if not means:
        raise ValueError("objective_value needs at least one ratio")
    return min(means) if objective == "worst" else statistics.fmean(means)


def reports(runs: list[tuple[str, float]], objective: str) -> list[float]:
    """What a trial reports to the pruner: after each ``(setting, ratio)`` run, in
    :func:`run_order`, the :func:`objective_value` of the runs up to it (the last one is the
    trial's value)."""
    done: dict[str, list[float]] = {}
    values = []
    for name, ratio in runs:
        done.setdefault(name, []).append(ratio)
        values.append(objective_value(done, objective))
    return values


def protocol(args: argparse.Namespace) -> dict[str, Any]:
    """What a study's reports and values mean besides the sampled parameters: the runs in
    order, the objective, the budgets (slots), the parameter names and the entry the parameters
    override (``zoo.entry_digest`` of the d3ql entry); stored with the study (its user attribute
    ``protocol``)."""
    return {
        "entry": zoo.entry_digest("d3ql", ENV_ID),
        "runs": [f"{name}/seed{seed}" for name, seed in run_order(args.settings, args.seeds)],
        "objective": args.objective,
        "max_slots": args.max_slots,
        "eval_slots": args.eval_slots,
        "parameters": sorted(SPACE),
        "max_gradient_samples_per_slot": args.max_gradient_samples_per_slot,
    }


def export_csv(study: optuna.Study, path: Path) -> None:
    """Write one row per trial (number, state, value, parameters, user attributes) to ``path``."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(["trial", "state", "value", *params, *attrs])
    for t in trials:
        row = [t.number, t.state.name, "" if t.value is None else t.value]
        row += [t.params.get(k, "") for k in params]
        row += [t.user_attrs.get(k, "") for k in attrs]
        writer.writerow(row)
    # A temporary file of its own per call: workers of one study export at the same time.
    atomic_write_bytes(path, text.getvalue().encode())


def read_param(name: str, distribution: BaseDistribution, text: str) -> Any:
    """Parameter ``name``'s value from its :func:`export_csv` cell ``text``.

    :raises ValueError: ``text`` is not one of the choices of a categorical ``distribution``,
        or not a number, or outside the range (naming the column, the value and what it
        accepts).
    """
    if isinstance(distribution, CategoricalDistribution):
        for choice in distribution.choices:
            if str(choice) == text:
                return choice
        accepted = [str(choice) for choice in distribution.choices]
        raise ValueError(f"column {name}: {text!r} is not one of its choices {accepted}")
    try:
        value = int(text) if isinstance(distribution, IntDistribution) else float(text)
    except ValueError:
        raise ValueError(f"column {name}: {text!r} is not a number of {distribution}") from None
    if not inside(distribution, value):
        raise ValueError(f"column {name}: {text!r} is outside {distribution}")
    return value


def import_csv(
    study: optuna.Study,
    path: Path,
    runs: list[tuple[str, int]],
    objective: str,
    cost_limit: float,
) -> int:
    """Add the COMPLETE and PRUNED trials of an :func:`export_csv` file to ``study``.

    Each keeps its parameters, value and per-run user attributes; its reports to the pruner are
    those of its ratios in ``runs`` order (:func:`reports` with ``objective``), as this study's
    trials report, and its cost constraint is that of its parameters under ``cost_limit``
    (:func:`cost_excess`). Returns the number of trials added. Every row is read before any trial is
    added, so a refused file adds none.

    :raises ValueError: the file has no column for a parameter of :data:`SPACE` (a study of
        another search space), a parameter's cell that is not one of its values
        (:func:`read_param`), or a complete trial lacks the ratio of one of ``runs`` or has a
        value that is not ``objective`` of its ratios (a study of other ``--settings``,
        ``--seeds`` or ``--objective``).
    """
    states = {
        "COMPLETE": optuna.trial.TrialState.COMPLETE,
        "PRUNED": optuna.trial.TrialState.PRUNED,
    }
    trials = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = sorted(set(SPACE) - set(reader.fieldnames or ()))
        if missing:
            raise ValueError(
                f"--import-csv {path} has no column for {missing}: a study of another space"
            )
        for row in reader:
            if row["state"] not in states:
                continue
            try:
                params = {name: read_param(name, d, row[name]) for name, d in SPACE.items()}
            except ValueError as error:
                raise ValueError(f"--import-csv {path}: trial {row['trial']}: {error}") from None
            ratios = []
            for name, seed in runs:
                if not row.get(attr("ratio", name, seed)):
                    break
                ratios.append((name, float(row[attr("ratio", name, seed)])))
            values = reports(ratios, objective)
            complete = row["state"] == "COMPLETE"
            if complete and len(ratios) < len(runs):
                name, seed = runs[len(ratios)]
                raise ValueError(
                    f"--import-csv {path}: complete trial {row['trial']} has no "
                    f"{attr('ratio', name, seed)}: a study of other --settings or --seeds"
                )
            if complete and not math.isclose(values[-1], float(row["value"]), rel_tol=1e-9):
                raise ValueError(
                    f"--import-csv {path}: trial {row['trial']}'s value {row['value']} is not "
                    f"the {objective} of its ratios ({values[-1]}): a study of other "
                    "--settings, --seeds or --objective"
                )
            attrs = {
                k: float(v) for k, v in row.items() if k.startswith(("ratio_", "train_")) and v
            }
            trials.append(
                optuna.trial.create_trial(
                    state=states[row["state"]],
                    value=float(row["value"]) if complete else None,
                    params=params,
                    distributions=SPACE,
                    user_attrs=attrs | {"imported_trial": int(row["trial"])},
                    intermediate_values=dict(enumerate(values)),
                    constraints={COST_CONSTRAINT: cost_excess(params, cost_limit)},
                )
            )
    study.add_trials(trials)
    return len(trials)


class Objective:
    """A trial: :func:`sample` and its cost constraint (:func:`cost_excess` under
    ``args.max_gradient_samples_per_slot``; above the limit the trial is pruned with no run),
    then the runs of :func:`run_order`, each one's ratio stored as a user attribute and the
    objective so far reported to the pruner (:func:`reports`).

    :param optima: each setting's exact optimum, reward per slot.
    """

    def __init__(self, args: argparse.Namespace, optima: dict[str, float]) -> None:
        self.args, self.optima = args, optima

    def __call__(self, trial: optuna.Trial) -> float:
        overrides = sample(trial)
        excess = cost_excess(overrides, self.args.max_gradient_samples_per_slot)
        trial.set_constraint(COST_CONSTRAINT, excess)
        trial.set_user_attr(COST_CONSTRAINT, gradient_samples_per_slot(overrides))
        if excess > 0:
            raise optuna.TrialPruned()
        context = RunContext(self.args.out / f"trial{trial.number}")
        runs = run_order(self.args.settings, self.args.seeds)
        done: list[tuple[str, float]] = []
        for step, (name, seed) in enumerate(runs):
            (record,) = runners.execute_many([run_spec(self.args, name, seed, overrides)], context)
            done.append((name, record["average_reward"] / self.optima[name]))
            trial.set_user_attr(attr("ratio", name, seed), done[-1][1])
            trial.set_user_attr(attr("train_seconds", name, seed), record["train_seconds"])
            trial.report(reports(done, self.args.objective)[-1], step)
            if step < len(runs) - 1 and trial.should_prune():
                raise optuna.TrialPruned()
        return reports(done, self.args.objective)[-1]


def open_storage(url: str) -> optuna.storages.RDBStorage:
    """The study's storage at ``url``, with Optuna's heartbeat every :data:`HEARTBEAT_INTERVAL`
    seconds and a retry of stale trials (:func:`sb3_d3ql.zoo.tuning.make_storage`)."""
    return tuning.make_storage(url, heartbeat_interval=HEARTBEAT_INTERVAL)


def work(args: argparse.Namespace, n_trials: int, optima: dict[str, float]) -> None:
    """A worker: at most ``n_trials`` trials, until the study has ``args.trials`` complete ones.
    Before each trial, Optuna fails the stale trials (:func:`open_storage`) and the trial re-runs
    the parameters of such a failed one first."""
    study = optuna.load_study(
        study_name=args.study_name,
        storage=open_storage(args.storage),
        sampler=optuna.samplers.TPESampler(n_startup_trials=10, multivariate=True),
        pruner=optuna.pruners.PercentilePruner(
            args.prune_percentile, n_startup_trials=10, n_warmup_steps=0
        ),
    )

    def complete_enough(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        export_csv(study, args.out / "trials.csv")
        if len(done) >= args.trials:
            study.stop()

    study.optimize(Objective(args, optima), n_trials=n_trials, callbacks=[complete_enough])


def check_protocol(study: optuna.Study, args: argparse.Namespace) -> str | None:
    """Why ``study`` cannot go on with ``args`` (its trials made other runs, see
    :func:`protocol`), or ``None`` (then the study keeps ``args``' protocol)."""
    stored, wanted = study.user_attrs.get("protocol"), protocol(args)
    if stored is None and study.trials:
        return (
            f"study {args.study_name} has trials of an earlier tune.py (another search space); "
            "pass a new --study-name"
        )
    if stored is not None and "entry" not in stored and study.trials:
        return (
            f"study {args.study_name} has trials of a tune.py that did not record the entry they "
            "override (their entry may not be zoo_configs/d3ql.yml's): pass a new --study-name"
        )
    if stored is not None and stored != wanted:
        other = {key: stored.get(key) for key in wanted if stored.get(key) != wanted[key]}
        return (
            f"study {args.study_name} was run with other {', '.join(other)} ({other}); its "
            "reports would not compare with these runs: pass the same flags or a new --study-name"
        )
    study.set_user_attr("protocol", wanted)
    return None


def main(argv: list[str] | None = None) -> None:
    """The command line (``argv``, default ``sys.argv[1:]``); a bad flag or value exits with
    code 2 and one line naming it, before anything is written."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50, help="complete trials to reach (>= 1)")
    parser.add_argument(
        "--max-trials",
        type=int,
        default=None,
        help="trials this process runs at most, pruned and failed too (>= --trials; default "
        f"{MAX_TRIALS_PER_TRIAL} * --trials)",
    )
    add_n_jobs(parser, default=2, help="worker processes")
    parser.add_argument(
        "--settings",
        nargs="+",
        default=["M_S"],
        help="settings of every trial: M_S, M_T1, M_T2 or SWEEP=VALUE (M_S with t_b, v_r, p3 "
        "or E changed), e.g. M_S M_T2 t_b=40 p3=0.1 v_r=4 E=800",
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=[0, 1], help="training seeds (distinct, >= 0)"
    )
    parser.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=None,
        help="a trial's value: the mean or the worst over the settings of each setting's mean "
        "ratio over the seeds (default: worst with several settings)",
    )
    parser.add_argument(
        "--max-slots", type=int, default=PAPER_BUDGET, help="training slots of a run (>= 1)"
    )
    parser.add_argument("--eval-slots", type=int, default=20_000, help="slots of each score (>= 1)")
    parser.add_argument(
        "--max-gradient-samples-per-slot",
        type=float,
        default=None,
        help="a trial's most gradient_steps_per_slot * batch_size (> 0; default the shipped "
        "entry's): one above it is pruned before any run",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/tune"))
    parser.add_argument("--storage", default=None, help="default: sqlite:///<out>/study.db")
    parser.add_argument("--study-name", default="d3ql_uav_ratio")
    parser.add_argument("--import-csv", type=Path, default=None, help="start from a trials.csv")
    parser.add_argument(
        "--prune-percentile",
        type=float,
        default=75.0,
        help="keep a trial whose objective after each run is in this top percentage of the "
        "complete trials' after the same run (0-100; 50: the median pruner)",
    )
    args = parser.parse_args(argv)
    for flag, value in (
        ("--trials", args.trials),
        ("--max-slots", args.max_slots),
        ("--eval-slots", args.eval_slots),
    ):
        if value < 1:
            parser.error(f"{flag} must be an integer >= 1, got {value}")
    if args.max_trials is None:
        args.max_trials = MAX_TRIALS_PER_TRIAL * args.trials
    if args.max_trials < args.trials:
        parser.error(
            f"--max-trials must be an integer >= --trials ({args.trials}), got {args.max_trials}"
        )
    if min(args.seeds) < 0:
        parser.error(f"--seeds must be integers >= 0, got {args.seeds}")
    limit = args.max_gradient_samples_per_slot
    if limit is not None and not (limit > 0 and math.isfinite(limit)):
        parser.error(f"--max-gradient-samples-per-slot must be a number > 0, got {limit}")
    if not 0.0 <= args.prune_percentile <= 100.0:
        parser.error(f"--prune-percentile must be in [0, 100], got {args.prune_percentile}")
    try:
        args.settings = [setting_label(name) for name in args.settings]
    except ValueError as error:
        parser.error(f"--settings: {error}")
    for flag, values in (("--settings", args.settings), ("--seeds", args.seeds)):
        if len(set(values)) < len(values):
            parser.error(f"{flag} must not repeat a value, got {values}")
    if args.objective is None:
        args.objective = "worst" if len(args.settings) > 1 else "mean"
    try:
        first = entry_setting()
        if args.max_gradient_samples_per_slot is None:
            args.max_gradient_samples_per_slot = gradient_samples_per_slot(first)
        if args.storage is not None:
            tuning.check_storage_url(args.storage)
    except ValueError as error:
        parser.error(str(error))
    args.out.mkdir(parents=True, exist_ok=True)
    args.storage = args.storage or f"sqlite:///{(args.out / 'study.db').resolve()}"
    try:
        storage = open_storage(args.storage)
    except tuning.StorageError as error:
        parser.error(f"--storage: {error}")
    study = optuna.create_study(
        study_name=args.study_name, storage=storage, direction="maximize", load_if_exists=True
    )
    refused = check_protocol(study, args)
    if refused:
        parser.error(refused)
    # Trials left RUNNING by a killed process are failed and retried by the heartbeat (in
    # work); a RUNNING trial may be another process's live one, so none is touched here.
    runs = run_order(args.settings, args.seeds)
    if not study.trials and args.import_csv is not None:
        try:
            limit = args.max_gradient_samples_per_slot
            added = import_csv(study, args.import_csv, runs, args.objective, limit)
            print(f"imported {added} trials")
        except ValueError as error:
            parser.error(str(error))
    elif not study.trials:
        study.enqueue_trial(first)  # the shipped entry, as trial 0
    optima = {name: float(envs.solve(setting_config(name)).gain) for name in args.settings}
    per_worker = -(-args.max_trials // max(1, args.n_jobs))
    workers = [
        multiprocessing.get_context("spawn").Process(target=work, args=(args, per_worker, optima))
        for _ in range(max(1, args.n_jobs))
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    export_csv(study, args.out / "trials.csv")
    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    pruned = study.get_trials(states=(optuna.trial.TrialState.PRUNED,))
    if not complete:
        states = Counter(trial.state.name for trial in study.trials)
        failed = sum(1 for worker in workers if worker.exitcode)
        raise SystemExit(
            f"study {args.study_name} has no complete trial ({dict(states)}; {failed} of "
            f"{len(workers)} workers failed, see their errors above): no best trial to print"
        )
    best = study.best_trial
    print(
        f"{len(complete)} complete, {len(pruned)} pruned trials; best #{best.number}: "
        f"{args.objective} ratio {best.value:.4f} over settings {args.settings} (mean over "
        f"seeds {args.seeds})"
    )
    print("  -params " + " ".join(f"{key}:{value}" for key, value in best.params.items()))
    for key, value in best.params.items():
        print(f"  {key}: {value}")
    print({k: v for k, v in best.user_attrs.items()})


if __name__ == "__main__":
    main()

"""An Optuna study of the D3QL UAV entry: the ratio to the exact optimum at a slot budget.

Each trial samples D3QL's settings around the shipped entry (:func:`sample`), trains it with the
one runner (:func:`sb3_d3ql.experiments.runners.execute` in a child process, one torch thread)
on each ``--seeds`` seed for
``--max-slots`` training slots, scores the final model per slot over ``--eval-slots`` slots from
``s = 0, e = E``, and returns the mean ratio to ``envs.solve``'s gain over the seeds. After each
seed the running mean is reported to the pruner (Optuna's ``PercentilePruner``: a trial whose
first seed is not in the top ``--prune-percentile`` percent of the complete trials' first seeds
stops there; 50 is the median pruner). TPE sampler; the study lives in an
Optuna storage (default: SQLite in ``--out``), so it resumes, and ``--n-jobs`` processes share
it. The best trial's overrides are printed in the zoo's YAML terms.

Run: ``python benchmarks/tune.py --trials 50 --n-jobs 2 --seeds 0 1 --max-slots 150000
--out runs/tune``. ``OUT/trials.csv`` (one row per trial: state, value, parameters, per-seed
ratios and training seconds) is rewritten after every trial; ``--import-csv FILE`` starts an
empty study from such a file (its finished trials, with their per-seed reports), so a study
continues from its committed CSV on another machine.
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing
from pathlib import Path
from typing import Any

import optuna

import envs
from sb3_d3ql import zoo
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.presets import PAPER_BUDGET
from sb3_d3ql.experiments.runners import RunContext, RunSpec

ENV_ID = "UAVDataCollection-v0"
#: The best setting of the 3-seed hand screen (docs/RESULTS.md), in :func:`sample`'s terms.
HAND_SETTING = {
    "gamma": 0.995,
    "reward_offset": 0.4,
    "learning_rate": 5e-4,
    "batch_size": 128,
    "gradient_steps": 4,
    "target_update_interval": 100,
    "exploration_fraction": 0.1,
    "exploration_final_eps": 0.02,
    "prioritized_replay": False,
}


def decision_wrappers(**kwargs: Any) -> list[Any]:
    """The shipped entry's ``env_wrapper`` list with ``kwargs`` set on its decision wrapper."""
    wrappers = []
    for wrapper in zoo.entry("d3ql", ENV_ID)["env_wrapper"]:
        if isinstance(wrapper, dict) and zoo.is_decision_wrapper(wrapper):
            name, given = next(iter(wrapper.items()))
            wrapper = {name: {**given, **kwargs}}
        wrappers.append(wrapper)
    return wrappers


def sample(trial: optuna.Trial) -> dict[str, Any]:
    """Overrides of the D3QL entry (its decision wrapper carries the sampled gamma and offset)."""
    gamma = trial.suggest_categorical("gamma", [0.99, 0.995, 0.998, 0.999])
    offset = trial.suggest_float("reward_offset", 0.3, 0.6)
    return {
        "gamma": gamma,
        "env_wrapper": decision_wrappers(gamma=gamma, reward_offset=offset),
        "learning_rate": trial.suggest_float("learning_rate", 2e-4, 1.5e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [2, 3, 4]),
        "target_update_interval": trial.suggest_categorical(
            "target_update_interval", [50, 100, 250]
        ),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.3),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.01, 0.1, log=True),
        "prioritized_replay": trial.suggest_categorical("prioritized_replay", [False, True]),
    }


def distributions() -> dict[str, optuna.distributions.BaseDistribution]:
    """The search space of :func:`sample`, by parameter name."""
    trial = optuna.trial.FixedTrial(HAND_SETTING | {"reward_offset": 0.4})
    sample(trial)
    return trial.distributions


def export_csv(study: optuna.Study, path: Path) -> None:
    """Write one row per trial (number, state, value, parameters, user attributes) to ``path``."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["trial", "state", "value", *params, *attrs])
        for t in trials:
            row = [t.number, t.state.name, "" if t.value is None else t.value]
            row += [t.params.get(k, "") for k in params]
            row += [t.user_attrs.get(k, "") for k in attrs]
            writer.writerow(row)
    tmp.replace(path)


def import_csv(study: optuna.Study, path: Path, seeds: list[int]) -> int:
    """Add the COMPLETE and PRUNED trials of an :func:`export_csv` file to ``study``.

    Each keeps its parameters, value, per-seed user attributes and the pruner's reports (the
    running mean after each seed). Returns the number of trials added.
    """
    space = distributions()
    states = {
        "COMPLETE": optuna.trial.TrialState.COMPLETE,
        "PRUNED": optuna.trial.TrialState.PRUNED,
    }
    added = 0
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["state"] not in states:
                continue
            params = {}
            for name, dist in space.items():
                raw = row[name]
                if isinstance(dist, optuna.distributions.CategoricalDistribution):
                    value = next(c for c in dist.choices if str(c) == raw)
                else:
                    value = float(raw)
                params[name] = value
            ratios = [float(row[f"ratio_seed{s}"]) for s in seeds if row.get(f"ratio_seed{s}")]
            reports = {i: sum(ratios[: i + 1]) / (i + 1) for i in range(len(ratios))}
            attrs = {
                k: float(v) for k, v in row.items() if k.startswith(("ratio_", "train_")) and v
            }
            study.add_trial(
                optuna.trial.create_trial(
                    state=states[row["state"]],
                    value=float(row["value"]) if row["state"] == "COMPLETE" else None,
                    params=params,
                    distributions=space,
                    user_attrs=attrs | {"imported_trial": int(row["trial"])},
                    intermediate_values=reports,
                )
            )
            added += 1
    return added


class Objective:
    def __init__(self, args: argparse.Namespace, optimum: float) -> None:
        self.args, self.optimum = args, optimum

    def __call__(self, trial: optuna.Trial) -> float:
        overrides = sample(trial)
        ratios = []
        context = RunContext(self.args.out / f"trial{trial.number}")
        for step, seed in enumerate(self.args.seeds):
            spec = RunSpec("tune", "d3ql", seed, budget=self.args.max_slots,
                           eval_slots=self.args.eval_slots,
                           hyperparameters=tuple(sorted(overrides.items())))  # fmt: skip
            (record,) = runners.execute_many([spec], context)
            ratios.append(record["average_reward"] / self.optimum)
            trial.set_user_attr(f"ratio_seed{seed}", ratios[-1])
            trial.set_user_attr(f"train_seconds_seed{seed}", record["train_seconds"])
            trial.report(sum(ratios) / len(ratios), step)
            if step < len(self.args.seeds) - 1 and trial.should_prune():
                raise optuna.TrialPruned()
        return sum(ratios) / len(ratios)


def work(args: argparse.Namespace, n_trials: int) -> None:
    study = optuna.load_study(
        study_name=args.study_name,
        storage=args.storage,
        sampler=optuna.samplers.TPESampler(n_startup_trials=10, multivariate=True),
        pruner=optuna.pruners.PercentilePruner(
            args.prune_percentile, n_startup_trials=10, n_warmup_steps=0
        ),
    )
    optimum = envs.solve(envs.UAVConfig.source()).gain

    def complete_enough(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        export_csv(study, args.out / "trials.csv")
        if len(done) >= args.trials:
            study.stop()

    study.optimize(Objective(args, optimum), n_trials=n_trials, callbacks=[complete_enough])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50, help="complete trials to reach")
    parser.add_argument("--max-trials", type=int, default=200, help="trials at most (pruned too)")
    add_n_jobs(parser, default=2, help="worker processes")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--max-slots", type=int, default=PAPER_BUDGET)
    parser.add_argument("--eval-slots", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("runs/tune"))
    parser.add_argument("--storage", default=None, help="default: sqlite:///<out>/study.db")
    parser.add_argument("--study-name", default="d3ql_uav_ratio")
    parser.add_argument("--import-csv", type=Path, default=None, help="start from a trials.csv")
    parser.add_argument(
        "--prune-percentile",
        type=float,
        default=75.0,
        help="keep a trial whose first seed is in this top percentage of the complete trials' "
        "(0-100; 50: the median pruner)",
    )
    args = parser.parse_args()
    if not 0.0 <= args.prune_percentile <= 100.0:
        parser.error(f"--prune-percentile must be in [0, 100], got {args.prune_percentile}")
    args.out.mkdir(parents=True, exist_ok=True)
    args.storage = args.storage or f"sqlite:///{(args.out / 'study.db').resolve()}"
    study = optuna.create_study(
        study_name=args.study_name, storage=args.storage, direction="maximize", load_if_exists=True
    )
    # One tune.py drives a study at a time: trials left RUNNING were interrupted.
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study._storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
    if not study.trials and args.import_csv is not None:
        print(f"imported {import_csv(study, args.import_csv, args.seeds)} trials")
    elif not study.trials:
        study.enqueue_trial(HAND_SETTING)  # the best setting of the hand screen, as trial 0
    per_worker = -(-args.max_trials // max(1, args.n_jobs))
    workers = [
        multiprocessing.get_context("spawn").Process(target=work, args=(args, per_worker))
        for _ in range(max(1, args.n_jobs))
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    export_csv(study, args.out / "trials.csv")
    best = study.best_trial
    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    pruned = study.get_trials(states=(optuna.trial.TrialState.PRUNED,))
    print(
        f"{len(complete)} complete, {len(pruned)} pruned trials; best #{best.number}: "
        f"mean ratio {best.value:.4f} over seeds {args.seeds}"
    )
    for key, value in best.params.items():
        print(f"  {key}: {value}")
    print({k: v for k, v in best.user_attrs.items()})


if __name__ == "__main__":
    main()

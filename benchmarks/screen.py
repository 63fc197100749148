"""Screen option sets of the D3QL zoo entry over UAV settings and seeds (robust-learner screen).

Each run trains the ``zoo_configs/d3ql.yml`` entry with an option set's overrides
(:func:`option_sets`, each stated against the original entry, :data:`ORIGINAL`, so ``base`` is
that entry whatever the shipped one is) at one setting (a scenario, or ``M_S`` with one sweep
parameter changed, passed as config overrides merged into the entry's own ``env_kwargs``)
through rl-zoo3 (:func:`sb3_d3ql.zoo.train.train_model`, a fresh child process, one torch
thread, ``--n-jobs`` at a time). Its final model is scored per slot with
``envs.evaluate(model, config, n_slots=--eval-slots, seed=1000 + seed)`` from ``s = 0, e = E``,
divided by the setting's exact optimum ``envs.solve(config).gain`` (the yardstick only: no
option reads it).

One row per run is appended to ``--csv`` as it finishes (``option, setting, seed, ratio,
average_reward, exact_gain, training_slots, decisions, average_reward_used, voluntary_returns,
forced_returns``); runs with a row are skipped, so an interrupted screen resumes. Prints the
per-option, per-setting median and min ratio of the rows asked for.

Run: ``python benchmarks/screen.py --options base smart --settings M_S M_T2 t_b=40 p3=0.1 v_r=4
E=800 --seeds 0 1 --n-jobs 2``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import csv
import io
import multiprocessing
import os
import statistics
from pathlib import Path
from typing import Any

from envs import ENV_IDS, UAVConfig, solve
from sb3_d3ql import zoo
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.presets import setting_config
from sb3_d3ql.zoo.train import SLOT_BUDGET

METRICS = "sb3_d3ql.common.callbacks.UAVMetricsCallback"
#: Evaluation seed of a run: this plus its training seed (every row of the screen's CSVs was
#: scored so; the reproduce grid's runs use ``runners.EVAL_SEED_OFFSET``).
EVAL_SEED_OFFSET = 1000
GREEDY = "sb3_d3ql.common.reward_rate.GreedyRewardRate"
FIXED = "sb3_d3ql.experiments.fixed_policy_rate.FixedPolicyRewardRate"
WRAPPER = "envs.wrappers.DecisionWrapper"
GPS = "sb3_d3ql.common.callbacks.GradientStepsPerSlot"
SNAPSHOT = "sb3_d3ql.experiments.greedy_snapshot.GreedyEvaluationSnapshot"
FIELDS = [
    "option",
    "setting",
    "seed",
    "ratio",
    "average_reward",
    "exact_gain",
    "training_slots",
    "decisions",
    "average_reward_used",
    "voluntary_returns",
    "forced_returns",
]
#: The lowest-speed rollout of the fixed-policy rate (slots, outside the training budget: the
#: option sets that use it train for this many slots less).
ROLLOUT_SLOTS = 5_000


def setting(name: str) -> tuple[str, dict[str, Any], UAVConfig]:
    """``(zoo env id, config overrides, config)`` of a setting: ``M_S``, ``M_T1``, ``M_T2`` or
    ``<sweep>=<value>`` (``M_S`` with one parameter changed, :func:`setting_config`)."""
    ids = {scenario: env_id for env_id, scenario in ENV_IDS.items()}
    config = setting_config(name)
    if name in ids:
        return ids[name], {}, config
    source = UAVConfig.source()
    overrides = {
        k: getattr(config, k)
        for k in config.__dataclass_fields__
        if getattr(config, k) != getattr(source, k)
    }
    return ids["M_S"], overrides, config


#: The parts of the original entry (commit 95da30f, ``reward_offset`` 0.4086, 4 gradient steps
#: per decision, progress in decisions, raw observations into the network) that the option sets
#: change: ``base`` restores them, so every option set means the same runs whatever the shipped
#: entry is.
ORIGINAL = {
    "env_wrapper": [
        {WRAPPER: {"segment": 15, "reward_offset": 0.4086}},
        "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
    ],
    "reward_centering": False,
    "centering_step_size": 0.05,
    "gradient_steps": 4,
    "callback": [METRICS, {SLOT_BUDGET: {"max_slots": 150_000}}],
    "policy_kwargs": "dict(net_arch=[128, 128], dueling_aggregation='mean')",
}


def _wrappers(overrides: dict[str, Any], **kwargs: Any) -> list[Any]:
    """The ``env_wrapper`` list of ``overrides`` with the decision wrapper's ``kwargs`` set."""
    out = []
    for item in overrides["env_wrapper"]:
        if isinstance(item, dict) and WRAPPER in item:
            item = {WRAPPER: {**item[WRAPPER], **kwargs}}
        out.append(item)
    return out


def _callbacks(*extra: Any, progress: bool = False, less: int = 0) -> list[Any]:
    """The original callbacks (the budget ``less`` slots, in slots of progress if
    ``progress``), then ``extra``."""
    out = []
    for item in ORIGINAL["callback"]:
        if isinstance(item, dict) and SLOT_BUDGET in item:
            kwargs = {**item[SLOT_BUDGET], "max_slots": int(item[SLOT_BUDGET]["max_slots"]) - less}
            item = {SLOT_BUDGET: {**kwargs, **({"progress": True} if progress else {})}}
        out.append(item)
    return [*out, *extra]


def _centered(rate: Any, progress: bool = False, less: int = 0, extra: tuple = ()) -> dict:
    """Overrides that replace the wrapper's fixed offset by a callback's reward rate."""
    return {
        **ORIGINAL,
        "env_wrapper": _wrappers(ORIGINAL, reward_offset=0.0),
        "reward_centering": True,
        "centering_step_size": 0.0,
        "callback": _callbacks(rate, *extra, progress=progress, less=less),
    }


def option_sets() -> dict[str, dict[str, Any]]:
    """Option set name -> zoo overrides of the entry (``base``: the original entry)."""
    smart = {GREEDY: {"horizon": 20_000}}
    # 0.27 gradient steps per slot: the original 4 per decision at M_S's 15 slots a decision.
    gps = {GPS: {"per_slot": 0.27}}
    fixed = {FIXED: {"level": "lowest", "slots": ROLLOUT_SLOTS, "factor": 1.0}}
    # 1.118 = 0.4086 / 0.3654: the original offset over the lowest speed's rate on M_S.
    fixed_f = {FIXED: {"level": "lowest", "slots": ROLLOUT_SLOTS, "factor": 1.118}}
    sets = {
        "base": dict(ORIGINAL),
        "smart": _centered(smart),
        "smart_cum": _centered({GREEDY: {"horizon": None}}),
        "fixed_low": _centered(fixed, less=ROLLOUT_SLOTS),
        "fixed_low_x1.118": _centered(fixed_f, less=ROLLOUT_SLOTS),
        "slotprog": {**ORIGINAL, "callback": _callbacks(progress=True)},
        "smart_slotprog": _centered(smart, progress=True),
        "gps": {**ORIGINAL, "callback": _callbacks(gps)},
        "smart_gps": _centered(smart, extra=(gps,)),
        "smart_gps_slotprog": _centered(smart, progress=True, extra=(gps,)),
    }
    # A longer discount horizon: per-slot gamma 0.998 and 0.999 (the original 0.995; the exact
    # discounted optima per setting: benchmarks/discount_horizon.py).
    for gamma in ("0.998", "0.999"):
        sets[f"smart_gps_slotprog_g{gamma[2:]}"] = {
            **sets["smart_gps_slotprog"],
            "gamma": float(gamma),
        }
    # More exploration after the schedule: a final epsilon of 0.1 (the original 0.0205), or the
    # schedule over 30% of the slot budget (the original 11.3%).
    g998 = sets["smart_gps_slotprog_g998"]
    sets["smart_gps_slotprog_g998_eps10"] = {**g998, "exploration_final_eps": 0.1}
    sets["smart_gps_slotprog_g998_frac30"] = {**g998, "exploration_fraction": 0.3}
    # Returns over 3 decisions (semi-MDP n-step targets): faster credit assignment.
    sets["smart_gps_slotprog_g998_n3"] = {**g998, "n_steps": 3}
    # A value anchor on the SMART rate (GreedyRewardRate's anchor_step): the rate corrected
    # until the target network's values average 0 over the replay.
    for step in ("3e-4", "1e-3", "1e-2"):
        anchored = {GREEDY: {**smart[GREEDY], "anchor_step": float(step)}}
        sets[f"smart_gps_slotprog_g998_anchor{step}"] = {
            **_centered(anchored, progress=True, extra=(gps,)),
            "gamma": 0.998,
        }
    # Decisions of 5 or 10 m instead of 15 m: 5 divides the zones and loops of M_S (60 m,
    # 240 m) and M_T1 (80 m, 160 m), 10 those of M_T1; n_timesteps caps decisions, so it rises
    # with their number.
    for segment in (5, 10):
        sets[f"smart_gps_slotprog_g998_seg{segment}"] = {
            **g998,
            "env_wrapper": _wrappers(g998, segment=segment),
            "n_timesteps": 150_000,
        }
    # Exploring starts on the states the 15-m decisions reach from (0, E) (the decision
    # wrapper's aligned_starts): every start lies on the grid of positions the station is on.
    sets["smart_gps_slotprog_g998_aligned"] = {
        **g998,
        "env_wrapper": _wrappers(g998, aligned_starts=True),
    }
    # A Gaussian RBF input encoding (sb3_d3ql.common.features.RBFFeaturesExtractor) of 21 or 41
    # centres per observation dimension over [-1, 1] (10 or 5 m apart in x and y, E / 10 or
    # E / 20 in energy).
    for centers in (21, 41):
        sets[f"smart_gps_slotprog_g998_rbf{centers}"] = {
            **g998,
            "policy_kwargs": "dict(net_arch=[128, 128], dueling_aggregation='mean', "
            "features_extractor_class=RBFFeaturesExtractor, "
            f"features_extractor_kwargs=dict(n_centers={centers}))",
        }
    # A decision that empties the battery as its segment ends goes on through the forced
    # return (the decision wrapper's forced_returns_in_decision): no decision is asked at an
    # empty battery, whose value (a forced return, reward 0) the network would otherwise have
    # to tell from that of the states just above it (a chosen return, about 4).
    rbf21 = sets["smart_gps_slotprog_g998_rbf21"]
    sets["smart_gps_slotprog_g998_rbf21_frd"] = {
        **rbf21,
        "env_wrapper": _wrappers(rbf21, forced_returns_in_decision=True),
    }
    # Levers against the never-return mode (no chosen return, every return forced): a chosen
    # return near an empty battery earns a few units more than flying on to the forced one, a
    # small gap beside values of about rho / (1 - gamma). Advantage learning (al_alpha: the gap
    # of every action below the greedy one widened by 1 / (1 - al_alpha)), and returns over 3
    # decisions (n_steps: the forced return's cost reaches the decisions before it sooner).
    for alpha in ("0.5", "0.7", "0.9"):
        sets[f"smart_gps_slotprog_g998_rbf21_al{alpha[0]}{alpha[2]}"] = {
            **rbf21,
            "al_alpha": float(alpha),
        }
    sets["smart_gps_slotprog_g998_rbf21_n3"] = {**rbf21, "n_steps": 3}
    # A finer encoding of energy alone (81 centres: E / 40 apart, against E / 10): the runs
    # without a chosen return come round to the station with an empty battery where the
    # optimum keeps a few units, a difference of a few units of E.
    sets["smart_gps_slotprog_g998_rbf21_e81"] = {
        **rbf21,
        "policy_kwargs": "dict(net_arch=[128, 128], dueling_aggregation='mean', "
        "features_extractor_class=RBFFeaturesExtractor, "
        "features_extractor_kwargs=dict(n_centers=[21, 21, 81]))",
    }
    # The best of the learner's own snapshots: its greedy policy scored over 10 000 slots from
    # (0, E) of the setting every 10 000 training slots and at the end (one arrival seed for
    # all, apart from the scoring seeds), the best one kept as the final model. The
    # evaluations leave the training alone: the last snapshot is _rbf21's model.
    sets["smart_gps_slotprog_g998_rbf21_best"] = {
        **rbf21,
        "callback": [*rbf21["callback"], {SNAPSHOT: {"every_slots": 10_000, "n_slots": 10_000}}],
    }
    # Speed decisions that also end at the end of their zone (the decision wrapper's
    # zone_ends): 15 m does not divide M_T1's 80-m zones, whose 15-m decision view is 0.945 of
    # the optimum (1.000 with zone ends); on 60-m zones only the decisions from positions off
    # the 15-m grid change (exploring starts, a battery that ran out inside a segment).
    best = sets["smart_gps_slotprog_g998_rbf21_best"]
    sets["smart_gps_slotprog_g998_rbf21_best_ze"] = {
        **best,
        "env_wrapper": _wrappers(best, zone_ends=True),
    }
    return sets


def make_run(out: Path, option: str, name: str, seed: int, overrides: dict[str, Any]) -> dict:
    """The :func:`sb3_d3ql.zoo.train.train_model` arguments of one run of the screen."""
    env_id, config_overrides, _ = setting(name)
    return {
        "algo": "d3ql",
        "env_id": env_id,
        "seed": seed,
        "folder": out / option / name / f"seed{seed}",
        "hyperparams": overrides,
        "env_kwargs": config_overrides,
        "save_replay_buffer": True,
        "progress": False,
    }


def execute(run: dict[str, Any], config: UAVConfig, eval_slots: int) -> dict[str, Any]:
    """Train ``run`` (a child process, one torch thread) and score its final model over
    ``eval_slots`` slots. A scored run keeps its scores in ``result.json`` beside its model and
    is not trained again (a call with other ``eval_slots`` scores the saved model again); a
    folder without one (an interrupted run) is started afresh."""
    import json
    import shutil

    import torch

    import envs
    from sb3_d3ql import D3QL
    from sb3_d3ql.zoo.train import train_model

    torch.set_num_threads(1)
    run_folder = zoo.run_folder(run["folder"], run["algo"], run["env_id"])
    scored = run_folder / "result.json"
    buffer_file = run_folder / "replay_buffer.pkl"
    if scored.is_file():
        scores = json.loads(scored.read_text())
        if scores.get("eval_slots", eval_slots) == eval_slots:  # (older files: as asked)
            return scores
        # scored again
        model = D3QL.load(zoo.model_file(run["folder"], run["algo"], run["env_id"]), device="cpu")
    else:
        shutil.rmtree(run_folder, ignore_errors=True)
        with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet):
            model = D3QL.load(train_model(**run), device="cpu")
        # The slots of every stored decision.
        from stable_baselines3.common.save_util import load_from_pkl

        buffer = load_from_pkl(buffer_file)
        scores = {
            "training_slots": int(
                buffer.slots[: buffer.buffer_size if buffer.full else buffer.pos].sum()
            ),
            "decisions": int(model.num_timesteps),
            "average_reward_used": float(getattr(model, "average_reward", 0.0)),
        }
    result = envs.evaluate(model, config, n_slots=eval_slots, seed=EVAL_SEED_OFFSET + run["seed"])
    scores.update(
        average_reward=result.average_reward,
        voluntary_returns=result.voluntary_returns,
        forced_returns=result.forced_returns,
        eval_slots=eval_slots,
    )
    atomic_write_text(scored, json.dumps(scores))
    buffer_file.unlink(missing_ok=True)  # only its slots were needed
    return scores


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def append_row(path: Path, row: dict[str, Any]) -> None:
    """Add ``row`` to the CSV ``path``, rewriting the file atomically (never a torn line)."""
    text = io.StringIO(newline="")
    if path.is_file():
        text.write(path.read_bytes().decode())
    else:
        csv.DictWriter(text, fieldnames=FIELDS).writeheader()
    csv.DictWriter(text, fieldnames=FIELDS, extrasaction="ignore").writerow(row)
    atomic_write_text(path, text.getvalue())


def summary(rows: list[dict[str, str]], options: list[str], settings: list[str], seeds) -> str:
    """A Markdown table: option, per-setting median ratio (min) and the seeds."""
    seeds = {str(s) for s in seeds}
    lines = ["| option | " + " | ".join(settings) + " | all: median (min) | runs |"]
    lines.append("|---" * (len(settings) + 3) + "|")
    for option in options:
        cells, every = [], []
        for name in settings:
            ratios = [
                float(r["ratio"])
                for r in rows
                if r["option"] == option and r["setting"] == name and r["seed"] in seeds
            ]
            every += ratios
            cells.append(f"{statistics.median(ratios):.3f} ({min(ratios):.3f})" if ratios else "-")
        total = f"{statistics.median(every):.3f} ({min(every):.3f})" if every else "-"
        lines.append(f"| {option} | " + " | ".join(cells) + f" | {total} | {len(every)} |")
    return "\n".join(lines)


def per_seed(rows: list[dict[str, str]], options: list[str], settings: list[str], seeds) -> str:
    """A Markdown table: one row per option set and seed, the ratio at each setting."""
    lines = ["| option set, seed | " + " | ".join(settings) + " |"]
    lines.append("|---" * (len(settings) + 1) + "|")
    ratio = {(r["option"], r["setting"], r["seed"]): float(r["ratio"]) for r in rows}
    for option in options:
        for seed in seeds:
            cells = [ratio.get((option, name, str(seed))) for name in settings]
            if any(c is not None for c in cells):
                text = " | ".join("" if c is None else f"{c:.3f}" for c in cells)
                lines.append(f"| {option}, {seed} | {text} |")
    return "\n".join(lines)


def paired(rows: list[dict[str, str]], options: list[str], settings: list[str], seeds) -> str:
    """A Markdown table: each option set against the first, over the (setting, seed) runs both
    have: the mean paired difference of the ratios with its 95% t-interval
    (:func:`sb3_d3ql.experiments.verdicts.interval`), and the runs it is above / below."""
    from sb3_d3ql.experiments.verdicts import interval

    ratio = {(r["option"], r["setting"], r["seed"]): float(r["ratio"]) for r in rows}
    first = options[0]
    lines = [f"| option - {first} | mean difference [95% interval] | above | below | runs |"]
    lines.append("|---|---|---|---|---|")
    for option in options[1:]:
        keys = [(name, str(seed)) for name in settings for seed in seeds]
        differences = [
            ratio[(option, *key)] - ratio[(first, *key)]
            for key in keys
            if (option, *key) in ratio and (first, *key) in ratio
        ]
        if not differences:
            continue
        found = interval(differences)
        bounds = "" if found.n < 2 else f" [{found.low:+.3f}, {found.high:+.3f}]"
        above = sum(d > 0 for d in differences)
        below = sum(d < 0 for d in differences)
        lines.append(f"| {option} | {found.mean:+.3f}{bounds} | {above} | {below} | {found.n} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--options", nargs="+", required=True)
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, required=True)
    add_n_jobs(parser, default=2)
    parser.add_argument("--eval-slots", type=int, default=50_000)
    parser.add_argument("--csv", type=Path, default=Path("docs/results/screens/robust.csv"))
    parser.add_argument("--out", type=Path, default=Path("runs/screen"))
    parser.add_argument("--summary-only", action="store_true")
    parser.add_argument("--per-seed", action="store_true", help="also a table of every run")
    parser.add_argument(
        "--paired",
        action="store_true",
        help="also each option set's paired difference to the first over the runs both have",
    )
    args = parser.parse_args()
    zoo.register()
    sets = option_sets()
    unknown = sorted(set(args.options) - set(sets))
    if unknown:
        parser.error(f"unknown option sets {unknown}; known: {sorted(sets)}")
    configs = {name: setting(name)[2] for name in args.settings}

    done = {(r["option"], r["setting"], r["seed"]) for r in read_rows(args.csv)}
    # Seed-major, then setting: every option set gets the same settings and seeds first.
    todo = [
        (option, name, seed)
        for seed in args.seeds
        for name in args.settings
        for option in args.options
        if (option, name, str(seed)) not in done
    ]
    if todo and not args.summary_only:
        gains = {name: float(solve(config).gain) for name, config in configs.items()}
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=args.n_jobs, mp_context=context, max_tasks_per_child=1
        ) as pool:
            futures = {
                pool.submit(
                    execute,
                    make_run(args.out, option, name, seed, sets[option]),
                    configs[name],
                    args.eval_slots,
                ): (option, name, seed)
                for option, name, seed in todo
            }
            for future in concurrent.futures.as_completed(futures):
                option, name, seed = futures[future]
                try:
                    record = future.result()
                except Exception as error:  # one failed run does not stop the screen
                    print(f"FAILED {option} {name} seed {seed}: {error!r}", flush=True)
                    continue
                row = {"option": option, "setting": name, "seed": seed, **record}
                row["exact_gain"] = gains[name]
                row["ratio"] = record["average_reward"] / gains[name]
                append_row(args.csv, row)
                print(
                    f"{option} {name} seed {seed}: ratio {row['ratio']:.3f} "
                    f"({row['training_slots']} slots, {row['decisions']} decisions)",
                    flush=True,
                )
    rows = read_rows(args.csv)
    print(summary(rows, args.options, args.settings, args.seeds))
    if args.per_seed:
        print()
        print(per_seed(rows, args.options, args.settings, args.seeds))
    if args.paired:
        print()
        print(paired(rows, args.options, args.settings, args.seeds))


if __name__ == "__main__":
    main()

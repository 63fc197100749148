"""Optimality ratio (average reward per slot / exact optimum) of D3QL, D3QL-TL, DQN and QR-DQN.

Each run trains with its shipped rl-zoo3 entry (``zoo_configs/<algo>.yml``) through the one
runner (:mod:`sb3_d3ql.experiments.zoo_run`: ``sb3-d3ql train`` in a fresh child process, one
torch thread, ``--jobs`` at a time), then its saved model is scored per slot with
``envs.evaluate`` over ``--eval-slots`` slots from ``s = 0, e = E`` (a model trained on
decisions replays them in ``predict``). D3QL-TL is D3QL plus experience transfer of
``--n-experiences`` experiences within ``--radius`` metres of the station, taken from the replay
buffer of the D3QL run of the same seed (its learning phase on M_S); with ``--transfer-mode
policy|hybrid`` it also starts from that run's network.

Prints, per algorithm, the median and spread (min..max) of the ratio over seeds, the training
slots, the slots to first reach 90% of the optimum (the zoo's periodic evaluations), the ratio at
the paper's 1.5e5 slots, and each run's training wall time and peak memory. Unless
``--no-reference``, one SB3 DQN run (its zoo entry, per slot) of as many slots as the D3QL budget
runs in the same invocation, and the table gives each wall time as a ratio to it. Every run's
row goes to ``<out>/optimality.csv`` (merged with the rows of earlier invocations: one row per
algorithm and seed).

Targets M_T1 and M_T2 after transfer from M_S: ``--env UAVDataCollectionTrajectory-v0
--transfer-from runs/optimality --transfer-mode hybrid --out runs/optimality_t1``.

Run: ``python benchmarks/optimality.py --seeds 0 1 2 3 4 [--algos d3ql d3ql-tl dqn qrdqn]
[--max-slots 150000] [--jobs 2] [--out runs/optimality] [--params KEY:VALUE ...]``.
Reruns reuse finished runs (their wall time then reads ``nan``).
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from envs import ENV_IDS, UAVConfig, solve
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments.zoo_run import ZooRun, load_model, run_many
from sb3_d3ql.zoo import entry as zoo_entry
from sb3_d3ql.zoo import entry_callbacks

#: The paper's training budget (slots): also reported, from the zoo's periodic evaluations.
PAPER_BUDGET = 150_000
#: The source scenario M_S: the default env, and the env of every ``--transfer-from`` source.
SOURCE_ENV_ID = "UAVDataCollection-v0"
ZOO_ALGO = {"d3ql": "d3ql", "d3ql-tl": "d3ql", "dqn": "dqn", "qrdqn": "qrdqn"}


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return out / f"{algo}_seed{seed}"


def parse_params(items: list[str]) -> dict[str, Any]:
    """``KEY:VALUE`` overrides, values read as YAML (``0.5``, ``true``, ``[64, 64]``)."""
    params = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--params takes KEY:VALUE items, got {item!r}")
        params[key] = yaml.safe_load(value)
    return params


def transfer_callback(args: argparse.Namespace, seed: int) -> Any:
    """The TransferCallback of D3QL-TL: from the D3QL run of the same seed (``args.out``, or
    the M_S runs in ``args.transfer_from``)."""
    from sb3_d3ql import NearStationSelector, TransferCallback

    source_out, source_env = (
        (args.transfer_from, SOURCE_ENV_ID) if args.transfer_from else (args.out, args.env)
    )
    source = make_run(args, "d3ql", seed, out=source_out, env_id=source_env)
    if not source.model_path.is_file():
        raise FileNotFoundError(f"no finished D3QL run of seed {seed} in {source_out}")
    mode = args.transfer_mode
    kwargs: dict[str, Any] = {"mode": mode}
    if mode != "experience":
        kwargs["source"] = str(source.model_path)
    if mode != "policy":
        kwargs["experiences"] = str(source.run_folder / "replay_buffer.pkl")
        kwargs["n_experiences"] = args.n_experiences
        kwargs["selector"] = NearStationSelector.from_config(
            UAVConfig.scenario(ENV_IDS[source_env]), radius=args.radius
        )
    return TransferCallback(**kwargs)


def make_run(
    args: argparse.Namespace,
    algo: str,
    seed: int,
    out: Path | None = None,
    env_id: str | None = None,
) -> ZooRun:
    """The :class:`ZooRun` of ``algo`` and ``seed`` (D3QL-TL: D3QL with the transfer callback
    added to the entry's callbacks)."""
    env_id = env_id or args.env
    d3ql = algo in ("d3ql", "d3ql-tl")
    hyperparams: dict[str, Any] = dict(args.params) if d3ql else {}
    if algo == "d3ql-tl":
        callbacks = entry_callbacks(zoo_entry("d3ql", env_id))
        hyperparams["callback"] = [transfer_callback(args, seed), *callbacks]
    return ZooRun(
        algo=ZOO_ALGO[algo],
        env_id=env_id,
        seed=seed,
        folder=run_dir(out or args.out, algo, seed),
        hyperparams=hyperparams,
        max_slots=args.max_slots if d3ql else None,
        n_timesteps=args.budget_dqn if not d3ql else None,
        eval_freq=args.eval_freq if d3ql else args.eval_freq_dqn,
        eval_slots=args.eval_slots,
        save_replay_buffer=d3ql,
        progress=args.progress,
    )


def measure(algo: str, run: ZooRun, record: dict, optimum: float, args: argparse.Namespace) -> dict:
    """The benchmark's row of a finished run: its record plus the optimality figures."""
    folder = run.run_folder
    best_ratio: Any = ""
    if (folder / "best_model.zip").is_file():
        # The zoo's best checkpoint (chosen on its own evaluation episodes), scored afresh.
        from envs import evaluate

        best = load_model(run.algo, folder / "best_model.zip")
        config = UAVConfig.scenario(ENV_IDS[run.env_id])
        best_ratio = evaluate(best, config, args.eval_slots, seed=2000 + run.seed).average_reward
        best_ratio /= optimum
    from sb3_d3ql.experiments.zoo_run import training_slots

    slots = training_slots(folder)
    # Slots taken by each model step, in order: 1 per step for a per-slot run; from the saved
    # semi-MDP replay buffer (its `slots` column) for a run on decisions, after the rows that
    # experience transfer put there before the first step.
    slots_per_step = np.ones(record["model_steps"], dtype=np.int64)
    buffer_file = folder / "replay_buffer.pkl"
    if buffer_file.is_file():
        from stable_baselines3.common.save_util import load_from_pkl

        buffer = load_from_pkl(buffer_file)
        transferred = (
            args.n_experiences if algo == "d3ql-tl" and args.transfer_mode != "policy" else 0
        )
        if hasattr(buffer, "slots") and not buffer.full:
            slots_per_step = buffer.slots[transferred : buffer.pos, 0].astype(np.int64)
            slots = max(slots, int(slots_per_step.sum()))
    to_90: Any = ""
    slots_to_90: Any = ""
    at_paper_budget: Any = ""
    evaluations = folder / "evaluations.npz"
    if evaluations.is_file():
        data = np.load(evaluations)
        ratios = data["results"].mean(axis=1) / optimum
        slots_after = np.concatenate(([0], np.cumsum(slots_per_step)))
        eval_slots = slots_after[np.minimum(data["timesteps"], len(slots_per_step))]
        hit = np.flatnonzero(ratios >= 0.9)
        if hit.size:
            to_90 = int(data["timesteps"][hit[0]])
            slots_to_90 = int(eval_slots[hit[0]])
        within = np.flatnonzero(eval_slots <= PAPER_BUDGET)
        if within.size:
            at_paper_budget = float(ratios[within[-1]])
    return {
        "algo": algo,
        "seed": run.seed,
        "ratio": record["average_reward"] / optimum,
        "best_checkpoint_ratio": best_ratio,
        "average_reward": record["average_reward"],
        "model_steps": record["model_steps"],
        "training_slots": slots,
        "steps_to_90": to_90,
        "slots_to_90": slots_to_90,
        "ratio_at_paper_budget": at_paper_budget,
        "voluntary_returns": record["voluntary_returns"],
        "forced_returns": record["forced_returns"],
        "train_seconds": record["train_seconds"],
        "peak_memory_mib": record["peak_memory_mib"],
    }


def write_rows(path: Path, rows: list[dict]) -> None:
    """Merge ``rows`` into the CSV at ``path``: a row replaces the earlier row of its
    (algorithm, seed), rows of other runs stay (an invocation for one seed keeps the others').
    Written atomically (``atomic_write_text``): a crash never leaves half a file."""
    merged: dict[tuple[str, str], dict] = {}
    if path.is_file():
        with open(path, newline="") as f:
            merged = {(r["algo"], r["seed"]): r for r in csv.DictReader(f)}
    merged.update({(r["algo"], str(r["seed"])): r for r in rows})
    fields = list(rows[0]) + [k for r in merged.values() for k in r if k not in rows[0]]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(dict.fromkeys(fields)), restval="")
    writer.writeheader()
    writer.writerows(merged.values())
    atomic_write_text(path, text.getvalue())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--algos", nargs="+", default=["d3ql", "d3ql-tl", "dqn", "qrdqn"], choices=list(ZOO_ALGO)
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--env", default=SOURCE_ENV_ID, choices=list(ENV_IDS))
    parser.add_argument(
        "--transfer-from",
        type=Path,
        default=None,
        metavar="DIR",
        help="D3QL-TL takes its source from the M_S D3QL runs of this benchmark output folder "
        "(same seeds) instead of --out (for --env M_T1/M_T2 targets)",
    )
    parser.add_argument(
        "--transfer-mode", default="experience", choices=["experience", "policy", "hybrid"]
    )
    parser.add_argument(
        "--budget-dqn", type=int, default=300_000, help="training slots of DQN and QR-DQN"
    )
    parser.add_argument(
        "--max-slots",
        type=int,
        default=None,
        help="training budget (slots) of D3QL and D3QL-TL instead of the entry's",
    )
    parser.add_argument("--eval-slots", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=500, help="D3QL: decisions")
    parser.add_argument("--eval-freq-dqn", type=int, default=30_000, help="DQN, QR-DQN: slots")
    parser.add_argument("--n-experiences", type=int, default=1_000)
    parser.add_argument("--radius", type=float, default=20.0)
    parser.add_argument(
        "--params",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="overrides of the D3QL and D3QL-TL entry, values as YAML (e.g. gamma:0.995), "
        "to measure a lever; use another --out for each setting",
    )
    parser.add_argument(
        "--no-reference",
        dest="reference",
        action="store_false",
        help="skip the SB3 DQN reference run (the wall-time baseline)",
    )
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/optimality"))
    args = parser.parse_args()
    args.params = parse_params(args.params)
    args.out.mkdir(parents=True, exist_ok=True)
    optimum = solve(UAVConfig.scenario(ENV_IDS[args.env])).gain
    started = time.perf_counter()
    # D3QL-TL needs the D3QL run of its seed: train D3QL first.
    order = [a for a in args.algos if a != "d3ql-tl"] + [a for a in args.algos if a == "d3ql-tl"]
    if "d3ql-tl" in order and "d3ql" not in order and args.transfer_from is None:
        order.insert(0, "d3ql")
    rows = []
    for stage in (["d3ql", "dqn", "qrdqn"], ["d3ql-tl"]):
        jobs = [(a, s) for a in order if a in stage for s in args.seeds]
        runs = [make_run(args, a, s) for a, s in jobs]
        records = run_many(runs, jobs=max(1, args.jobs))
        rows += [
            measure(a, run, record, optimum, args)
            for (a, _), run, record in zip(jobs, runs, records, strict=True)
        ]
    write_rows(args.out / "optimality.csv", rows)
    reference = None
    if args.reference:
        # One SB3 DQN run of the D3QL budget in slots, alone (the other runs are done).
        budget = args.max_slots or entry_budget(args.env)
        dqn = ZooRun(
            "dqn",
            args.env,
            args.seeds[0],
            args.out / "reference_dqn",
            n_timesteps=budget,
            eval_slots=0,
            progress=args.progress,
        )
        reference = run_many([dqn])[0]
        print(
            f"reference: SB3 DQN (zoo entry, per slot), {budget} slots: "
            f"{reference['train_seconds']:.0f} s, peak {reference['peak_memory_mib']:.0f} MiB"
        )
    print(
        f"{ENV_IDS[args.env]} exact optimum {optimum:.4f} reward/slot; {len(args.seeds)} seeds; "
        f"evaluation {args.eval_slots} slots; {time.perf_counter() - started:.0f} s\n"
    )
    print(
        "| algorithm | median ratio (final model) | min..max | median ratio (best checkpoint) "
        "| median training slots | runs reaching 90%: median slots | median ratio at 1.5e5 slots "
        "| train wall time, s (median; per seed) | x DQN reference | peak MiB (max) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for algo in order:
        mine = [r for r in rows if r["algo"] == algo]
        ratios = [r["ratio"] for r in mine]
        hit_slots = [r["slots_to_90"] for r in mine if r["slots_to_90"] != ""]
        early = [r["ratio_at_paper_budget"] for r in mine if r["ratio_at_paper_budget"] != ""]
        best = [r["best_checkpoint_ratio"] for r in mine if r["best_checkpoint_ratio"] != ""]
        walls = [r["train_seconds"] for r in mine]
        known = [w for w in walls if not math.isnan(w)]
        wall = statistics.median(known) if known else math.nan
        times = "nan" if reference is None else f"{wall / reference['train_seconds']:.2f}"
        print(
            f"| {algo} | {statistics.median(ratios):.3f} | {min(ratios):.3f}..{max(ratios):.3f}"
            f" | {f'{statistics.median(best):.3f}' if best else '-'}"
            f" | {statistics.median(r['training_slots'] for r in mine):,.0f} | "
            f"{len(hit_slots)}/{len(mine)}: "
            f"{f'{statistics.median(hit_slots):,.0f}' if hit_slots else '-'} | "
            f"{f'{statistics.median(early):.3f}' if early else '-'} | "
            f"{wall:.0f}; {', '.join(f'{w:.0f}' for w in walls)} | {times} | "
            f"{max(r['peak_memory_mib'] for r in mine):.0f} |"
        )


def entry_budget(env_id: str) -> int:
    """The slot budget of the shipped D3QL entry (its StopTrainingOnSlotBudget)."""
    from sb3_d3ql import zoo

    entry = zoo_entry("d3ql", env_id)
    budget = zoo.slot_budget(entry)
    if budget is not None:
        return budget
    return int(entry["n_timesteps"])


if __name__ == "__main__":
    main()

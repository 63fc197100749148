"""Optimality ratio (average reward per slot / exact optimum) of D3QL, D3QL-TL, DQN and QR-DQN.

Each algorithm trains with its shipped rl-zoo3 config (``zoo_configs/<algo>.yml``) through
``sb3-d3ql train`` (one subprocess per run, ``--jobs`` at a time), then its saved model is
evaluated with ``envs.evaluate`` over ``--eval-slots`` slots from ``s = 0, e = E`` (as a
per-slot policy: a model trained through ``envs.wrappers.DecisionWrapper`` replays its
decisions in ``predict``). D3QL-TL is the paper's main D3QL-TL: the same D3QL config plus experience
transfer of ``--n-experiences`` experiences within ``--radius`` metres of the station, taken
from the replay buffer of the D3QL run of the same seed (its learning phase on M_S).

Prints, per algorithm, the median and spread (min..max) of the ratio over seeds, the training
slots used, and the steps (model steps, from the zoo's periodic evaluations) to first reach
90% of the optimum. Every run's row goes to ``<out>/optimality.csv`` (merged with the rows of
earlier invocations: one row per algorithm and seed).

Targets M_T1 and M_T2 after transfer from M_S: ``--env UAVDataCollectionTrajectory-v0
--transfer-from runs/optimality --transfer-mode hybrid --out runs/optimality_t1`` (D3QL-TL
takes the final network (PT) and/or the near-station experiences (ET) of the M_S D3QL run of
the same seed; D3QL learns the target from scratch for comparison).

Run: ``python benchmarks/optimality.py --seeds 0 1 2 3 4 [--algos d3ql d3ql-tl dqn qrdqn]
[--budget-dqn 300000] [--jobs 2] [--out runs/optimality] [--params KEY:VALUE ...]``.
Reruns reuse finished runs.
"""

from __future__ import annotations

import argparse
import csv
import io
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from envs import ENV_IDS, UAVConfig, evaluate, solve
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.zoo import config_dir

#: The paper's training budget (slots): also reported, from the zoo's periodic evaluations.
PAPER_BUDGET = 150_000
#: The source scenario M_S: the default env, and the env of every ``--transfer-from`` source.
SOURCE_ENV_ID = "UAVDataCollection-v0"
CLASSES = {
    "d3ql": "sb3_d3ql:D3QL",
    "d3ql-tl": "sb3_d3ql:D3QL",
    "dqn": "stable_baselines3:DQN",
    "qrdqn": "sb3_contrib:QRDQN",
}


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return out / f"{algo}_seed{seed}"


def finished_run(folder: Path, zoo_algo: str, env_id: str) -> Path | None:
    """The newest zoo run folder below ``folder`` that holds a saved model (a failed try leaves
    a folder without one), or ``None``."""
    runs = sorted(
        (folder / zoo_algo).glob(f"{env_id}_*"), key=lambda p: int(p.name.rsplit("_", 1)[1])
    )
    done = [run for run in runs if (run / f"{env_id}.zip").is_file()]
    return done[-1] if done else None


def conf_file(args: argparse.Namespace, seed: int, algo: str) -> Path:
    """A Python conf file: the shipped D3QL entry of ``args.env``, with the slot budget
    ``args.max_slots`` if given, and for ``"d3ql-tl"`` the transfer from the D3QL run of the
    same seed (``args.out``, or the M_S runs in ``args.transfer_from``):
    ``args.n_experiences`` of its experiences within ``args.radius`` metres of the station
    (ET), its final network (PT), or both (hybrid)."""
    path = args.out / f"{algo}_seed{seed}.py"
    budget = "sb3_d3ql.callbacks.StopTrainingOnSlotBudget"
    code = (
        "import yaml\nfrom envs import UAVConfig\n"
        "from sb3_d3ql import NearStationSelector, TransferCallback\n"
        f"entry = yaml.safe_load(open({str(config_dir() / 'd3ql.yml')!r}))[{args.env!r}]\n"
        "callbacks = entry.get('callback') or []\n"
        "callbacks = callbacks if isinstance(callbacks, list) else [callbacks]\n"
    )
    if args.max_slots is not None:
        code += (
            f"callbacks = [{{{budget!r}: {{'max_slots': {args.max_slots}}}}}\n"
            f"             if isinstance(c, dict) and {budget!r} in c else c for c in callbacks]\n"
        )
    if algo == "d3ql-tl":
        code += f"callbacks.append({transfer_callback(args, seed)})\n"
    code += f"entry['callback'] = callbacks\nhyperparams = {{{args.env!r}: entry}}\n"
    path.write_text(code)
    return path


def transfer_callback(args: argparse.Namespace, seed: int) -> str:
    """Source code of the TransferCallback of D3QL-TL (see :func:`conf_file`)."""
    source_out, source_env = (
        (args.transfer_from, SOURCE_ENV_ID) if args.transfer_from else (args.out, args.env)
    )
    run = finished_run(run_dir(source_out, "d3ql", seed), "d3ql", source_env)
    if run is None:
        raise FileNotFoundError(f"no finished D3QL run of seed {seed} in {source_out}")
    buffer, model = run / "replay_buffer.pkl", run / f"{source_env}.zip"
    mode = args.transfer_mode
    source = f"source={str(model)!r}, " if mode != "experience" else ""
    experiences = (
        f"experiences={str(buffer)!r}, n_experiences={args.n_experiences},\n"
        f"    selector=NearStationSelector.from_config(UAVConfig.scenario("
        f"{ENV_IDS[source_env]!r}), radius={args.radius}), "
        if mode != "policy"
        else ""
    )
    return f"TransferCallback(\n    {source}{experiences}mode={mode!r})"


def train(algo: str, seed: int, args: argparse.Namespace) -> Path:
    """Train one run (skipped when its model exists); return the zoo's run folder."""
    folder = run_dir(args.out, algo, seed)
    zoo_algo = "d3ql" if algo == "d3ql-tl" else algo
    run = finished_run(folder, zoo_algo, args.env)
    if run is not None:
        return run
    cmd = [
        sys.executable,
        "-m",
        "sb3_d3ql.train",
        "--algo",
        zoo_algo,
        "--env",
        args.env,
        "--seed",
        str(seed),
        "-f",
        str(folder),
        "--eval-freq",
        str(args.eval_freq_dqn if algo in ("dqn", "qrdqn") else args.eval_freq),
        "--num-threads",
        "1",
        "--verbose",
        "0",
    ]
    if algo in ("dqn", "qrdqn"):
        cmd += ["-n", str(args.budget_dqn)]
    elif args.budget_d3ql is not None:
        cmd += ["-n", str(args.budget_d3ql)]
    if algo in ("d3ql", "d3ql-tl"):
        cmd += ["--save-replay-buffer"]  # the transfer source; and the slots of each decision
    if args.params and algo in ("d3ql", "d3ql-tl"):
        cmd += ["-params", *args.params]
    if algo == "d3ql-tl" or (algo == "d3ql" and args.max_slots is not None):
        cmd += ["--conf-file", str(conf_file(args, seed, algo))]
    log = folder.with_suffix(".log")
    folder.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True)
    return finished_run(folder, zoo_algo, args.env)


def measure(algo: str, seed: int, run: Path, optimum: float, args: argparse.Namespace) -> dict:
    import importlib

    module, name = CLASSES[algo].split(":")
    model = getattr(importlib.import_module(module), name).load(
        run / f"{args.env}.zip", device="cpu"
    )
    config = UAVConfig.scenario(ENV_IDS[args.env])
    result = evaluate(model, config, n_slots=args.eval_slots, seed=1000 + seed)
    # The zoo's best checkpoint (chosen on its own evaluation episodes), scored afresh here.
    best_ratio = ""
    if (run / "best_model.zip").is_file():
        best = type(model).load(run / "best_model.zip", device="cpu")
        best_ratio = (
            evaluate(best, config, n_slots=args.eval_slots, seed=2000 + seed).average_reward
            / optimum
        )
    slots = 0
    for monitor in run.glob("*.monitor.csv"):
        with open(monitor) as f:
            slots += sum(
                int(row["l"])
                for row in csv.DictReader(line for line in f if not line.startswith("#"))
            )
    # Slots taken by each model step, in order: 1 per step for a per-slot run; from the saved
    # semi-MDP replay buffer (its `slots` column) for a run under DecisionWrapper, after the
    # rows that experience transfer put there before the first step. (The step at which a
    # callback stops training is not stored: the buffer holds one step less.)
    slots_per_step = np.ones(model.num_timesteps, dtype=np.int64)
    buffer_file = run / "replay_buffer.pkl"
    if buffer_file.is_file():
        from stable_baselines3.common.save_util import load_from_pkl

        buffer = load_from_pkl(buffer_file)
        transferred = (
            args.n_experiences if algo == "d3ql-tl" and args.transfer_mode != "policy" else 0
        )
        if hasattr(buffer, "slots") and not buffer.full:
            slots_per_step = buffer.slots[transferred : buffer.pos, 0].astype(np.int64)
            slots = max(slots, int(slots_per_step.sum()))
    to_90 = slots_to_90 = at_paper_budget = ""
    evaluations = run / "evaluations.npz"
    if evaluations.is_file():
        data = np.load(evaluations)
        ratios = data["results"].mean(axis=1) / optimum
        # Training slots after each zoo evaluation's model steps.
        slots_after = np.concatenate(([0], np.cumsum(slots_per_step)))
        eval_slots = slots_after[np.minimum(data["timesteps"], len(slots_per_step))]
        hit = np.flatnonzero(ratios >= 0.9)
        if hit.size:
            to_90 = int(data["timesteps"][hit[0]])
            slots_to_90 = int(eval_slots[hit[0]])
        # The paper's budget: the last zoo evaluation within PAPER_BUDGET training slots.
        within = np.flatnonzero(eval_slots <= PAPER_BUDGET)
        if within.size:
            at_paper_budget = float(ratios[within[-1]])
    return {
        "algo": algo,
        "seed": seed,
        "ratio": result.average_reward / optimum,
        "best_checkpoint_ratio": best_ratio,
        "average_reward": result.average_reward,
        "model_steps": model.num_timesteps,
        "training_slots": slots,
        "steps_to_90": to_90,
        "slots_to_90": slots_to_90,
        "ratio_at_paper_budget": at_paper_budget,
        "voluntary_returns": result.voluntary_returns,
        "forced_returns": result.forced_returns,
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
        "--algos", nargs="+", default=["d3ql", "d3ql-tl", "dqn", "qrdqn"], choices=list(CLASSES)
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
        "--budget-dqn",
        type=int,
        default=300_000,
        help="training slots of DQN and QR-DQN (D3QL: its zoo n_timesteps)",
    )
    parser.add_argument(
        "--budget-d3ql",
        type=int,
        default=None,
        help="decisions of D3QL and D3QL-TL (default: the zoo's n_timesteps)",
    )
    parser.add_argument("--eval-slots", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=2_000, help="D3QL: decisions")
    parser.add_argument("--eval-freq-dqn", type=int, default=30_000, help="DQN, QR-DQN: slots")
    parser.add_argument("--n-experiences", type=int, default=1_000)
    parser.add_argument("--radius", type=float, default=20.0)
    parser.add_argument(
        "--max-slots",
        type=int,
        default=None,
        help="training budget (slots) of D3QL and D3QL-TL instead of the zoo entry's "
        "StopTrainingOnSlotBudget (3e5)",
    )
    parser.add_argument(
        "--params",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="rl-zoo -params overrides of the D3QL and D3QL-TL entry (e.g. al_alpha:0.5), "
        "to measure a lever; use another --out for each setting",
    )
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/optimality"))
    args = parser.parse_args()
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
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            runs = list(pool.map(lambda job: (*job, train(*job, args)), jobs))
        rows += [measure(a, s, run, optimum, args) for a, s, run in runs]
    write_rows(args.out / "optimality.csv", rows)
    print(
        f"{ENV_IDS[args.env]} exact optimum {optimum:.4f} reward/slot; {len(args.seeds)} seeds; "
        f"evaluation {args.eval_slots} slots; {time.perf_counter() - started:.0f} s\n"
    )
    print(
        "| algorithm | median ratio (final model) | min..max | median ratio (best checkpoint) "
        "| median training slots | runs reaching 90% (zoo evaluations): model steps; slots "
        "| median ratio at 1.5e5 slots (zoo evaluation) |"
    )
    print("|---|---|---|---|---|---|---|")
    for algo in order:
        mine = [r for r in rows if r["algo"] == algo]
        ratios = [r["ratio"] for r in mine]
        hits = [r["steps_to_90"] for r in mine if r["steps_to_90"] != ""]
        hit_slots = [r["slots_to_90"] for r in mine if r["slots_to_90"] != ""]
        early = [r["ratio_at_paper_budget"] for r in mine if r["ratio_at_paper_budget"] != ""]
        best = [r["best_checkpoint_ratio"] for r in mine if r["best_checkpoint_ratio"] != ""]
        print(
            f"| {algo} | {statistics.median(ratios):.3f} | {min(ratios):.3f}..{max(ratios):.3f}"
            f" | {f'{statistics.median(best):.3f}' if best else '-'}"
            f" | {statistics.median(r['training_slots'] for r in mine):,.0f} | "
            f"{len(hits)}/{len(mine)} runs; median {statistics.median(hits) if hits else '-'}; "
            f"{f'{statistics.median(hit_slots):,.0f}' if hit_slots else '-'} | "
            f"{f'{statistics.median(early):.3f}' if early else '-'} |"
        )


if __name__ == "__main__":
    main()
